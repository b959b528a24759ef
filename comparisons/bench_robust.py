"""The robust mode's Jacobian and one episode against the state dimension (issue 32).

    python comparisons/bench_robust.py [--sizes 4 8 12 16 20 24] [--repeats R] [--quick] [--duration T]
                                       [--reference OLD_HIPPOCAMPAL.py] [--out results/bench]

For each ``n`` (m = 2; ``random_scenario(n, 2, 0)`` with ``max(3, n // 2)`` trajectories of ``T`` = 4 s, as in
``bench_hippocampal.py``'s section 4) the CPU time (``time.process_time``, one BLAS thread, best of
``R``) of

* one Jacobian of the episode map (``_Episodes.jacobian`` at a converged policy iteration: what
  every Newton step of ``alpha="auto"`` computes), with the fit's constant products already made;
* the first Jacobian of a fit, which also makes those constants (``T1``, ``T2``, ``T3``, ``T21``: once per fit);
* one episode (5 policy-evaluation solves, the kernel step and the batch least squares).

The growth exponents are the slopes of log time on log n, fitted over all sizes (the goal: at most
3 from n = 4 to 24) and between neighbouring sizes (where the cost changes regime). ``--reference``
times the ``_Episodes`` of another copy of ``ioc/methods/hippocampal.py`` side by side on the same
reduced moments (e.g. ``git show main:ioc/methods/hippocampal.py > /tmp/old.py``), with the
relative difference of the two Jacobians beside the *rounding spread*: the difference of the
reference's Jacobian from itself on the same moments turned by a random orthogonal matrix (the same
least squares, other rounding). Where the window regressors are ill-conditioned (here n ≥ 20 at 4 s,
condition numbers of the triangular factors near 1e13) that spread, not 1e-12, is what two correct
formulas can agree to.

Cost model (``p = n(n+1)/2``, ``D = dim θ = p + m(m+1)/2``, ``d ≈ n²`` reduced rows, ``f ≈ p + nm`` coefficients).
The Jacobian is dense, ``D × D``: n⁴ numbers. Every column's ``d vech S'`` is a constant of the fit,
``T21 = (Rs⁻¹ Qs' Rf_P)(Rp⁻¹ Qp' Rx)`` (``p × f``, one ``p²f`` product per fit, n⁶/4 flops) times the
direction's coefficients (a column of ``T21`` for an S direction), plus products of ``p × nm`` factors
with the ``nm`` small derivatives of each direction (``dK⁺``, ``Δ = dK' - dP X``, ``d𝒦``): ``3 · p · nm · D``
multiply-adds, about ``1.5 m n⁵``, and the factors' ``3 · p² · nm``. That low-rank part is the Jacobian's
floor as a dense matrix: n⁵ for a fixed m, n times its size. The earlier code applied ``p × p`` and
``p × f`` factors to all ``D`` directions (five such products, n⁶). The episode's products are ``d`` by
``d`` per right-hand side (n⁴). Below n ≈ 12 both are dominated by the fixed cost of their NumPy and
LAPACK calls (about a millisecond): the n = 12-16 "cliff" is the passage from that fixed cost to the
flops. The script prints the model's flops beside the times.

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
from ioc.methods.hippocampal import _Episodes  # noqa: E402

SIZES = (4, 6, 8, 12, 16, 20, 24)


def reference_episodes(path):
    """The ``_Episodes`` class of another copy of ``ioc/methods/hippocampal.py`` (imported as a sibling module)."""
    spec = importlib.util.spec_from_file_location("ioc.methods._reference_hippocampal", path)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "ioc.methods"
    spec.loader.exec_module(module)
    return module._Episodes


def problem_at(n, m=2, inner=5, duration=4.0):
    """``(make, S, R, P, K)``: the reduced moments of a random n-state plant and a converged PI on them;
    ``make(cls, turn=None)`` builds ``cls`` on them (``turn``: an orthogonal matrix applied to the window factor)."""
    from bench_hippocampal import random_scenario

    sc = random_scenario(n, m, 0, trajectories=max(3, n // 2), duration=duration)
    ds, truth = sc.dataset(), sc.truth()
    problem = ioc.pipeline.Problem("hippocampal", ds, ds.system, {"window": None, "gain": None,
                                                                   "gain_estimator": "ls"}, Scaling.identity(n, m))
    Rf, Ru, Ke = problem.reduced_moments(), problem.statistics().utility.total, problem.gain()
    S, R = 1.2 * truth["S"] + 0.1 * np.eye(n), 0.9 * truth["R"]
    P, K, _, _ = _Episodes(Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, 500, 1e-14).policy_iteration(S, R, Ke)
    return (lambda c, turn=None: c(Rf if turn is None else turn @ Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, inner, 0.0)), \
        S, R, P, K


def cpu_best(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def episode(e, S, R, K, inner=5):
    for _ in range(inner):
        P, K = e.evaluate(K, S, R)[:2]
    Pc, Kc = e.gradient_kernel(P, K, 0.5)
    return e.extract(Pc, Kc)


def first_jacobian(e, *args):
    """A Jacobian with the fit's constant products made again (the first of a fit)."""
    e._jac = None
    return e.jacobian(*args)


def measure(n, repeats, ref_cls=None, duration=4.0) -> dict:
    """CPU seconds of one Jacobian and one episode at ``n`` (and of ``ref_cls``'s, side by side)."""
    make, S, R, P, K = problem_at(n, duration=duration)
    e = make(_Episodes)
    args = (S, R, P, K, None, 0.5)
    entry = {}
    entry["jacobian"], (J, _) = cpu_best(lambda: e.jacobian(*args), repeats)
    entry["first_jacobian"], _ = cpu_best(lambda: first_jacobian(e, *args), repeats)
    entry["episode"], _ = cpu_best(lambda: episode(e, S, R, K), repeats)
    p, D, d, f = e.p, e.p + e.pm, e.Rf.shape[0], e.Rf.shape[1] - e.p
    entry["dim_theta"], entry["rows"] = D, d
    entry["lowrank_gflop"] = 2.0 * 3 * p * e.n * e.m * (D + p) / 1e9  # the p x nm factors and their products
    entry["constants_gflop"] = 2.0 * p * p * f / 1e9  # T21, once per fit
    entry["earlier_gflop"] = 2.0 * d * p * D / 1e9  # one of the earlier code's (p x d) x (d x D) products
    if ref_cls is not None:
        old = make(ref_cls)
        entry["reference_jacobian"], (J_old, _) = cpu_best(lambda: old.jacobian(*args), repeats)
        entry["reference_episode"], _ = cpu_best(lambda: episode(old, S, R, K), repeats)
        turn = np.linalg.qr(np.random.default_rng(n).standard_normal((d, d)))[0]
        J_turned = make(ref_cls, turn).jacobian(*args)[0]
        scale = np.linalg.norm(J_old)
        entry["jacobian_difference"] = float(np.linalg.norm(J - J_old) / scale)
        entry["rounding_spread"] = float(np.linalg.norm(J_turned - J_old) / scale)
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
    p.add_argument("--reference", help="another copy of ioc/methods/hippocampal.py, timed side by side")
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    sizes = args.sizes or ((4, 8, 12) if args.quick else SIZES)
    repeats = 3 if args.quick else args.repeats
    ref_cls = reference_episodes(args.reference) if args.reference else None
    record = {}
    with one_blas_thread():
        for n in sizes:
            record[n] = entry = measure(n, repeats, ref_cls, args.duration)
            line = (f"n = {n:2d} (dim θ {entry['dim_theta']}, rows {entry['rows']}): Jacobian "
                    f"{1e3 * entry['jacobian']:8.2f} ms (first of a fit {1e3 * entry['first_jacobian']:8.2f} ms), "
                    f"episode {1e3 * entry['episode']:6.2f} ms, low-rank products {entry['lowrank_gflop']:.3f} Gflop")
            if ref_cls is not None:
                line += (f"; reference Jacobian {1e3 * entry['reference_jacobian']:8.2f} ms "
                         f"({entry['reference_jacobian'] / entry['jacobian']:.2f}x), episode "
                         f"{1e3 * entry['reference_episode']:6.2f} ms; Jacobians differ by "
                         f"{entry['jacobian_difference']:.1e} (rounding spread {entry['rounding_spread']:.1e})")
            print(line, flush=True)
    keys = ["jacobian", "first_jacobian", "episode"] + (["reference_jacobian", "reference_episode"]
                                                        if ref_cls is not None else [])
    fits = {k: slopes(sizes, [record[n][k] for n in sizes]) for k in keys}
    md = [f"# bench_robust: the robust mode's Jacobian and episode against n (m = 2, CPU, best of {repeats}, "
          f"{args.duration:g} s trajectories)", "",
          "| n | dim θ | rows | Jacobian ms | first of a fit ms | episode ms | low-rank Gflop | constants Gflop |"
          + (" reference Jacobian ms | ratio | reference episode ms | Jacobian difference | rounding spread |"
             if ref_cls else ""),
          "|---|---|---|---|---|---|---|---|" + ("---|---|---|---|---|" if ref_cls else "")]
    for n in sizes:
        r = record[n]
        md.append(f"| {n} | {r['dim_theta']} | {r['rows']} | {1e3 * r['jacobian']:.2f} | "
                  f"{1e3 * r['first_jacobian']:.2f} | {1e3 * r['episode']:.2f} | {r['lowrank_gflop']:.3f} | "
                  f"{r['constants_gflop']:.3f} |"
                  + (f" {1e3 * r['reference_jacobian']:.2f} | {r['reference_jacobian'] / r['jacobian']:.2f} | "
                     f"{1e3 * r['reference_episode']:.2f} | {r['jacobian_difference']:.1e} | "
                     f"{r['rounding_spread']:.1e} |" if ref_cls else ""))
    md += ["", f"Growth exponents (log-log slope from n = {sizes[0]} to {sizes[-1]}; between neighbouring sizes):"]
    md += [f"- {k}: {fits[k][0]:.2f} overall; " + ", ".join(f"{a}→{b}: {s:.1f}" for a, b, s in
                                                             zip(sizes[:-1], sizes[1:], fits[k][1])) for k in keys]
    big = [i for i, n in enumerate(sizes[:-1]) if n >= 12]  # the neighbours past the calls' fixed cost
    for key, what in (("jacobian", "the Jacobian"), ("first_jacobian", "the first Jacobian of a fit"),
                      ("episode", "the episode")):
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
