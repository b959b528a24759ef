"""Calibration of the uncertainty: do nominal 95 % intervals cover the truth about 95 % of the time?

For each plant, noise level and method, ``--seeds`` datasets are simulated with random initial
states (the designs differ, as users' do) and fitted with ``uncertainty=`` the method's
``auto`` choice (or ``--kind``). Pooled over the seeds and the distinct entries of S and R:

- ``coverage``: the fraction of entries whose interval holds the truth (goal 0.90–0.98);
- ``median |z|``: the median of ``|estimate - truth| / std`` (a standard normal gives 0.67; goal
  0.5–0.85: intervals neither too narrow nor uselessly wide);
- ``cost``: the time of the uncertainty relative to the fit alone.

Usage: ``python comparisons/calibration.py [--seeds N] [--methods LIST] [--noise 1e-3,1e-2]
[--samples B] [--jobs J] [--out DIR] [--table-only] [--by-plant]`` (writes ``table.md``, ``runs.jsonl``, appended fit by
fit so that a run cut short keeps its seeds and a rerun resumes, and ``calibration.png``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

import ioc

PLANTS = ("f16-nondiagonal", "two-mass-mimo", "dc-servo-200hz")


def _dataset(plant, seed, noise):
    sc = ioc.get_scenario(plant)
    rng = np.random.default_rng(1000 + seed)
    specs = tuple(dataclasses.replace(s, x0=tuple(rng.standard_normal(len(s.x0)) * np.abs(s.x0).max()))
                  for s in sc.specs)
    return dataclasses.replace(sc, specs=specs).dataset(seed=seed, noise=noise), sc


def one(plant, method, seed, noise, kind, samples):
    ds, sc = _dataset(plant, seed, noise)
    try:
        t0 = time.perf_counter()
        plain = ioc.fit(ds, method, certify=False)
        t_fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = ioc.fit(ds, method, certify=False, uncertainty=kind, samples=samples, seed=seed)
        t_unc = time.perf_counter() - t0 - t_fit
    except ioc.IOCError as exc:
        return {"plant": plant, "method": method, "seed": seed, "noise": noise, "refused": str(exc)[:120]}
    del plain
    u = r.uncertainty
    if u is None:  # the fit stands but its uncertainty could not be estimated (a warning says why)
        return {"plant": plant, "method": method, "seed": seed, "noise": noise,
                "refused": next((w for w in r.warnings if "uncertainty" in w), "no uncertainty")[:120]}
    iu = np.triu_indices(sc.cost.S.shape[0])
    ju = np.triu_indices(sc.cost.R.shape[0])
    z = np.concatenate([((r.S - sc.cost.S) / u["S_std"])[iu], ((r.R - sc.cost.R) / u["R_std"])[ju]])
    return {"plant": plant, "method": method, "seed": seed, "noise": noise, "kind": u["method"],
            "note": r.diagnostics["uncertainty"]["note"], "open": any("do not close" in w for w in r.warnings),
            "z": z.tolist(), "fit_seconds": t_fit,
            # the pipeline's own timing of the uncertainty (the difference of two fits' times is noisier)
            "uncertainty_seconds": float(r.diagnostics["uncertainty"].get("seconds", max(t_unc, 0.0)))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    ap.add_argument("--methods", default="oneshot,utility-ls,sdp,hippocampal,trajectory")
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--noise", default="1e-3,1e-2")
    ap.add_argument("--kind", default="auto", choices=("auto", "bootstrap", "linearized"))
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="results/calibration")
    ap.add_argument("--table-only", action="store_true", help="rebuild the table and plot from the log")
    ap.add_argument("--by-plant", action="store_true", help="a row per plant too, beside the pooled one")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    plants = [p for p in args.plants.split(",") if p]
    levels = [float(x) for x in args.noise.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"  # one line per fit, appended as it finishes: a cut-short run keeps its seeds
    rows = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    done = {(r["plant"], r["method"], r["seed"], r["noise"]) for r in rows}
    # seed by seed (every method, plant and level in turn): a run cut short has all of them, with fewer seeds
    work = [(p, m, s, lv) for s in range(args.seeds) for m in methods for p in plants for lv in levels
            if (p, m, s, lv) not in done]
    print(f"{len(work)} fits to run ({len(done)} logged)", file=sys.stderr)
    if args.table_only:
        work = []
    with log.open("a") as fh:
        if args.jobs > 1:
            from joblib import Parallel, delayed

            results = Parallel(n_jobs=args.jobs, batch_size=2, return_as="generator")(
                delayed(one)(*w, args.kind, args.samples) for w in work)
        else:
            results = (one(*w, args.kind, args.samples) for w in work)
        for row in results:
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            rows.append(row)
    rows = [r for r in rows if r["method"] in methods and r["noise"] in levels and r["plant"] in plants]
    lines = ["| method | noise | plant | kind | seeds | fits | refused | coverage (95 %) | median abs(z) "
             "| uncertainty / fit time |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    curves = {}
    for m in methods:
        for lv in levels:
            for plant in ["pooled"] + (plants if args.by_plant and len(plants) > 1 else []):
                mine = [r for r in rows if r["method"] == m and r["noise"] == lv and plant in ("pooled", r["plant"])]
                ok = [r for r in mine if "z" in r]
                if not ok:
                    lines.append(f"| {m} | {lv:g} | {plant} | - | - | {len(mine)} | {len(mine)} | - | - | - |")
                    continue
                z = np.abs(np.concatenate([r["z"] for r in ok]))
                cost = np.median([r["uncertainty_seconds"] / max(r["fit_seconds"], 1e-9) for r in ok])
                kinds = sorted({r["kind"] for r in ok})
                kind = ("/".join(f"{k} {sum(r['kind'] == k for r in ok)}" for k in kinds) if len(kinds) > 1
                        else kinds[0])
                seeds = len({r["seed"] for r in mine})
                lines.append(f"| {m} | {lv:g} | {plant} | {kind} | {seeds} | {len(mine)} | {len(mine) - len(ok)} | "
                             f"{np.mean(z <= 1.959964):.3f} | {np.median(z):.2f} | {cost:.2f}× |")
                if plant == "pooled":
                    curves[(m, lv)] = z
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    print(table)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from scipy.stats import norm

        nominal = np.linspace(0.05, 0.99, 40)
        fig, ax = plt.subplots(figsize=(5, 5))
        for (m, lv), z in curves.items():
            ax.plot(nominal, [np.mean(z <= norm.ppf(0.5 + q / 2)) for q in nominal], label=f"{m} σ={lv:g}")
        ax.plot([0, 1], [0, 1], "k--", lw=1)
        ax.set_xlabel("nominal level")
        ax.set_ylabel("empirical coverage")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "calibration.png", dpi=120)
    except Exception as exc:  # the table is the result; a missing plot is not a failure
        print(f"(no plot: {exc})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
