"""The trajectory certificate against sdp's on the same data: false alarms and the tolerance ratio (issue 34).

Well-specified random draws (``ioc.data.scenarios.random_scenario(n, m, seed)``, continuous time),
with utility on every sample or on the pure expert trajectory only (a flat valley where the
trajectory fit ends a step or two from sdp's answer), noise-free and at ``--levels``. Each is
fitted by ``sdp`` and ``trajectory`` with the true system. Recorded per fit: refused, certificate
passed, the error in S and R, and the gain and residual tolerances of the trajectory fit over sdp's
on the same data (no looser: a ratio ≤ 1), with the accuracy the fit reports
(``extras["accuracy"]``) and what it returned (``diagnostics["returned"]``).

Usage::

    python comparisons/trajectory_floor.py [--n 6] [--m 1] [--seeds 8] [--levels 0,0.001] [--out DIR]

writes ``OUT/trajectory_floor.md`` and ``OUT/trajectory_floor.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import ioc
from ioc.data.scenarios import random_scenario


def _error(X, X0):
    return float(np.linalg.norm(np.asarray(X) - X0) / np.linalg.norm(X0))


def run_case(n, m, seed, utility, level):
    sc = dataclasses.replace(random_scenario(n, m, seed), utility=utility)
    ds = sc.dataset(seed, noise=level)
    rec = {"n": n, "m": m, "seed": seed, "utility": utility, "level": level}
    for method in ("sdp", "trajectory"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                r = ioc.fit(ds, method, sc.system)
            except ioc.IOCError as exc:
                rec[method] = {"outcome": "refused", "error_type": type(exc).__name__}
                continue
        c = r.certificate
        rec[method] = {"outcome": "ok", "passed": bool(c.passed), "success": bool(r.success),
                       "err": max(_error(r.S, sc.cost.S), _error(r.R, sc.cost.R)),
                       "gain_tolerance": c.gain_tolerance, "residual_tolerance": c.residual_tolerance,
                       "accuracy": float(r.extras.get("accuracy", 0.0)),
                       "returned": r.diagnostics.get("returned"),
                       "failed": [k for k, v in c.checks.items() if not v.get("passed", True)]
                       + (["gain"] if c.gain_error is not None and c.gain_error > c.gain_tolerance else [])}
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=6)
    ap.add_argument("--m", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--levels", default="0,0.001")
    ap.add_argument("--out", default="results/trajectory_floor")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    recs = [run_case(args.n, args.m, s, u, float(lv)) for u in ("all", "expert") for lv in args.levels.split(",")
            for s in range(args.seeds)]
    md = [f"# The trajectory certificate against sdp's\n\n`python comparisons/trajectory_floor.py "
          f"{' '.join(argv or sys.argv[1:])}` — {len(recs)} datasets, {time.time() - t0:.0f} s wall.\n",
          "A false alarm: a fit answered by both methods that comes back without success (certificate failed or "
          "not converged): the data are well specified. Refusals (not identifiable) are counted apart.\n",
          "| utility | noise | both answered | sdp false alarms | trajectory false alarms | returned the start | "
          "gain tol / sdp's: median, max | residual tol / sdp's: median, max |", "|---|---|---|---|---|---|---|---|"]
    for u in ("all", "expert"):
        for lv in sorted({r["level"] for r in recs}):
            mine = [r for r in recs if r["utility"] == u and r["level"] == lv]
            both = [r for r in mine if r["sdp"]["outcome"] == "ok" and r["trajectory"]["outcome"] == "ok"]
            fa = {k: sum(not r[k]["success"] for r in both) for k in ("sdp", "trajectory")}
            start = sum(str(r["trajectory"]["returned"]).startswith("the convex warm start") for r in both)
            cells = []
            for key in ("gain_tolerance", "residual_tolerance"):
                ratio = [r["trajectory"][key] / r["sdp"][key] for r in both if r["trajectory"][key] and r["sdp"][key]]
                cells.append(f"{np.median(ratio):.2g}, {max(ratio):.2g}" if ratio else "—")
            md.append(f"| {u} | {lv:g} | {len(both)} of {len(mine)} | {fa['sdp']} | {fa['trajectory']} | {start} | "
                      + " | ".join(cells) + " |")
    (out / "trajectory_floor.md").write_text("\n".join(md) + "\n")
    (out / "trajectory_floor.json").write_text(json.dumps({"records": recs}, default=float, indent=1))
    print("\n".join(md))


if __name__ == "__main__":
    main()
