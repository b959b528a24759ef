"""Seeded sweep for confident wrong answers (issue "Honest results").

Every case is data a user could have — clean, noisy, weakly excited, irregularly sampled,
or from an expert that is not what the methods assume (a non-optimal gain, a saturated input,
a delay, the wrong system file) — and every method is run on it. Each run is classified:

- ``refused``: an :class:`ioc.IOCError` (exit 2, 3 or 4);
- ``flagged``: returned without ``success`` (not converged, or the certificate failed); a
  warning alone is no flag;
- ``right``: not flagged, and S and R within 1e-3 (noise-free) or 5 % (noise ≤ 1 %) of the cost
  that generated the data, compared after fixing the scale by ``tr R``, or within three times
  the precision the result states for itself;
- ``silent wrong``: neither, and not right (for a misspecified expert, every unflagged answer);
- ``false alarm``: flagged although the data are clean and identifiable and the answer is right.

The operating-point and cross-term patterns (issue 33: a set-point, an input bias, a sensor bias,
a cross term, a cross term with a set-point; ``--patterns K`` cases of each) are misspecified for a
plain fit, which must flag them; each is also fitted with the options that describe it
(``offset=True``, ``cross=True`` where the method takes it, both for the last), classified the same
way against the generating cost (``with option``).

Usage: ``python comparisons/silent_wrong.py [--cases N] [--patterns K] [--methods LIST] [--out DIR] [--jobs J]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from generators import rk4_policy

import ioc
from ioc.data.dataset import Dataset
from ioc.data.model import LinearSystem, Trajectory
from ioc.data.scenarios import get_scenario, random_scenario
from ioc.data.simulate import add_noise, simulate_dataset, simulate_trajectory

METHODS = ("oneshot", "sdp", "utility-ls", "trajectory", "hippocampal")


# --------------------------------------------------------------------------------------------
# data a user could have
# --------------------------------------------------------------------------------------------

def _nonlinear_dataset(sc, kind, seed):
    """The scenario's trajectories under a saturated or delayed expert (held inputs, RK4)."""
    K = sc.truth()["K"]
    trajs = []
    for spec in sc.specs:
        t = np.arange(0.0, spec.duration + spec.dt / 2, spec.dt)
        x0 = np.asarray(spec.x0, float)
        if kind == "saturated":
            umax = 0.4 * np.abs(K @ x0).max()

            def policy(k, X, umax=umax):
                return np.clip(-K @ X[k], -umax, umax)
        else:  # a 0.1 s delay
            lag = int(round(0.1 / spec.dt))

            def policy(k, X, lag=lag):
                return -K @ X[max(k - lag, 0)]
        probe = None if spec.probe is None else (lambda tt, probe=spec.probe: probe(tt, sc.system.m))
        X, U, V = rk4_policy(sc.system.A, sc.system.B, x0, t, probe, policy)
        trajs.append(Trajectory(t, X, U, V, sc.cost.stage_cost(X, U), name=spec.name))
    return Dataset(trajs, sc.system)


def _irregular_dataset(sc, seed, jitter=0.3):
    """The scenario sampled at jittered times (each step ``dt·(1 ± jitter)``)."""
    rng = np.random.default_rng(seed)
    trajs = []
    for spec in sc.specs:
        k = int(round(spec.duration / spec.dt))
        t = np.concatenate([[0.0], np.cumsum(spec.dt * (1 + jitter * rng.uniform(-1, 1, k)))])
        trajs.append(simulate_trajectory(sc.system, sc.cost, spec.x0, t, spec.probe, name=spec.name))
    return Dataset(trajs, sc.system)


def _noisy(ds, sigma, seed):
    rng = np.random.default_rng(seed)
    return Dataset([add_noise(tr, sigma, rng) for tr in ds], ds.system)


def _weak_probe(sc, factor):
    from dataclasses import replace

    specs = tuple(s if s.probe is None else replace(s, probe=replace(s.probe, amplitudes=np.asarray(
        s.probe.amplitudes, float) * factor)) for s in sc.specs)
    return replace(sc, specs=specs)


def cases(count: int):
    """``(name, kind, dataset, system given to the methods, truth cost, noise level)`` for ``count`` seeds."""
    out = []
    builtin = ["f16-nondiagonal", "f16-nondiagonal-expert-utility", "cartpole-unstable", "two-mass-mimo",
               "dc-servo-200hz", "two-mass-100hz"]
    for name in builtin:
        sc = get_scenario(name)
        out.append((name, "clean", sc.dataset(), sc.system, sc.cost, 0.0))
    seed = 0
    while len(out) < count:
        n = 2 + seed % 5
        m = 1 + seed % 2
        digital = seed % 7 == 3
        sc = random_scenario(n, m, seed, digital=digital, duration=8.0)
        K = sc.truth()["K"]
        kind = ("clean", "noise", "noise", "noise", "nonoptimal", "saturated", "delay", "wrong-system",
                "expert-only-utility", "weak-probe", "irregular", "no-utility")[seed % 12]
        # an open family seen through noise: every other no-utility / expert-only case is noisy
        sigma = (1e-4, 1e-3, 1e-2)[(seed // 24) % 3] if kind in ("no-utility", "expert-only-utility") and (
            seed // 12) % 2 else 0.0
        system = sc.system
        if kind == "clean":
            ds = sc.dataset(seed)
        elif kind == "noise":
            sigma = (1e-4, 1e-3, 1e-2)[(seed // 12) % 3]
            ds = sc.dataset(seed, noise=sigma)
        elif kind == "nonoptimal":
            rng = np.random.default_rng(seed)
            bad = K * (1 + 0.3 * rng.standard_normal(K.shape))
            ds = Dataset([simulate_trajectory(sc.system, sc.cost, s.x0, np.arange(0, s.duration + s.dt / 2, s.dt),
                                              s.probe, name=s.name, gain=bad) for s in sc.specs], sc.system)
        elif kind in ("saturated", "delay"):
            if digital:
                kind, ds = "clean", sc.dataset(seed)
            else:
                ds = _nonlinear_dataset(sc, kind, seed)
        elif kind == "wrong-system":
            ds = sc.dataset(seed)
            system = LinearSystem(sc.system.A * 1.5, sc.system.B, sc.system.dt)
            ds = Dataset(list(ds), None)
        elif kind == "expert-only-utility":
            from dataclasses import replace

            ds = replace(sc, utility="expert").dataset(seed, noise=sigma)
        elif kind == "weak-probe":
            sigma = 1e-2
            ds = _weak_probe(sc, 0.03).dataset(seed, noise=sigma)
        elif kind == "irregular":
            if digital:
                kind, ds = "clean", sc.dataset(seed)
            else:
                ds = _irregular_dataset(sc, seed)
        else:
            ds = Dataset([Trajectory(t.t, t.X, t.U, t.V, None, t.name) for t in sc.dataset(seed, noise=sigma)],
                         sc.system)
        out.append((sc.name, kind, ds, system, sc.cost, sigma))
        seed += 1
    return out


PATTERNS = ("set-point", "input-bias", "sensor-bias", "cross-term", "cross-set-point")


def pattern_cases(count: int):
    """``count`` cases of each operating-point and cross-term pattern (noise-free and 1 % alternately)."""
    out = []
    for i in range(count):
        for j, kind in enumerate(PATTERNS):
            seed = 1000 + 10 * i + j
            n, m = 2 + seed % 3, 1 + (i % 2)
            sc = random_scenario(n, m, seed, digital=i % 3 == 2, duration=8.0)
            rng = np.random.default_rng(seed)
            sigma = 0.0 if i % 2 == 0 else 1e-2
            A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
            extra = {}
            if kind in ("set-point", "cross-set-point"):
                u_ref = rng.uniform(0.3, 1.0, m)
                Abar = A - np.eye(n) if sc.system.dt is not None else A
                extra = {"x_ref": -np.linalg.solve(Abar, B @ u_ref), "u_ref": u_ref}
            elif kind == "input-bias":
                extra = {"u_ref": rng.uniform(0.3, 1.0, m)}
            elif kind == "sensor-bias":
                extra = {"x_ref": rng.uniform(0.2, 0.6, n) * rng.choice([-1, 1], n)}
            if kind in ("cross-term", "cross-set-point"):
                # N = S^½ W R^½ with ||W|| < 1: the block [[S, N], [N', R]] stays positive semidefinite
                w, V = np.linalg.eigh(S)
                Sh = (V * np.sqrt(np.clip(w, 0, None))) @ V.T
                W = rng.standard_normal((n, m))
                W *= 0.8 / np.linalg.norm(W, 2)
                extra["N"] = Sh @ W @ np.linalg.cholesky(R).T
            ds = simulate_dataset(sc.system, sc.cost, sc.specs, sc.utility, noise=sigma, seed=seed, **extra)
            out.append((f"{sc.name}-{kind}", kind, ds, sc.system, sc.cost, sigma))
    return out


# --------------------------------------------------------------------------------------------
# one run
# --------------------------------------------------------------------------------------------

MISSPECIFIED = ("nonoptimal", "saturated", "delay", "wrong-system") + PATTERNS


def with_option(case, method):
    """The pattern case fitted with the option that describes it: the outcome, as :func:`classify` (None: n/a)."""
    name, kind, ds, system, cost, sigma = case
    if kind not in PATTERNS:
        return None
    option = {"offset": True} if kind != "cross-term" else {}
    if kind.startswith("cross"):
        if not any(o.name == "cross" for o in ioc.get_method(method).options):
            return None
        option["cross"] = True
    row = classify((name, "option", ds, system, cost, sigma), method, option)
    return row["outcome"], row["error"]


def classify(case, method, option=None):
    name, kind, ds, system, cost, sigma = case
    start = time.perf_counter()
    try:
        r = ioc.fit(ds, method, system=system, **(option or {}))
    except ioc.IOCError as exc:
        return {"case": name, "kind": kind, "method": method, "outcome": "refused", "error": None,
                "exit": exc.exit_code, "why": str(exc)[:160], "seconds": time.perf_counter() - start}
    except Exception as exc:  # a crash is a defect to report, not a reason to stop the sweep
        return {"case": name, "kind": kind, "method": method, "outcome": "crash", "error": None, "exit": 1,
                "why": f"{type(exc).__name__}: {exc}"[:160], "seconds": time.perf_counter() - start}
    c = np.trace(r.R) / np.trace(cost.R)
    err = max(np.linalg.norm(r.S / c - cost.S) / np.linalg.norm(cost.S),
              np.linalg.norm(r.R / c - cost.R) / np.linalg.norm(cost.R))
    flagged = not r.success
    stated = max(r.certificate.precision.values(), default=0.0) if r.certificate is not None else 0.0
    limit = max(1e-3 if sigma == 0 else 0.05, 3 * stated)
    right = err <= limit and kind not in MISSPECIFIED
    if flagged:
        outcome = "false alarm" if (kind == "clean" and right) else "flagged"
    else:
        outcome = "right" if right else "silent wrong"
    cert = r.certificate.to_dict() if r.certificate is not None else None
    # a plain fit of a pattern case must say what would explain it (an operating point, a cross term)
    named = any(("operating point" in w and "x* = " in w) or ("cross term x'Sx" in w) for w in r.warnings)
    return {"case": name, "kind": kind, "method": method, "outcome": outcome, "error": float(err), "exit": 0,
            "why": r.warnings[0][:160] if r.warnings else "", "certificate": cert, "named": named,
            "seconds": time.perf_counter() - start}


def run(case, method):
    """:func:`classify`, and for a pattern case the fit with its option."""
    row = classify(case, method)
    opt = with_option(case, method)
    if opt is not None:
        row["with_option"], row["with_option_error"] = opt
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=150)
    ap.add_argument("--patterns", type=int, default=4, help="cases of each operating-point / cross-term pattern")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default="results/silent_wrong")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    all_cases = cases(args.cases) + pattern_cases(args.patterns)
    work = [(c, m) for c in all_cases for m in methods]
    print(f"{len(all_cases)} cases × {len(methods)} methods = {len(work)} runs", file=sys.stderr)
    if args.jobs > 1:
        from joblib import Parallel, delayed

        rows = Parallel(n_jobs=args.jobs, batch_size=4)(delayed(run)(c, m) for c, m in work)
    else:
        rows = []
        for i, (c, m) in enumerate(work):
            rows.append(run(c, m))
            if (i + 1) % 25 == 0:
                print(f"  {i + 1}/{len(work)}", file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "runs.json").write_text(json.dumps(rows, indent=1))
    outcomes = ("right", "flagged", "refused", "silent wrong", "false alarm", "crash")
    lines = [f"| method | runs | {' | '.join(outcomes)} |", "|---" * (len(outcomes) + 2) + "|"]
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        lines.append(f"| {m} | {len(mine)} | " + " | ".join(str(sum(r["outcome"] == o for r in mine))
                                                          for o in outcomes) + " |")
    mine = [r for r in rows if r["kind"] in PATTERNS]
    if mine:
        options = ("right", "flagged", "refused", "silent wrong", "crash")
        lines += ["", "Pattern cases (plain fit flagged, and the hint named), and fitted with their option:", "",
                  f"| method | kind | runs | plain flagged | named | with option: {' | '.join(options)} |",
                  "|---" * (len(options) + 5) + "|"]
        for m in methods:
            for kind in PATTERNS:
                sel = [r for r in mine if r["method"] == m and r["kind"] == kind]
                if not sel:
                    continue
                opt = [r.get("with_option") for r in sel]
                lines.append(f"| {m} | {kind} | {len(sel)} | "
                             f"{sum(r['outcome'] in ('flagged', 'refused') for r in sel)} | "
                             f"{sum(bool(r.get('named')) for r in sel)} | "
                             + " | ".join(str(sum(o == x for o in opt)) for x in options) + " |")
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    print(table)
    bad = [r for r in rows if r["outcome"] in ("silent wrong", "false alarm", "crash")]
    for r in bad:
        err = "-" if r["error"] is None else f"{r['error']:.2e}"
        print(f"{r['outcome']:12s} {r['method']:12s} {r['kind']:20s} {r['case']:24s} err {err} "
              f"{r['why'][:100]} cert {r.get('certificate')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
