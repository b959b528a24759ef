"""The robust mode's Jacobian and one episode against the state dimension (issue 32).

    python comparisons/bench_robust.py [--sizes 4 8 12 16 20 24] [--repeats R] [--quick]
                                       [--reference OLD_HIPPOCAMPAL.py] [--out results/bench]

For each ``n`` (m = 2; ``random_scenario(n, 2, 0)`` with ``max(3, n // 2)`` trajectories of 4 s, as in
``bench_hippocampal.py``'s section 4) the CPU time (``time.process_time``, one BLAS thread, best of
``R``) of

* one Jacobian of the episode map (``_Episodes.jacobian`` at a converged policy iteration: what
  every Newton step of ``alpha="auto"`` computes), and
* one episode (5 policy-evaluation solves, the kernel step and the batch least squares).

The growth exponents are the slopes of log time on log n, fitted over all sizes (the goal: at most
3 from n = 4 to 24) and between neighbouring sizes (where the cost changes regime). ``--reference``
times the ``_Episodes`` of another copy of ``ioc/methods/hippocampal.py`` side by side on the same
reduced moments (e.g. ``git show abd9fde:ioc/methods/hippocampal.py > /tmp/old.py``), with the
relative difference of the two Jacobians.

The Jacobian is a dense ``dim θ × dim θ`` matrix (``dim θ ≈ n²/2``) of a least squares in about
``n²/2`` unknowns over ``d ≈ n²`` reduced rows, so its few largest products cost about
``d · (n²/2) · (n²/2)`` flops each, n⁶; the episode's are ``d²`` per right-hand side, n⁴. Below
n ≈ 12 both are dominated by the fixed cost of their ~100 NumPy and LAPACK calls (about a
millisecond), which is what the n = 12–16 "cliff" is: the passage from the calls' fixed cost to
the flops. The script prints the flops of the dominant products beside the times.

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


def problem_at(n, m=2, inner=5, cls=_Episodes):
    """``(episodes, S, R, P, K)``: the reduced moments of a random n-state plant and a converged PI on them."""
    from bench_hippocampal import random_scenario

    sc = random_scenario(n, m, 0, trajectories=max(3, n // 2), duration=4.0)
    ds, truth = sc.dataset(), sc.truth()
    problem = ioc.pipeline.Problem("hippocampal", ds, ds.system, {"window": None, "gain": None,
                                                                   "gain_estimator": "ls"}, Scaling.identity(n, m))
    Rf, Ru, Ke = problem.reduced_moments(), problem.statistics().utility.total, problem.gain()
    S, R = 1.2 * truth["S"] + 0.1 * np.eye(n), 0.9 * truth["R"]
    P, K, _, _ = _Episodes(Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, 500, 1e-14).policy_iteration(S, R, Ke)
    return (lambda c: c(Rf, Ru[:, :-1], -Ru[:, -1], Ke, 1.0, inner, 0.0)), S, R, P, K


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


def measure(n, repeats, ref_cls=None) -> dict:
    """CPU seconds of one Jacobian and one episode at ``n`` (and of ``ref_cls``'s, side by side)."""
    make, S, R, P, K = problem_at(n)
    e = make(_Episodes)
    entry = {}
    entry["jacobian"], (J, _) = cpu_best(lambda: e.jacobian(S, R, P, K, None, 0.5), repeats)
    entry["episode"], _ = cpu_best(lambda: episode(e, S, R, K), repeats)
    D, d = e.p + e.pm, e.Rf.shape[0]
    entry["dim_theta"], entry["rows"] = D, d
    entry["dominant_gflop"] = 2.0 * d * e.p * D / 1e9  # one (p x d) x (d x D) product
    if ref_cls is not None:
        old = make(ref_cls)
        entry["reference_jacobian"], (J_old, _) = cpu_best(lambda: old.jacobian(S, R, P, K, None, 0.5), repeats)
        entry["reference_episode"], _ = cpu_best(lambda: episode(old, S, R, K), repeats)
        entry["jacobian_difference"] = float(np.linalg.norm(J - J_old) / np.linalg.norm(J_old))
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
    p.add_argument("--reference", help="another copy of ioc/methods/hippocampal.py, timed side by side")
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    sizes = args.sizes or ((4, 8, 12) if args.quick else SIZES)
    repeats = 3 if args.quick else args.repeats
    ref_cls = reference_episodes(args.reference) if args.reference else None
    record = {}
    with one_blas_thread():
        for n in sizes:
            record[n] = entry = measure(n, repeats, ref_cls)
            line = (f"n = {n:2d} (dim θ {entry['dim_theta']}, rows {entry['rows']}): Jacobian "
                    f"{1e3 * entry['jacobian']:8.2f} ms, episode {1e3 * entry['episode']:6.2f} ms, dominant product "
                    f"{entry['dominant_gflop']:.3f} Gflop")
            if ref_cls is not None:
                line += (f"; reference Jacobian {1e3 * entry['reference_jacobian']:8.2f} ms "
                         f"({entry['reference_jacobian'] / entry['jacobian']:.2f}x), episode "
                         f"{1e3 * entry['reference_episode']:6.2f} ms; Jacobians differ by "
                         f"{entry['jacobian_difference']:.1e}")
            print(line, flush=True)
    keys = ["jacobian", "episode"] + (["reference_jacobian", "reference_episode"] if ref_cls is not None else [])
    fits = {k: slopes(sizes, [record[n][k] for n in sizes]) for k in keys}
    md = [f"# bench_robust: the robust mode's Jacobian and episode against n (m = 2, CPU, best of {repeats})", "",
          "| n | dim θ | rows | Jacobian ms | episode ms | dominant product Gflop |"
          + (" reference Jacobian ms | reference episode ms | Jacobian difference |" if ref_cls else ""),
          "|---|---|---|---|---|---|" + ("---|---|---|" if ref_cls else "")]
    for n in sizes:
        r = record[n]
        md.append(f"| {n} | {r['dim_theta']} | {r['rows']} | {1e3 * r['jacobian']:.2f} | {1e3 * r['episode']:.2f} | "
                  f"{r['dominant_gflop']:.3f} |" + (f" {1e3 * r['reference_jacobian']:.2f} | "
                                                    f"{1e3 * r['reference_episode']:.2f} | "
                                                    f"{r['jacobian_difference']:.1e} |" if ref_cls else ""))
    md += ["", f"Growth exponents (log-log slope from n = {sizes[0]} to {sizes[-1]}; between neighbouring sizes):"]
    md += [f"- {k}: {fits[k][0]:.2f} overall; " + ", ".join(f"{a}→{b}: {s:.1f}" for a, b, s in
                                                             zip(sizes[:-1], sizes[1:], fits[k][1])) for k in keys]
    md += ["", f"- {'met' if fits['jacobian'][0] <= 3 else 'NOT met'}: the Jacobian at most n³ over the sizes",
           f"- {'met' if fits['episode'][0] <= 3 else 'NOT met'}: the episode at most n³ over the sizes"]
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
