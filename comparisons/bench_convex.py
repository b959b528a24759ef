"""Convex IOC benchmarks: sdp solve time, oneshot on 10⁶ samples, oneshot vs hippocampal.

    python comparisons/bench_convex.py [--quick] [--out results/bench] [--only cone] [--sizes 20 30 50] [--reps 3]

1. ``sdp`` at n = 3 (F-16), n = 20 (m = 4) and n = 30 (m = 5) on random stable systems with
   utility measured on an exploratory trajectory (goals: < 0.5 s at n = 20, < 3 s at n = 30),
   against a plain CVXPY + Clarabel model of the same equations (time and accuracy), and
   the cone path (gain alone, ``normalize="trace"``) for completeness.
2. ``oneshot`` on 10⁶ samples, n = 6, m = 2, including the moments (goals: < 1 s, < 1 GB peak),
   timed in a fresh subprocess with ``tracemalloc`` and ``ru_maxrss``.
3. The ratio of ``oneshot``'s time to the hippocampal method's time to the same accuracy on
   ``f16-nondiagonal-expert-utility`` (if ``ioc.methods.hippocampal`` exists).
4. ``sdp``'s cone path (the gain alone with a scale normalisation, ``normalize="trace"`` and
   ``"priess"``) against a textbook CVXPY + Clarabel model of the same problem, side by side in
   one run: for every size, several repetitions alternating which of the two runs first, the
   median of the per-pair time ratios (``ioc.fit`` end to end against the textbook model's
   build + solve) and the gain error of each re-solved cost (python-control ``lqr`` as oracle).

OpenBLAS runs single-threaded here unless ``OPENBLAS_NUM_THREADS`` is set: on the shared 2-core
machine, multi-threaded BLAS on the small matrices of these problems spins (an 81 × 220 SVD took
2.9 s instead of 8 ms under load), which would swamp every comparison.

Writes ``bench_convex.md`` and ``bench_convex.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported (see the module docstring)

import numpy as np  # noqa: E402

import ioc  # noqa: E402
from ioc.core.linalg import relative_error  # noqa: E402
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset  # noqa: E402


def _random_plant(rng, n, m):
    """A random stable (A, B) and a random cost, drawn from ``rng``."""
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)
    B = rng.standard_normal((n, m))
    L = rng.standard_normal((n, n))
    G = rng.standard_normal((m, m))
    cost = ioc.QuadraticCost(L @ L.T / n + 0.1 * np.eye(n), G @ G.T / m + 0.5 * np.eye(m))
    return ioc.LinearSystem(A, B), cost


def random_problem(n, m, seed):
    """A random stable (A, B) with a random cost and an expert + exploratory dataset with utility."""
    rng = np.random.default_rng(seed)
    system, cost = _random_plant(rng, n, m)
    # Quadratic features of a few smooth trajectories are badly conditioned beyond n ~ 10, so
    # record one expert run and n // 2 short probed runs from random initial states.
    specs = [TrajectorySpec(tuple(rng.standard_normal(n)), 5.0, 0.01, name="expert")]
    for i in range(max(1, n // 2)):
        probe = SinusoidProbe(tuple(rng.uniform(0.3, 10.0, 6)), 1.0, seed=seed + i)
        specs.append(TrajectorySpec(tuple(rng.standard_normal(n)), 5.0, 0.01, probe, name=f"probe{i}"))
    return system, cost, simulate_dataset(system, cost, tuple(specs), utility="all", seed=seed)


def plain_cvxpy(ds, system):
    """The plain model: (1)–(2) as equalities, (3) as a least-squares objective, cones; Clarabel defaults."""
    import cvxpy as cp

    from ioc.statistics.moments import utility_rows

    A, B = system.A, system.B
    n, m = B.shape
    K = ioc.estimate_gain(ds)
    Ru = utility_rows(ds).reduced()
    P = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, m), symmetric=True)
    iu, ju = np.triu_indices(n)
    ku, lu = np.triu_indices(m)
    th = cp.hstack([S[iu, ju], R[ku, lu]])
    cons = [B.T @ P == R @ K, A.T @ P + P @ A - K.T @ R @ K + S == 0, S >> 0, R >> 1e-8 * np.eye(m), P >> 0]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(Ru[:, :-1] @ th + Ru[:, -1])), cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver="CLARABEL")
    except cp.error.SolverError:
        return time.perf_counter() - t0, "solver_error", None, None
    return time.perf_counter() - t0, prob.status, S.value, R.value


def bench_sdp(quick):
    rows = []
    cases = [("F-16", None, None)] + [(f"random n={n} m={m}", n, m) for n, m in ((20, 4), (30, 5))]
    for label, n, m in cases:
        if n is None:
            sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
            system, cost, ds = sc.system, sc.cost, sc.dataset()
        else:
            system, cost, ds = random_problem(n, m, seed=n)
        ioc.fit(ds, "sdp", system)  # warm-up (imports)
        reps = 1 if quick else 3
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            r = ioc.fit(ds, "sdp", system)
            times.append(time.perf_counter() - t0)
        row = {"case": label, "n": system.n, "m": system.m, "seconds": min(times), "mode": r.diagnostics["mode"],
               "S_error": relative_error(r.S, cost.S), "R_error": relative_error(r.R, cost.R)}
        pt, status, Sp, Rp = plain_cvxpy(ds, system)
        row.update({"plain_seconds": pt, "plain_status": status,
                    "plain_S_error": None if Sp is None else relative_error(Sp, cost.S)})
        if not quick or system.n <= 20:
            K = cost.lqr(system)[0]
            t0 = time.perf_counter()
            rk = ioc.fit(None, "sdp", system, gain=K, normalize="trace")
            row.update({"cone_path_seconds": time.perf_counter() - t0,
                        "cone_path_gain_error": ioc.gain_error(rk.K, K),
                        "cone_path_family": rk.diagnostics["undetermined"]})
        rows.append(row)
        plain_err = "-" if Sp is None else format(row["plain_S_error"], ".1e")
        print(f"sdp {label}: {row['seconds']:.3f} s ({row['mode']}, S err {row['S_error']:.1e}); plain CVXPY "
              f"{pt:.3f} s ({status}, S err {plain_err})"
              + (f"; gain-alone cone path {row['cone_path_seconds']:.2f} s" if "cone_path_seconds" in row else ""),
              flush=True)
    return rows


#: (n, m) of the cone-path comparison.
CONE_SIZES = {20: 4, 30: 5, 50: 5}


def random_system(n, m, seed):
    """A random stable (A, B), a random cost and its LQR gain (python-control) as the oracle."""
    rng = np.random.default_rng(seed)
    system, cost = _random_plant(rng, n, m)
    return system, cost, cost.lqr(system)[0]


def textbook_cone_model(system, K, normalize):
    """The gain-alone problem as one would first write it: (1), (2) as equalities, the cones, (5).

    ``trace``: trace(R) = 1 and the least ||S||² + ||R||²; ``priess``: R ⪰ I and the least α with
    S ⪯ αI, R ⪯ αI. Clarabel defaults. Returns ``(seconds for build + solve, status, S, R, iterations)``.
    """
    import cvxpy as cp

    A, B = system.A, system.B
    n, m = B.shape
    t0 = time.perf_counter()
    P = cp.Variable((n, n), symmetric=True)
    S = cp.Variable((n, n), symmetric=True)
    R = cp.Variable((m, m), symmetric=True)
    cons = [B.T @ P == R @ K, A.T @ P + P @ A - K.T @ R @ K + S == 0, S >> 0, P >> 0]
    if normalize == "trace":
        cons += [R >> 1e-8 * np.eye(m), cp.trace(R) == 1]
        objective = cp.sum_squares(S) + cp.sum_squares(R)
    else:
        alpha = cp.Variable()
        cons += [R >> np.eye(m), S << alpha * np.eye(n), R << alpha * np.eye(m)]
        objective = alpha
    prob = cp.Problem(cp.Minimize(objective), cons)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            prob.solve(solver="CLARABEL")
        except cp.error.SolverError:
            return time.perf_counter() - t0, "solver_error", None, None, None
    return time.perf_counter() - t0, prob.status, S.value, R.value, prob.solver_stats.num_iters


def _textbook_gain_error(system, K, S, R):
    from ioc.methods.cone import psd_clean

    if S is None:
        return None
    try:
        K_fit, _ = ioc.lqr(system, psd_clean(S, 1e-6)[0], (R + R.T) / 2)
    except Exception:  # a cost the Riccati solver rejects: no gain
        return None
    return ioc.gain_error(K_fit, K)


def _run_sdp(system, K, norm):
    t0, c0 = time.perf_counter(), time.process_time()
    r = ioc.fit(None, "sdp", system, gain=K, normalize=norm)
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
            "status": r.diagnostics["status"],
            "solve_seconds": r.diagnostics["solve_seconds"], "gain_error": ioc.gain_error(r.K, K)}


def _run_textbook(system, K, norm):
    c0 = time.process_time()
    t, status, S, R, iters = textbook_cone_model(system, K, norm)
    return {"seconds": t, "cpu_seconds": time.process_time() - c0, "status": status, "iterations": iters,
            "gain_error": _textbook_gain_error(system, K, S, R)}


def bench_cone_path(sizes, reps, normalizations=("trace", "priess")):
    """sdp's cone path against the textbook model, alternating order, median of per-pair ratios."""
    rows = []
    system, _, K = random_system(6, 2, 0)
    for norm in normalizations:  # warm-up: imports, CVXPY and Clarabel set-up
        ioc.fit(None, "sdp", system, gain=K, normalize=norm)
        textbook_cone_model(system, K, norm)
    for n in sizes:
        m = CONE_SIZES.get(n, max(1, n // 6))
        system, _, K = random_system(n, m, seed=n)
        for norm in normalizations:
            ours, book, ratios, cpu_ratios = [], [], [], []
            for rep in range(reps):
                first, second = (_run_sdp, _run_textbook) if rep % 2 == 0 else (_run_textbook, _run_sdp)
                a, b = first(system, K, norm), second(system, K, norm)
                o, t = (a, b) if rep % 2 == 0 else (b, a)
                ours.append(o)
                book.append(t)
                ratios.append(o["seconds"] / t["seconds"])
                cpu_ratios.append(o["cpu_seconds"] / t["cpu_seconds"])
            errs = [b["gain_error"] for b in book if b["gain_error"] is not None]
            row = {"n": n, "m": m, "normalize": norm, "reps": reps,
                   "sdp_seconds": float(np.median([o["seconds"] for o in ours])),
                   "sdp_solve_seconds": float(np.median([o["solve_seconds"] for o in ours])),
                   "textbook_seconds": float(np.median([b["seconds"] for b in book])),
                   "ratio_median": float(np.median(ratios)), "ratios": ratios,
                   "sdp_cpu_seconds": float(np.median([o["cpu_seconds"] for o in ours])),
                   "textbook_cpu_seconds": float(np.median([b["cpu_seconds"] for b in book])),
                   "cpu_ratio_median": float(np.median(cpu_ratios)), "cpu_ratios": cpu_ratios,
                   "load_average": os.getloadavg()[0],
                   "sdp_gain_error": max(o["gain_error"] for o in ours),
                   "textbook_gain_error": max(errs) if errs else None,
                   "sdp_status": sorted({o["status"] for o in ours}),
                   "textbook_status": sorted({b["status"] for b in book})}
            rows.append(row)
            te = "-" if row["textbook_gain_error"] is None else f"{row['textbook_gain_error']:.1e}"
            print(f"cone path n={n} m={m} {norm}: sdp {row['sdp_seconds']:.2f} s "
                  f"(gain err {row['sdp_gain_error']:.1e}, "
                  f"{'/'.join(row['sdp_status'])}) vs textbook {row['textbook_seconds']:.2f} s (gain err {te}, "
                  f"{'/'.join(row['textbook_status'])}): median ratio {row['ratio_median']:.2f} "
                  f"[{', '.join(f'{r:.2f}' for r in ratios)}], CPU {row['cpu_ratio_median']:.2f} "
                  f"[{', '.join(f'{r:.2f}' for r in cpu_ratios)}], load {row['load_average']:.1f}", flush=True)
    return rows


def cone_markdown(rows):
    lines = ["## sdp cone path vs a textbook CVXPY + Clarabel model (gain alone, side by side)", "",
             f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}; {os.cpu_count()} cores; ratio = "
             "median over repetitions of (ioc.fit end to end) / (textbook build + solve), order alternated; "
             "wall-clock and process CPU time (the latter is less sensitive to other load on a shared machine).",
             "",
             "| n | m | normalize | reps | sdp s | sdp solve s | textbook s | median ratio | sdp CPU s |"
             " textbook CPU s | median CPU ratio | sdp gain error | textbook gain error | sdp status |"
             " textbook status | load |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        te = "-" if r["textbook_gain_error"] is None else f"{r['textbook_gain_error']:.1e}"
        lines.append(f"| {r['n']} | {r['m']} | {r['normalize']} | {r['reps']} | {r['sdp_seconds']:.2f} | "
                     f"{r['sdp_solve_seconds']:.2f} | {r['textbook_seconds']:.2f} | {r['ratio_median']:.2f} | "
                     f"{r['sdp_cpu_seconds']:.2f} | {r['textbook_cpu_seconds']:.2f} | {r['cpu_ratio_median']:.2f} | "
                     f"{r['sdp_gain_error']:.1e} | {te} | {'/'.join(r['sdp_status'])} | "
                     f"{'/'.join(r['textbook_status'])} | {r['load_average']:.1f} |")
    return "\n".join(lines) + "\n"


_ONESHOT_CHILD = r"""
import json, resource, sys, time, tracemalloc
import numpy as np
import ioc
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset
from ioc.core.linalg import relative_error
k = int(sys.argv[1])
rng = np.random.default_rng(6)
n, m = 6, 2
A = rng.standard_normal((n, n)) / np.sqrt(n)
A -= (np.linalg.eigvals(A).real.max() + 0.5) * np.eye(n)
B = rng.standard_normal((n, m))
L = rng.standard_normal((n, n))
cost = ioc.QuadraticCost(L @ L.T / n + 0.1 * np.eye(n), np.diag([1.0, 0.5]))
system = ioc.LinearSystem(A, B)
dt = 0.001
probe = SinusoidProbe(tuple(np.linspace(0.5, 9.0, 8)), 1.0, seed=1)
half = (k // 2 - 1) * dt
specs = (TrajectorySpec(tuple(rng.standard_normal(n)), half, dt, name="expert"),
         TrajectorySpec(tuple(rng.standard_normal(n)), half, dt, probe, name="exploratory"))
ds = simulate_dataset(system, cost, specs, utility="all")
ds = ioc.Dataset(ds.trajectories)   # model-free: K from the estimated gain
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tracemalloc.start()
t0 = time.perf_counter()
r = ioc.fit(ds, "oneshot")
sec = time.perf_counter() - t0
_, peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
t0 = time.perf_counter()
r2 = ioc.fit(ds, "oneshot")
sec_untraced = time.perf_counter() - t0
print(json.dumps({"samples": ds.n_samples, "seconds_traced": sec, "seconds": sec_untraced,
                  "moments_seconds": r2.diagnostics["moments_seconds"],
                  "tracemalloc_peak_MB": peak / 2**20,
                  "maxrss_MB": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "maxrss_before_fit_MB": rss0 / 1024,
                  "data_MB": sum(a.nbytes for tr in ds for a in (tr.t, tr.X, tr.U)) / 2**20,
                  "S_error": relative_error(r.S, cost.S), "R_error": relative_error(r.R, cost.R)}))
"""


def bench_oneshot(quick):
    k = 100_000 if quick else 1_000_000
    out = subprocess.run([sys.executable, "-c", _ONESHOT_CHILD, str(k)], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(out.stderr)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"oneshot {res['samples']} samples n=6 m=2: {res['seconds']:.3f} s (moments {res['moments_seconds']:.3f} s); "
          f"peak traced {res['tracemalloc_peak_MB']:.0f} MB, max RSS {res['maxrss_MB']:.0f} MB "
          f"(before fit {res['maxrss_before_fit_MB']:.0f} MB); S err {res['S_error']:.1e}", flush=True)
    return res


def bench_ratio(quick):
    if importlib.util.find_spec("ioc.methods.hippocampal") is None:
        print("hippocampal not available: ratio skipped")
        return None

    sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
    ds = sc.dataset()
    ioc.fit(ds, "oneshot")
    t0 = time.perf_counter()
    o = ioc.fit(ds, "oneshot")
    t_one = time.perf_counter() - t0
    e_one = relative_error(o.S, sc.cost.S)
    rows = []
    for alpha in (["auto"] if quick else ["auto", 0.5]):
        h = ioc.fit(ds, "hippocampal", alpha=alpha)
        errs = np.array([relative_error(S, sc.cost.S) for S in h.history["S"]])
        target = max(e_one, errs.min())
        first = int(np.argmax(errs <= target)) + 1
        t0 = time.perf_counter()
        h2 = ioc.fit(ds, "hippocampal", alpha=alpha, episodes=first)
        t_h = time.perf_counter() - t0
        rows.append({"alpha": alpha, "target_S_error": target, "episodes": first, "hippocampal_seconds": t_h,
                     "hippocampal_S_error": relative_error(h2.S, sc.cost.S), "oneshot_seconds": t_one,
                     "oneshot_S_error": e_one, "ratio_oneshot_over_hippocampal": t_one / t_h})
        print(f"f16-nondiagonal-expert-utility, alpha={alpha}: oneshot {t_one * 1e3:.1f} ms (S err {e_one:.1e}) vs "
              f"hippocampal {t_h:.2f} s in {first} episodes to S err {target:.1e}: ratio {t_one / t_h:.3g}",
              flush=True)
    return rows


def to_markdown(res):
    lines = ["# Convex IOC benchmarks", "", "## sdp solve time (utility on an exploratory trajectory)", "",
             "| case | n | m | seconds | mode | S error | plain CVXPY s | plain status | plain S error |"
             " gain-alone cone path s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["sdp"]:
        pe = "-" if r["plain_S_error"] is None else f"{r['plain_S_error']:.1e}"
        cp_s = f"{r['cone_path_seconds']:.2f}" if "cone_path_seconds" in r else "-"
        lines.append(f"| {r['case']} | {r['n']} | {r['m']} | {r['seconds']:.3f} | {r['mode']} | {r['S_error']:.1e} |"
                     f" {r['plain_seconds']:.3f} | {r['plain_status']} | {pe} | {cp_s} |")
    o = res["oneshot"]
    lines += ["", "## oneshot on many samples (n = 6, m = 2, moments included)", "",
              f"- samples: {o['samples']}", f"- seconds: {o['seconds']:.3f} (moments {o['moments_seconds']:.3f})",
              f"- tracemalloc peak during the fit: {o['tracemalloc_peak_MB']:.0f} MB; process max RSS "
              f"{o['maxrss_MB']:.0f} MB (data {o['data_MB']:.0f} MB)",
              f"- S error {o['S_error']:.1e}, R error {o['R_error']:.1e}"]
    if res.get("ratio"):
        lines += ["", "## oneshot vs hippocampal to the same accuracy (f16-nondiagonal-expert-utility)", "",
                  "| alpha | target S error | episodes | hippocampal s | oneshot s | ratio |",
                  "|---|---|---|---|---|---|"]
        for r in res["ratio"]:
            lines.append(f"| {r['alpha']} | {r['target_S_error']:.1e} | {r['episodes']} | "
                         f"{r['hippocampal_seconds']:.3f} | {r['oneshot_seconds']:.4f} | "
                         f"{r['ratio_oneshot_over_hippocampal']:.3g} |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller cases, one repetition")
    p.add_argument("--out", default="results/bench")
    p.add_argument("--only", choices=("all", "cone"), default="all",
                   help="'cone': only the cone-path comparison with the textbook model")
    p.add_argument("--sizes", type=int, nargs="+", default=None, help="n of the cone-path comparison")
    p.add_argument("--reps", type=int, default=None, help="repetitions of the cone-path comparison")
    args = p.parse_args(argv)
    sizes = args.sizes or ([20, 30] if args.quick else [20, 30, 50])
    reps = args.reps or (2 if args.quick else 3)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.only == "cone":
        res = {"cone_path": bench_cone_path(sizes, reps)}
        (out / "bench_cone_path.json").write_text(json.dumps(res, indent=2, default=float))
        md = "# Convex IOC benchmarks\n\n" + cone_markdown(res["cone_path"])
        (out / "bench_cone_path.md").write_text(md)
        print("\n" + md)
        return 0
    res = {"quick": args.quick, "sdp": bench_sdp(args.quick), "oneshot": bench_oneshot(args.quick),
           "ratio": bench_ratio(args.quick), "cone_path": bench_cone_path(sizes, reps)}
    (out / "bench_convex.json").write_text(json.dumps(res, indent=2, default=float))
    md = to_markdown(res) + "\n" + cone_markdown(res["cone_path"])
    (out / "bench_convex.md").write_text(md)
    print("\n" + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
