"""Scaling: time and peak memory against the number of states n and the data length.

Per method, on log–log axes with the fitted slope written on each curve. Writes
OUT/results.json (incremental, --resume), OUT/scaling.md and OUT/scaling.png.

    python comparisons/scaling.py --out results/scaling [--quick]
"""

from __future__ import annotations

import sys

import numpy as np
from cases import scaling_case
from common import fit_slope, markdown_table, out_dir, sweep_options, sweep_parser

from ioc.apps.sweep import run_cases

METHODS = ("oneshot", "sdp", "hippocampal", "trajectory", "utility-ls")
# Largest size each method is run at (the trajectory fit's NLP grows with the samples it fits).
MAX_N = {"trajectory": 10, "hippocampal": 20}
MAX_SAMPLES = {"trajectory": 20_000, "hippocampal": 1_000_000}
N_GRID = (3, 6, 10, 20, 30)
M_OF_N = {3: 1, 6: 2, 10: 2, 20: 4, 30: 5}
SAMPLE_GRID = (1_000, 10_000, 100_000, 1_000_000)
# The paper's fixed α = 0.5 diverges on many random plants; the adaptive step is timed instead.
OPTIONS = {"hippocampal": {"alpha": "auto"}}


def build_cases(methods, n_grid, sample_grid):
    cases = []
    for method in methods:
        opts = OPTIONS.get(method, {})
        cases += [{"method": method, "n": n, "m": M_OF_N[n], "samples": 0, "seed": 0, "options": opts}
                  for n in n_grid if n <= MAX_N.get(method, 30)]
        cases += [{"method": method, "n": 3, "m": 1, "samples": k, "seed": 0, "options": opts}
                  for k in sample_grid if k <= MAX_SAMPLES.get(method, 10 ** 7)]
    return cases


def plot(records, methods, path):
    from ioc.apps.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    slopes = {}
    for col, (key, label) in enumerate((("n", "number of states n"), ("samples", "samples"))):
        for row, (metric, ylabel) in enumerate((("seconds", "seconds"), ("peak_mb", "peak memory [MiB]"))):
            ax = axes[row, col]
            for m in methods:
                sel = [r for r in records if r["case"]["method"] == m and r.get("status") == "ok"
                       and (bool(r["case"]["samples"]) == (key == "samples"))]
                if not sel:
                    continue
                x = np.array([r[key] for r in sel], float)
                y = np.array([r[metric] for r in sel], float)
                order = np.argsort(x)
                slope = fit_slope(x, y)
                slopes[(m, key, metric)] = slope
                line, = ax.loglog(x[order], y[order], marker="o", label=f"{m} (slope {slope:.2f})")
                ax.annotate(f"{slope:.2f}", (x[order][-1], y[order][-1]), color=line.get_color(), fontsize=8)
            ax.set(xlabel=label, ylabel=ylabel)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize="x-small")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return slopes


def main(argv=None):
    p = sweep_parser(__doc__.splitlines()[0], "results/scaling")
    p.add_argument("--methods", default=",".join(METHODS))
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    n_grid, sample_grid = (N_GRID[:3], SAMPLE_GRID[:2]) if args.quick else (N_GRID, SAMPLE_GRID)
    out = out_dir(args.out)
    # One case at a time per core: timings of concurrent cases would disturb each other.
    records = run_cases(scaling_case, build_cases(methods, n_grid, sample_grid), backend=args.backend,
                        n_jobs=args.jobs or 1, scheduler=args.scheduler, results_path=out / "results.json",
                        resume=args.resume, progress=False if args.quiet else None, **sweep_options(args))
    slopes = plot(records, methods, out / "scaling.png")
    rows = [[r["case"]["method"], r.get("n", r["case"]["n"]), r.get("samples", "-"),
             f"{r['seconds']:.3f}" if r.get("status") == "ok" else r.get("status"),
             f"{r['peak_mb']:.1f}" if r.get("status") == "ok" else r.get("error", r.get("reason", ""))[:60],
             f"{r['S_error']:.1e}" if r.get("status") == "ok" else ""] for r in records]
    md = ["# Scaling", "", markdown_table(["method", "n", "samples", "seconds", "peak MiB", "err S"], rows), "",
          "Fitted log–log slopes:", "",
          markdown_table(["method", "against", "metric", "slope"],
                         [[m, k, met, f"{s:.2f}"] for (m, k, met), s in sorted(slopes.items())]),
          "", "![scaling](scaling.png)"]
    (out / "scaling.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
