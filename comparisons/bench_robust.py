"""The robust mode's Newton step, its Jacobian and one episode against the state dimension (issue 32).

    python comparisons/bench_robust.py [--sizes 4 8 12 16 20 24] [--repeats R] [--quick] [--duration T]
                                       [--reference OLD_HIPPOCAMPAL.py] [--out results/bench]

For each ``n`` (m = 2; ``random_scenario(n, 2, 0)`` with ``max(3, n // 2)`` trajectories of ``T`` = 4 s, as in
``bench_hippocampal.py``'s section 4) the CPU time (``time.process_time``, one BLAS thread, best of
``R``; with ``--reference`` the two copies' calls interleaved in every round) of

* one **Newton step** (``_Episodes.newton_step``: the solve of ``(J - I) d = -F`` at a converged policy
  iteration, what every step of ``alpha="auto"`` computes; matrix-free by GMRES on Jacobian-vector products
  where the cost model buys enough of them, else the dense Jacobian and its LU), at two states:
  *start*, the batch least squares at ``K = K̂`` from which the robust mode's Newton runs (the states its
  steps see: near the fixed point), and *far*, ``1.2 S + 0.1 I``, ``0.9 R`` of the truth (the earlier
  figure's state, far from any fixed point, where ``J`` has eigenvalues up to 1e6 and GMRES needs many products).
  The reference's step is its dense Jacobian and LU. The first step of a fit (the dense path's constants
  made again) is timed too;
* the dense Jacobian alone (``_Episodes.jacobian``, the earlier "Jacobian" figure), one Jacobian-vector product
  (``_Episodes.tangent``'s product) and the product's set-up;
* one episode (5 policy-evaluation solves, the kernel step and the batch least squares).

The growth exponents are the slopes of log time on log n, fitted over all sizes (the goal: at most
3 from n = 4 to 24) and between neighbouring sizes (where the cost changes regime). ``--reference``
times the ``_Episodes`` of another copy of ``ioc/methods/hippocampal.py`` side by side on the same
reduced moments (e.g. ``git show main:ioc/methods/hippocampal.py > /tmp/old.py``), with the relative
difference of the two steps beside the *rounding spread*: the difference of the reference's step from
itself on the same moments turned by a random orthogonal matrix (the same least squares, other rounding).

Cost model (``p = n(n+1)/2``, ``D = dim θ = p + m(m+1)/2``, ``d ≈ n²`` reduced rows). The dense Jacobian is
``D × D`` with a low-rank part of about ``1.5 m n⁵`` flops (its floor as a dense matrix) and constants of the
fit of ``n⁶/4``, once; a Jacobian-vector product is a few matrix-vector products with the ``d``-row factors,
about ``n⁴`` (an episode's work), so a Krylov step of ``k`` products costs ``k n⁴``. Below n ≈ 12 all of these
are the fixed cost of their NumPy and LAPACK calls (about a millisecond): the n = 12-16 "cliff" is the passage
from that fixed cost to the flops. The script prints the model's flops beside the times.

Writes ``bench_robust.md`` and ``bench_robust.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "comparisons"))

import ioc  # noqa: E402
from ioc.core.parallel import one_blas_thread  # noqa: E402
from ioc.data.scaling import Scaling  # noqa: E402
from ioc.methods.hippocampal import _batch_ls_start, _Episodes, _pack  # noqa: E402

SIZES = (4, 6, 8, 12, 16, 20, 24)


def reference_episodes(path):
    """The ``_Episodes`` class of another copy of ``ioc/methods/hippocampal.py`` (imported as a sibling module)."""
    spec = importlib.util.spec_from_file_location("ioc.methods._reference_hippocampal", path)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "ioc.methods"
    spec.loader.exec_module(module)
    return module._Episodes


def problem_at(n, m=2, inner=5, duration=4.0, design="short"):
    """``(make, states)``: the reduced moments of a random n-state plant and converged PIs on them;
    ``make(cls, turn=None)`` builds ``cls`` on them (``turn``: an orthogonal matrix applied to the window factor),
    ``states[name] = (S, R, P, K)`` at *start* (the batch least squares at ``K = K̂``) and *far* (``1.2 S + 0.1 I``,
    ``0.9 R`` of the truth). ``design``: ``"short"``, ``max(3, n // 2)`` trajectories of ``duration`` seconds;
    ``"long"``, ``max(3, n)`` trajectories of 10 s (better-conditioned window regressors)."""
    from bench_hippocampal import random_scenario

    trajectories, duration = (max(3, n // 2), duration) if design == "short" else (max(3, n), 10.0)
    sc = random_scenario(n, m, 0, trajectories=trajectories, duration=duration)
    ds, truth = sc.dataset(), sc.truth()
    problem = ioc.pipeline.Problem("hippocampal", ds, ds.system, {"window": None, "gain": None,
                                                                   "gain_estimator": "ls"}, Scaling.identity(n, m))
    Rf, Ru, Ke = problem.reduced_moments(), problem.statistics().utility.total, problem.gain()
    e = _Episodes(Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, 500, 1e-14)
    states = {}
    for name, (S, R) in (("start", _batch_ls_start(Rf, Ru, Ke, 1.0)),
                         ("far", (1.2 * truth["S"] + 0.1 * np.eye(n), 0.9 * truth["R"]))):
        P, K, _, _ = e.policy_iteration(S, R, Ke)
        states[name] = (S, R, P, K)
    return (lambda c, turn=None: c(Rf if turn is None else turn @ Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, inner, 0.0)), \
        states


def interleaved(fns, repeats):
    """Best CPU seconds of each of ``fns`` (a dict of callables), called in turn in every round; the last outputs."""
    best, out = {k: np.inf for k in fns}, {}
    for _ in range(repeats):
        for key, fn in fns.items():
            t0 = time.process_time()
            out[key] = fn()
            best[key] = min(best[key], time.process_time() - t0)
    return best, out


def cpu_best(fn, repeats):
    best, out = interleaved({"fn": fn}, repeats)
    return best["fn"], out["fn"]


def episode(e, S, R, K, inner=5):
    for _ in range(inner):
        P, K = e.evaluate(K, S, R)[:2]
    Pc, Kc = e.gradient_kernel(P, K, 0.5)
    return e.extract(Pc, Kc)


def fresh(e):
    """``e`` with the fit's constant products of the dense Jacobian discarded (the first step of a fit)."""
    e._jac = None
    return e


def dense_step(e, S, R, P, K, F):
    """A Newton step by the dense Jacobian and its LU (the earlier code's step; ``F`` from the episode)."""
    J = e.jacobian(S, R, P, K, None, 0.5)[0]
    return np.linalg.solve(J - np.eye(F.size), -F)


def new_step(e, S, R, P, K, F):
    """A Newton step as the robust mode takes it: ``(d, how)``."""
    return e.newton_step(S, R, P, K, None, 0.5, F)


def measure(n, repeats, ref_cls=None, duration=4.0, design="short") -> dict:
    """CPU seconds of a Newton step at both states, the dense Jacobian, a product and an episode at ``n`` (and of
    ``ref_cls``'s, side by side)."""
    make, states = problem_at(n, duration=duration, design=design)
    e = make(_Episodes)
    old = make(ref_cls) if ref_cls is not None else None
    entry = {}
    for name, (S, R, P, K) in states.items():
        F = e.episode_map(P, K, 0.5) - _pack(S, R)  # the episode's, which the fit has before its step
        st = (S, R, P, K, F)
        fns = {"step": lambda st=st: new_step(e, *st), "first_step": lambda st=st: new_step(fresh(e), *st)}
        if old is not None:
            fns.update({"reference_step": lambda st=st: dense_step(old, *st),
                        "reference_first_step": lambda st=st: dense_step(fresh(old), *st)})
        best, out = interleaved(fns, repeats)
        d, how = out["step"]
        entry[f"step_{name}"], entry[f"first_step_{name}"] = best["step"], best["first_step"]
        entry[f"solver_{name}"], entry[f"products_{name}"] = how["solver"], how["products"]
        # the step's accuracy: its residual in the dense system (J - I) d = -F, relative to ‖F‖
        J = e.jacobian(S, R, P, K, None, 0.5)[0]
        entry[f"step_residual_{name}"] = float(np.linalg.norm((J - np.eye(F.size)) @ d + F) / np.linalg.norm(F))
        d_lu = np.linalg.solve(J - np.eye(F.size), -F)  # the dense LU's own residual, beside it
        entry[f"lu_residual_{name}"] = float(np.linalg.norm((J - np.eye(F.size)) @ d_lu + F) / np.linalg.norm(F))
        entry[f"condition_{name}"] = float(np.linalg.cond(J - np.eye(F.size)))
        if old is not None:
            entry[f"reference_step_{name}"] = best["reference_step"]
            entry[f"reference_first_step_{name}"] = best["reference_first_step"]
            d_old = out["reference_step"]
            turn = np.linalg.qr(np.random.default_rng(n).standard_normal((e.Rf.shape[0],) * 2))[0]
            d_turned = dense_step(make(ref_cls, turn), *st)
            entry[f"step_difference_{name}"] = float(np.linalg.norm(d - d_old) / np.linalg.norm(d_old))
            entry[f"rounding_spread_{name}"] = float(np.linalg.norm(d_turned - d_old) / np.linalg.norm(d_old))
    S, R, P, K = states["start"]
    jvp = e.tangent(S, R, P, K, None, 0.5)[0]
    v = np.random.default_rng(0).standard_normal(e.p + e.pm)
    S, R, P, K = states["far"]
    args = (S, R, P, K, None, 0.5)
    fns = {"jacobian": lambda: e.jacobian(*args), "product": lambda: jvp(v),
           "setup": lambda: e.tangent(*states["start"], None, 0.5), "episode": lambda: episode(e, S, R, K)}
    if old is not None:
        fns.update({"reference_jacobian": lambda: old.jacobian(*args),
                    "reference_episode": lambda: episode(old, S, R, K)})
    best, _ = interleaved(fns, repeats)
    entry.update(best)
    dense, setup, product = e._step_costs()
    p, D, d_rows, f = e.p, e.p + e.pm, e.Rf.shape[0], e.Rf.shape[1] - e.p
    entry["dim_theta"], entry["rows"] = D, d_rows
    entry["condition_Rp"] = float(np.linalg.cond(e.Rp))  # policy evaluation's P block: the data's conditioning
    entry["budget"] = int((dense - setup) // product)  # the products a Krylov step may take (the cost model)
    entry["lowrank_gflop"] = 2.0 * 3 * p * e.n * e.m * (D + p) / 1e9  # the dense Jacobian's p x nm factors
    entry["constants_gflop"] = 2.0 * p * p * f / 1e9  # T21, once per fit
    entry["product_gflop"] = 2.0 * d_rows * (3 * p + f) / 1e9  # a product's d-row matrix-vector products
    return entry


def slopes(ns, ts):
    ns, ts = np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float))
    overall = float(np.polyfit(ns, ts, 1)[0])
    local = [float((ts[i + 1] - ts[i]) / (ns[i + 1] - ns[i])) for i in range(len(ns) - 1)]
    return overall, local


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+")
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--quick", action="store_true", help="n = 4, 8, 12, three repeats")
    p.add_argument("--duration", type=float, default=4.0, help="seconds per trajectory (default 4)")
    p.add_argument("--design", choices=("short", "long"), default="short",
                   help="short: max(3, n // 2) trajectories of --duration s; long: max(3, n) of 10 s")
    p.add_argument("--reference", help="another copy of ioc/methods/hippocampal.py, timed side by side")
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    sizes = args.sizes or ((4, 8, 12) if args.quick else SIZES)
    repeats = 3 if args.quick else args.repeats
    ref_cls = reference_episodes(args.reference) if args.reference else None
    record = {}
    ref = ref_cls is not None
    with one_blas_thread():
        for n in sizes:
            record[n] = r = measure(n, repeats, ref_cls, args.duration, args.design)
            line = (f"n = {n:2d} (dim θ {r['dim_theta']}, rows {r['rows']}, cond Rp {r['condition_Rp']:.0e}, budget "
                    f"{r['budget']}): Newton step at the "
                    f"start {1e3 * r['step_start']:.2f} ms ({r['solver_start']}, {r['products_start']} products), far "
                    f"{1e3 * r['step_far']:.2f} ms ({r['solver_far']}, {r['products_far']}); dense Jacobian "
                    f"{1e3 * r['jacobian']:.2f} ms, product {1e3 * r['product']:.3f} ms, set-up "
                    f"{1e3 * r['setup']:.2f} ms, episode {1e3 * r['episode']:.2f} ms")
            if ref:
                line += (f"; reference step at the start {1e3 * r['reference_step_start']:.2f} ms, far "
                         f"{1e3 * r['reference_step_far']:.2f} ms, Jacobian {1e3 * r['reference_jacobian']:.2f} ms, "
                         f"episode {1e3 * r['reference_episode']:.2f} ms; steps differ by "
                         f"{r['step_difference_start']:.1e} / {r['step_difference_far']:.1e} (rounding spread "
                         f"{r['rounding_spread_start']:.1e} / "
                         f"{r['rounding_spread_far']:.1e})")
            print(line, flush=True)
    keys = ["step_start", "first_step_start", "step_far", "first_step_far", "jacobian", "product", "episode"]
    if ref:
        keys += ["reference_step_start", "reference_first_step_start", "reference_step_far", "reference_jacobian",
                 "reference_episode"]
    fits = {k: slopes(sizes, [record[n][k] for n in sizes]) for k in keys}

    def ms(v):
        return f"{1e3 * v:.2f}"

    design = (f"max(3, n // 2) trajectories of {args.duration:g} s" if args.design == "short"
              else "max(3, n) trajectories of 10 s")
    md = [f"# bench_robust: the robust mode's Newton step and episode against n (m = 2, CPU, best of {repeats}"
          f"{', interleaved with the reference' if ref else ''}, {design})", "",
          "The Newton step solves (J - I) d = -F: matrix-free (GMRES on Jacobian-vector products, `krylov`) or by the "
          "dense Jacobian and its LU (`dense`), as the cost model decides; *start* is the state the robust mode's "
          "Newton runs from (the batch least squares at K = K̂), *far* the earlier figure's (1.2 S + 0.1 I, 0.9 R).", "",
          "| n | dim θ | rows | cond Rp | step at start ms | solver, products | first of a fit ms | step far ms |"
          " solver, products | dense Jacobian ms | product ms | set-up ms | episode ms | budget |"
          " step residual start / far | LU residual start / far |"
          + (" reference step start ms | ratio | reference step far ms | ratio | reference first step start ms |"
             " reference Jacobian ms | reference episode ms | step difference start / far |"
             " rounding spread start / far |" if ref else ""),
          "|" + "---|" * (16 + (9 if ref else 0))]
    for n in sizes:
        r = record[n]
        md.append(f"| {n} | {r['dim_theta']} | {r['rows']} | {r['condition_Rp']:.0e} | {ms(r['step_start'])} | "
                  f"{r['solver_start']}, "
                  f"{r['products_start']} | {ms(r['first_step_start'])} | {ms(r['step_far'])} | {r['solver_far']}, "
                  f"{r['products_far']} | {ms(r['jacobian'])} | {1e3 * r['product']:.3f} | {ms(r['setup'])} | "
                  f"{ms(r['episode'])} | {r['budget']} | {r['step_residual_start']:.0e} / "
                  f"{r['step_residual_far']:.0e} | {r['lu_residual_start']:.0e} / {r['lu_residual_far']:.0e} |"
                  + (f" {ms(r['reference_step_start'])} | {r['reference_step_start'] / r['step_start']:.2f} | "
                     f"{ms(r['reference_step_far'])} | {r['reference_step_far'] / r['step_far']:.2f} | "
                     f"{ms(r['reference_first_step_start'])} | {ms(r['reference_jacobian'])} | "
                     f"{ms(r['reference_episode'])} | {r['step_difference_start']:.0e} / "
                     f"{r['step_difference_far']:.0e} | "
                     f"{r['rounding_spread_start']:.0e} / {r['rounding_spread_far']:.0e} |" if ref else ""))
    md += ["", f"Growth exponents (log-log slope from n = {sizes[0]} to {sizes[-1]}; between neighbouring sizes):"]
    md += [f"- {k}: {fits[k][0]:.2f} overall; " + ", ".join(f"{a}→{b}: {s:.1f}" for a, b, s in
                                                             zip(sizes[:-1], sizes[1:], fits[k][1])) for k in keys]
    big = [i for i, n in enumerate(sizes[:-1]) if n >= 12]  # the neighbours past the calls' fixed cost
    for key, what in (("step_start", "the Newton step at the start"), ("first_step_start", "the first step of a fit"),
                      ("step_far", "the Newton step far from a fixed point"), ("episode", "the episode")):
        local = max((fits[key][1][i] for i in big), default=float("nan"))
        md.append(f"- {'met' if fits[key][0] <= 3 else 'NOT met'}: {what} at most n³ over the sizes "
                  f"({fits[key][0]:.2f})" + (f"; {'met' if local <= 3 else 'NOT met'} between neighbours from "
                                             f"n = 12 (largest {local:.1f})" if big else ""))
    text = "\n".join(md)
    print(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_robust.md").write_text(text + "\n")
    (out / "bench_robust.json").write_text(json.dumps({"sizes": list(sizes), "repeats": repeats,
                                                       "per_n": {str(n): v for n, v in record.items()},
                                                       "exponents": {k: {"overall": v[0], "local": v[1]}
                                                                     for k, v in fits.items()}}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
