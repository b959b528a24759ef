"""The comparison report: ``report.md``, ``results.json`` and figures (``ioc compare --out DIR``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .methods import get_method

__all__ = ["write_report"]


def write_report(comp, out: Path) -> list[Path]:
    """Write ``report.md``, ``results.json`` and the PNG figures into ``out``; return the files."""
    from .io import write_json

    out.mkdir(parents=True, exist_ok=True)
    files = [out / "results.json"]
    write_json(comp.as_dict(), files[0])
    figs = _figures(comp, out)
    md = [f"# Method comparison: {comp.source}", "", comp.markdown_table(), ""]
    md.append("Gain error: ||K(Ŝ, R̂) − K̂_e|| / ||K̂_e||, with K̂_e the least-squares expert gain (eq. 7).")
    md.append("")
    for r in comp.rows:
        md.append(f"## {r.method}")
        md.append("")
        md.append(get_method(r.method).summary + ".")
        md.append("")
        md.append(_paragraph(r))
        md.append("")
    if figs:
        md.append("## Figures")
        md.append("")
        md += [f"![{p.stem}]({p.name})" for p in figs]
    (out / "report.md").write_text("\n".join(md) + "\n")
    return [out / "report.md", *files, *figs]


def _paragraph(r) -> str:
    if r.status == "refused":
        return f"Refused the data: {r.reason}"
    if r.status == "failed":
        return f"Failed: {r.reason}"
    res = r.result
    parts = []
    if r.S_error is not None:
        parts.append(f"Recovered S with relative error {r.S_error:.2e} and R with {r.R_error:.2e}.")
    if r.gain_error is not None:
        parts.append(f"Its gain ({r.gain_source}) matches the expert's to a relative error of {r.gain_error:.2e}.")
    parts.append(f"{'Converged' if r.converged else 'Did not converge'}"
                 + (f" after {r.iterations} iterations" if r.iterations is not None else "")
                 + f" in {r.seconds:.3f} s.")
    parts += [f"Warning: {w}" for w in res.warnings]
    return " ".join(parts)


def _figures(comp, out: Path) -> list[Path]:
    from .plots import heatmap, pyplot

    plt = pyplot()
    files = []
    ok = [r for r in comp.rows if r.status == "ok"]
    if ok and comp.truth is not None:
        # rows: S and R; columns: the truth, then each method (shared colour scale per row)
        cols = [("true", comp.truth["S"], comp.truth["R"])] + [(r.method, r.result.S, r.result.R) for r in ok]
        n, m = np.atleast_2d(comp.truth["S"]).shape[0], np.atleast_2d(comp.truth["R"]).shape[0]
        fig, axes = plt.subplots(2, len(cols), figsize=(2.4 * len(cols), 2.4 + 2.4 * max(m / n, 0.45)),
                                 squeeze=False, gridspec_kw={"height_ratios": [n, max(m, 0.45 * n)]})
        for k, (label, S, R) in enumerate(cols):
            heatmap(axes[0, k], S, f"S {label}", ref=comp.truth["S"])
            heatmap(axes[1, k], R, f"R {label}", ref=comp.truth["R"])
        fig.tight_layout()
        files.append(out / "heatmaps.png")
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    if ok:
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 3.8))
        names = [r.method for r in ok]
        x = np.arange(len(ok))
        series = [("S", [r.S_error for r in ok]), ("R", [r.R_error for r in ok]), ("gain", [r.gain_error for r in ok])]
        for j, (label, vals) in enumerate(series):
            if all(v is not None for v in vals):
                a1.bar(x + (j - 1) * 0.27, np.maximum(vals, 1e-17), 0.27, label=label)
        a1.set_yscale("log")
        a1.set_xticks(x, names, rotation=20)
        a1.set_ylabel("relative error")
        a1.set_title("errors")
        a1.legend()
        a2.bar(x, [r.seconds for r in ok], color="tab:gray")
        a2.set_yscale("log")
        a2.set_xticks(x, names, rotation=20)
        a2.set_ylabel("seconds")
        a2.set_title("time")
        fig.tight_layout()
        files.append(out / "errors_times.png")
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    hip = next((r for r in ok if r.method == "hippocampal" and r.result.history), None)
    if hip is not None:
        from . import plots

        fig, (ac, ad) = plt.subplots(1, 2, figsize=(11, 3.8))
        plots.plot_hippocampal_convergence(ac, ad, hip.result, comp.truth)
        fig.tight_layout()
        files.append(out / "hippocampal_convergence.png")
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    return files
