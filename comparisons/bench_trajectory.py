"""Trajectory-fit benchmark: solve time and IPOPT iterations, and scaling with the data.

    python comparisons/bench_trajectory.py [--quick] [--out results/bench]

1. n = 3 (``f16-nondiagonal``: two 10 s trajectories at dt = 0.01 s, 2002 samples) for each
   objective (goal: under 1 s);
2. n = 6, m = 2: a random stabilisable system and cost (fixed seed), one expert and one probed
   trajectory of 10 s at dt = 0.01 s (goal: under 10 s);
3. time per trajectory as the number of F-16 trajectories (10 s each, random initial states,
   every second one probed) grows from 1 to 20.

"solve" is IPOPT's own time; "total" adds the convex warm start, the input presolve (for the
state term) and building the NLP. Noise-free data, default options (warm start from ``sdp``).

Writes ``bench_trajectory.md`` and ``bench_trajectory.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ioc  # noqa: E402
from ioc.core.linalg import relative_error  # noqa: E402
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset  # noqa: E402

OBJECTIVES = ("input", "state", "both")


def random_problem(n=6, m=2, seed=6):
    """A random stabilisable (A, B) (one unstable mode) with a random cost; expert + probed data."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A -= (np.linalg.eigvals(A).real.max() - 0.2) * np.eye(n)  # the rightmost eigenvalue at +0.2
    B = rng.standard_normal((n, m))
    system = ioc.LinearSystem(A, B)
    assert system.is_stabilizable()
    L = rng.standard_normal((n, n))
    G = rng.standard_normal((m, m))
    cost = ioc.QuadraticCost(L @ L.T / n + 0.1 * np.eye(n), G @ G.T / m + 0.5 * np.eye(m))
    probe = SinusoidProbe((0.6, 1.7, 3.1, 4.9, 7.3, 9.1), 0.5, seed=seed)
    specs = (TrajectorySpec(tuple(rng.uniform(-1, 1, n)), 10.0, 0.01, name="expert"),
             TrajectorySpec(tuple(rng.uniform(-1, 1, n)), 10.0, 0.01, probe, name="exploratory"))
    return system, cost, simulate_dataset(system, cost, specs, "all", seed=seed)


def f16_trajectories(count, seed=0):
    sc = ioc.get_scenario("f16-nondiagonal")
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(count):
        probe = SinusoidProbe((0.7, 1.9, 4.3, 8.9), (1.0, 0.8, 0.5, 0.3), seed=i) if i % 2 else None
        specs.append(TrajectorySpec(tuple(rng.uniform(-1, 1, 3)), 10.0, 0.01, probe, name=str(i)))
    return sc.system, sc.cost, simulate_dataset(sc.system, sc.cost, tuple(specs), "all", seed=seed)


def timed_fit(ds, system, cost, objective, reps):
    best = None
    for _ in range(reps):
        t0 = time.perf_counter()
        r = ioc.fit(ds, "trajectory", system, objective=objective)
        total = time.perf_counter() - t0
        if best is None or total < best["total_seconds"]:
            d = r.diagnostics
            best = {"objective": objective, "total_seconds": total, "solve_seconds": d["solve_seconds"],
                    "iterations": d["iter_count"], "presolve_iterations": d["presolve_iterations"],
                    "S_error": relative_error(r.S, cost.S), "R_error": relative_error(r.R, cost.R),
                    "samples": ds.n_samples, "trajectories": len(ds), "variables": d["n_variables"]}
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/bench")
    p.add_argument("--quick", action="store_true")
    args = p.parse_args(argv)
    from common import markdown_table, out_dir, write_json

    reps = 1 if args.quick else 2
    sc = ioc.get_scenario("f16-nondiagonal")
    ioc.fit(sc.dataset(), "trajectory", sc.system, objective="input")  # warm-up: imports, CasADi plugins
    sizes = []
    for label, (system, cost, ds), goal in (("n=3 m=1 (F-16)", (sc.system, sc.cost, sc.dataset()), 1.0),
                                           ("n=6 m=2 (random)", random_problem(), 10.0)):
        for obj in OBJECTIVES:
            row = timed_fit(ds, system, cost, obj, reps)
            row.update({"case": label, "goal_seconds": goal})
            sizes.append(row)
            print(f"{label} {obj:5s}: total {row['total_seconds']:.2f} s, IPOPT {row['solve_seconds']:.2f} s, "
                  f"{row['iterations']} iterations (+{row['presolve_iterations']} presolve), "
                  f"S err {row['S_error']:.1e}", flush=True)
    counts = (1, 5, 10) if args.quick else (1, 2, 5, 10, 20)
    scaling = []
    for c in counts:
        system, cost, ds = f16_trajectories(c)
        for obj in ("input", "both"):
            row = timed_fit(ds, system, cost, obj, 1)
            row["seconds_per_trajectory"] = row["total_seconds"] / c
            scaling.append(row)
            print(f"{c:2d} trajectories {obj:5s}: total {row['total_seconds']:.2f} s "
                  f"({row['seconds_per_trajectory']:.2f} s per trajectory), {row['iterations']} iterations", flush=True)

    md = ["# Trajectory fit benchmark", "", __doc__.split("\n\n")[2], "",
          "## Solve time and iterations", "",
          markdown_table(["case", "objective", "total s", "IPOPT s", "iterations (+presolve)", "goal s", "S error",
                          "R error"],
                         [[r["case"], r["objective"], f"{r['total_seconds']:.2f}", f"{r['solve_seconds']:.2f}",
                           f"{r['iterations']} (+{r['presolve_iterations']})", f"< {r['goal_seconds']:g}",
                           f"{r['S_error']:.1e}", f"{r['R_error']:.1e}"] for r in sizes]),
          "", "## Time per trajectory (F-16, 1001 samples each)", "",
          markdown_table(["trajectories", "objective", "samples", "total s", "s per trajectory", "iterations",
                          "S error"],
                         [[r["trajectories"], r["objective"], r["samples"], f"{r['total_seconds']:.2f}",
                           f"{r['seconds_per_trajectory']:.3f}", r["iterations"], f"{r['S_error']:.1e}"]
                          for r in scaling]), ""]
    out = out_dir(args.out)
    (out / "bench_trajectory.md").write_text("\n".join(md))
    write_json({"sizes": sizes, "scaling": scaling, "quick": args.quick}, out / "bench_trajectory.json")
    print("\n".join(md))


if __name__ == "__main__":
    main()
