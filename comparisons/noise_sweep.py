"""Noise sweep: noise levels × seeds × methods, error-against-noise curves.

Writes OUT/results.json (incrementally; --resume continues an interrupted sweep),
OUT/noise_sweep.md, OUT/noise_sweep.png (median and interquartile band of the S, R and
gain errors against the relative noise level) and OUT/calibration.png (each method's empirical
coverage of the truth by its intervals against their nominal level, pooled over the noisy levels
and seeds: calibrated intervals lie on the diagonal; comparisons/calibration.py is the benchmark).

    python comparisons/noise_sweep.py --out results/noise [--backend dask --scheduler tcp://…]
"""

from __future__ import annotations

import sys
from itertools import product

import numpy as np
from cases import noise_case
from common import markdown_table, out_dir, quartiles, sweep_options, sweep_parser

from ioc.apps.sweep import case_id, load_results, run_cases
from ioc.core.outputs import atomic_path, atomic_write_text
from ioc.methods import method_names

DEFAULT_METHODS = "oneshot,sdp,hippocampal,trajectory,utility-ls"


def build_cases(scenario, noises, seeds, methods):
    return [{"scenario": scenario, "noise": float(nz), "seed": int(s), "method": m}
            for nz, s, m in product(noises, range(seeds), methods)]


def summarise(records, methods, noises):
    """``{method: {metric: [(noise, q25, q50, q75), ...]}}`` over the successful cases."""
    out = {}
    for m in methods:
        out[m] = {}
        for metric in ("S_error", "R_error", "gain_error_true"):
            rows = []
            for nz in noises:
                vals = [r.get(metric) for r in records if r["case"]["method"] == m and r["case"]["noise"] == nz
                        and r.get("status") == "ok"]
                rows.append((nz, *quartiles(vals)))
            out[m][metric] = rows
    return out


def plot(summary, path):
    from ioc.apps.plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, (metric, label) in zip(axes, (("S_error", "S"), ("R_error", "R"), ("gain_error_true", "gain"))):
        for m, per in summary.items():
            arr = np.array(per[metric], float)
            if np.isnan(arr[:, 2]).all():
                continue
            line, = ax.plot(arr[:, 0], arr[:, 2], marker="o", label=m)
            ax.fill_between(arr[:, 0], arr[:, 1], arr[:, 3], color=line.get_color(), alpha=0.2)
        ax.set_xscale("symlog", linthresh=1e-4)
        ax.set_yscale("log")
        ax.set(xlabel="relative noise σ", ylabel=f"relative error of {label}", title=f"{label}: median and IQR")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def coverage_curves(records, methods, nominal):
    """``{method: (coverage at each nominal level, entries)}`` from the cases' ``z`` (noisy levels only)."""
    from scipy.stats import norm

    out = {}
    for m in methods:
        z = np.abs([v for r in records if r["case"]["method"] == m and r["case"]["noise"] > 0
                    and r.get("status") == "ok" for v in r.get("z", [])])
        if z.size:
            out[m] = (np.array([np.mean(z <= norm.ppf(0.5 + q / 2)) for q in nominal]), z.size)
    return out


def plot_calibration(curves, nominal, path):
    from ioc.apps.plots import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5, 5))
    for m, (cov, size) in curves.items():
        ax.plot(nominal, cov, marker=".", label=f"{m} ({size} entries)")
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="calibrated")
    ax.set(xlabel="nominal level of the intervals", ylabel="empirical coverage of the truth", xlim=(0, 1),
           ylim=(0, 1), title="calibration of the uncertainty")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main(argv=None):
    """Run the sweep; Ctrl-C ends it with exit code 130 and one line (finished cases are kept)."""
    try:
        return _main(argv)
    except KeyboardInterrupt:
        print("error: interrupted; the finished cases are kept in results.json (rerun with --resume to continue)",
              file=sys.stderr)
        return 130


def _main(argv=None):
    p = sweep_parser(__doc__.splitlines()[0], "results/noise")
    p.add_argument("--scenario", default="f16-nondiagonal")
    p.add_argument("--noise", default="0,0.001,0.01,0.05", help="comma-separated relative noise levels")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--methods", default=DEFAULT_METHODS)
    args = p.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    unknown = sorted(set(methods) - set(method_names()))
    if unknown:
        p.error(f"unknown method(s): {', '.join(unknown)}")
    noises = [float(v) for v in args.noise.split(",")]
    seeds = args.seeds
    if args.quick:
        noises, seeds = noises[:2], min(seeds, 2)
    out = out_dir(args.out)
    cases = build_cases(args.scenario, noises, seeds, methods)
    previous = {r["id"] for r in load_results(out / "results.json")} if args.resume else set()
    reused = sum(case_id(c) in previous for c in cases)
    records = run_cases(noise_case, cases, backend=args.backend, n_jobs=args.jobs, scheduler=args.scheduler,
                        results_path=out / "results.json", resume=args.resume,
                        progress=False if args.quiet else None, meta={"scenario": args.scenario},
                        **sweep_options(args))
    print(f"computed {len(cases) - reused} cases, reused {reused} from {out / 'results.json'}")
    summary = summarise(records, methods, noises)
    plot(summary, out / "noise_sweep.png")
    nominal = np.unique(np.r_[np.linspace(0.05, 0.99, 24), 0.95])
    curves = coverage_curves(records, methods, nominal)
    if curves:
        plot_calibration(curves, nominal, out / "calibration.png")
    rows = []
    for m, per in summary.items():
        for i, nz in enumerate(noises):
            rows.append([m, f"{nz:g}", *(f"{per[k][i][2]:.2e}" for k in ("S_error", "R_error", "gain_error_true"))])
    failed = [r for r in records if r.get("status") != "ok"]
    md = [f"# Noise sweep on {args.scenario}", "", f"{len(records)} cases ({seeds} seeds), backend {args.backend}.",
          "", markdown_table(["method", "noise", "median err S", "median err R", "median gain err"], rows), ""]
    if failed:
        md += ["## Cases that did not give an answer", ""]
        md += [f"- {r['id']}: {r.get('status')}: {r.get('reason') or r.get('error', '')}" for r in failed]
    if curves:
        at95 = int(np.argmin(np.abs(nominal - 0.95)))
        md += ["", "## Calibration of the intervals (noisy levels pooled)", "",
               markdown_table(["method", "entries", f"coverage at nominal {nominal[at95]:.2f}"],
                              [[m, str(size), f"{cov[at95]:.3f}"] for m, (cov, size) in curves.items()]),
               "", "![calibration](calibration.png)"]
    md += ["", "![noise sweep](noise_sweep.png)"]
    atomic_write_text(out / "noise_sweep.md", "\n".join(md) + "\n")
    print("\n".join(md[:6 + len(rows)]))
    print(f"wrote {out / 'noise_sweep.md'}, {out / 'noise_sweep.png'}, {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
