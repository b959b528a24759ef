"""When does the state output error (b) beat the input residuals (a)? A noise sweep.

    python comparisons/trajectory_objectives.py [--quick] [--out results/trajectory_objectives]

``f16-nondiagonal`` (system and hidden cost), 10 trajectories of 10 s at dt = 0.01 s from
random initial states, every second one with a sum-of-sinusoids probe. Relative measurement
noise of 0.1 %, 1 % and 5 % on x, u and ξ (the probe v is known exactly). Two utility
settings: measured on every sample (``all``) and only on the pure expert trajectories
(``expert``). For each, the trajectory fit with objective (a) ``input``, (b) ``state`` and
(a)+(b) ``both`` (the utility term (c) is on in all three), and the convex ``sdp`` solution.
Reported: median over seeds of the relative errors of S, R and K, and the median time.

Writes ``trajectory_objectives.md`` and ``trajectory_objectives.json`` into ``--out``.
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
from ioc.errors import IOCError  # noqa: E402

NOISE = (0.001, 0.01, 0.05)
OBJECTIVES = ("input", "state", "both")


def specs(seed: int, count: int = 10):
    rng = np.random.default_rng(1000 + seed)
    out = []
    for i in range(count):
        x0 = tuple(rng.uniform(-1.0, 1.0, 3))
        probe = SinusoidProbe((0.7, 1.9, 4.3, 8.9), (1.0, 0.8, 0.5, 0.3), seed=10 * seed + i) if i % 2 else None
        out.append(TrajectorySpec(x0, 10.0, 0.01, probe, name=f"{'probe' if probe else 'expert'}{i}"))
    return tuple(out)


def run_case(noise, utility, seed):

    sc = ioc.get_scenario("f16-nondiagonal")
    truth = sc.truth()
    ds = simulate_dataset(sc.system, sc.cost, specs(seed), utility, noise=noise, seed=seed)
    rows = []
    fits = [(obj, lambda obj=obj: ioc.fit(ds, "trajectory", sc.system, objective=obj)) for obj in OBJECTIVES]
    fits.append(("sdp", lambda: ioc.fit(ds, "sdp", sc.system)))
    for name, fit in fits:
        t0 = time.perf_counter()
        try:
            r = fit()
            row = {"S_error": relative_error(r.S, truth["S"]), "R_error": relative_error(r.R, truth["R"]),
                   "K_error": relative_error(r.K, truth["K"]), "status": r.diagnostics.get("return_status", "ok")}
        except IOCError as exc:
            row = {"S_error": None, "R_error": None, "K_error": None, "status": f"{type(exc).__name__}: {exc}"}
        row.update({"noise": noise, "utility": utility, "seed": seed, "method": name,
                    "seconds": time.perf_counter() - t0})
        rows.append(row)
        print(f"noise {noise:g} utility {utility} seed {seed} {name:6s} "
              + " ".join(f"{k} {row[k]:.2e}" if row[k] is not None else f"{k} -"
                         for k in ("S_error", "R_error", "K_error")) + f"  {row['seconds']:.1f} s", flush=True)
    return rows


def summarise(rows):
    table = []
    for utility in dict.fromkeys(r["utility"] for r in rows):
        for noise in NOISE:
            for method in (*OBJECTIVES, "sdp"):
                sel = [r for r in rows if r["utility"] == utility and r["noise"] == noise and r["method"] == method]
                if not sel:
                    continue

                def med(key, sel=sel):
                    v = [r[key] for r in sel if r[key] is not None]
                    return float(np.median(v)) if v else None

                table.append({"utility": utility, "noise": noise, "method": method, "seeds": len(sel),
                              "failures": sum(r["S_error"] is None for r in sel),
                              "S_error": med("S_error"), "R_error": med("R_error"), "K_error": med("K_error"),
                              "seconds": med("seconds")})
    return table


def markdown(table) -> str:
    from common import markdown_table

    def f(v):
        return "-" if v is None else f"{v:.2e}"

    label = {"input": "(a) input", "state": "(b) state", "both": "(a)+(b) both", "sdp": "sdp (convex)"}
    out = []
    for utility in dict.fromkeys(r["utility"] for r in table):
        out.append(f"\nUtility measured on: **{utility}** samples "
                   f"({'every trajectory' if utility == 'all' else 'the pure expert trajectories only'}); "
                   "median over seeds; (c) is on in every trajectory fit.\n")
        rows = [[f"{r['noise'] * 100:g} %", label[r["method"]], f(r["S_error"]), f(r["R_error"]), f(r["K_error"]),
                 f"{r['seconds']:.1f}", r["failures"]] for r in table if r["utility"] == utility]
        out.append(markdown_table(["noise", "objective", "S error", "R error", "K error", "s", "failures"], rows))
    return "\n".join(out) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/trajectory_objectives")
    p.add_argument("--quick", action="store_true", help="one seed")
    p.add_argument("--seeds", type=int, default=3)
    args = p.parse_args(argv)
    from common import out_dir, write_json

    seeds = range(1 if args.quick else args.seeds)
    rows = []
    for utility in ("all", "expert"):
        for noise in NOISE:
            for seed in seeds:
                rows += run_case(noise, utility, seed)
    table = summarise(rows)
    md = "# Trajectory fit: input (a) vs state (b) objective\n\n" + (__doc__.split("\n\n")[2]) + "\n" + markdown(table)
    out = out_dir(args.out)
    (out / "trajectory_objectives.md").write_text(md)
    write_json({"table": table, "runs": rows}, out / "trajectory_objectives.json")
    print(md)


if __name__ == "__main__":
    main()
