"""Run every applicable method on one dataset and tabulate the results (``ioc compare``).

A method that refuses the data (no system for a model-based method, no probe for a
model-free one, a cost the data do not determine) appears as a row with its reason; a
method whose solver fails appears with the failure. Nothing is left out silently.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, IOCError, NotIdentifiableError, SolverError
from .gain import estimate_gain
from .linalg import relative_error
from .lqr import gain_error, lqr
from .methods import METHODS, get_method
from .model import Dataset, LinearSystem
from .result import IOCResult

__all__ = ["ComparisonRow", "Comparison", "compare", "run_compare_cli"]


@dataclass
class ComparisonRow:
    """One method's outcome on the dataset."""

    method: str
    status: str  # "ok", "refused" (the data do not allow it) or "failed" (the solver failed)
    reason: str = ""
    S_error: float | None = None
    R_error: float | None = None
    gain_error: float | None = None
    gain_source: str = ""
    converged: bool | None = None
    iterations: int | None = None
    seconds: float | None = None
    result: IOCResult | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("method", "status", "reason", "S_error", "R_error", "gain_error",
                                             "gain_source", "converged", "iterations", "seconds")}
        out["result"] = None if self.result is None else self.result.to_dict()
        return out


@dataclass
class Comparison:
    """All rows, plus what they were measured against."""

    rows: list
    K_expert: np.ndarray
    truth: dict | None
    source: str

    def table(self) -> str:
        """Plain-text table: method, S/R errors, gain error, converged, iterations, seconds."""
        head = ["method", "rel. err S", "rel. err R", "gain err", "converged", "iterations", "seconds"]
        lines = []
        for r in self.rows:
            if r.status != "ok":
                lines.append([r.method, f"{r.status}: {r.reason}"])
                continue
            lines.append([r.method, _fmt(r.S_error), _fmt(r.R_error), _fmt(r.gain_error),
                          "yes" if r.converged else "NO", "-" if r.iterations is None else str(r.iterations),
                          f"{r.seconds:.3f}"])
        widths = [max(len(head[i]), *(len(ln[i]) for ln in lines if len(ln) > 2)) for i in range(len(head))]
        out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
        for ln in lines:
            out.append("  ".join(c.ljust(w) for c, w in zip(ln, widths)) if len(ln) > 2 else
                       f"{ln[0].ljust(widths[0])}  {ln[1]}")
        return "\n".join(out)

    def markdown_table(self) -> str:
        head = "| method | rel. err S | rel. err R | gain err | converged | iterations | seconds |"
        out = [head, "|" + "---|" * 7]
        for r in self.rows:
            if r.status != "ok":
                out.append(f"| {r.method} | {r.status}: {r.reason} | | | | | |")
            else:
                out.append(f"| {r.method} | {_fmt(r.S_error)} | {_fmt(r.R_error)} | {_fmt(r.gain_error)} | "
                           f"{'yes' if r.converged else 'no'} | {'-' if r.iterations is None else r.iterations} | "
                           f"{r.seconds:.3f} |")
        return "\n".join(out)

    def as_dict(self) -> dict:
        return {"source": self.source, "K_expert": self.K_expert, "truth": self.truth,
                "rows": [r.as_dict() for r in self.rows]}


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.2e}"


def compare(dataset: Dataset, methods=None, *, system=None, truth=None, options=None, callback=None) -> Comparison:
    """Fit ``dataset`` with each method and measure every result the same way.

    Parameters
    ----------
    dataset : Dataset
    methods : list of str, optional
        Default: every registered method.
    system : LinearSystem, optional
        Needed by the model-based methods; ``dataset.system`` is used when not given.
    truth : dict, optional
        ``S`` and ``R`` (and optionally ``K``) for the error columns.
    options : dict, optional
        ``{method: {keyword: value}}`` passed to each method.
    callback : callable, optional
        ``callback(i, total, note)`` after each method (progress).

    Returns
    -------
    Comparison
        The gain error is ``||K(Ŝ, R̂) - K̂_e|| / ||K̂_e||`` with ``K(Ŝ, R̂)`` from ``lqr`` when
        the system is known, otherwise the method's own gain (``gain_source`` says which).
    """
    names = list(METHODS) if methods is None else list(methods)
    for name in names:
        get_method(name)
    system = LinearSystem.coerce(system) if system is not None else dataset.system
    options = options or {}
    K_expert = estimate_gain(dataset)
    rows = []
    for i, name in enumerate(names):
        info = get_method(name)
        if info.model_based and system is None:
            rows.append(ComparisonRow(name, "refused", "model-based: needs the system (--system SYS.json)"))
        else:
            rows.append(_run_one(info, dataset, system, truth, K_expert, options.get(name, {})))
        if callback is not None:
            callback(i + 1, len(names), name)
    return Comparison(rows, K_expert, truth, str(dataset.meta.get("scenario") or dataset.meta.get("source", "")))


def _run_one(info, dataset, system, truth, K_expert, opts) -> ComparisonRow:
    start = time.perf_counter()
    try:
        result = info.load()(dataset, system, **opts)
    except NotIdentifiableError as exc:
        return ComparisonRow(info.name, "refused", " ".join(str(exc).split()))
    except (SolverError, InputError) as exc:
        return ComparisonRow(info.name, "failed", " ".join(str(exc).split()),
                             seconds=time.perf_counter() - start)
    except IOCError as exc:
        return ComparisonRow(info.name, "failed", " ".join(str(exc).split()))
    row = ComparisonRow(info.name, "ok", converged=bool(result.converged), iterations=result.iterations,
                        seconds=float(result.seconds), result=result)
    if truth is not None:
        row.S_error = relative_error(result.S, truth["S"])
        row.R_error = relative_error(result.R, truth["R"])
    try:
        K = lqr(system, result.S, result.R)[0] if system is not None else result.K
        row.gain_source = "lqr(S, R)" if system is not None else "method's own gain"
        row.gain_error = gain_error(K, K_expert)
    except SolverError as exc:
        row.gain_source = f"lqr failed: {exc}"
    return row


# --------------------------------------------------------------------------- report


def write_report(comp: Comparison, out: Path) -> list[Path]:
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


def _paragraph(r: ComparisonRow) -> str:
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


def _figures(comp: Comparison, out: Path) -> list[Path]:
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


# --------------------------------------------------------------------------- CLI


def run_compare_cli(args) -> int:
    """``ioc compare (SCENARIO | DATA.csv [--system] [--truth]) [--methods] [--out]``."""
    from .io import read_csv, read_system, read_truth
    from .progress import Progress
    from .scenarios import SCENARIOS

    if args.source in SCENARIOS:
        sc = SCENARIOS[args.source]
        dataset = sc.dataset(seed=args.seed, noise=args.noise)
        system = read_system(args.system) if args.system else sc.system
        truth = read_truth(args.truth) if args.truth else sc.truth()
    elif Path(args.source).suffix.lower() == ".csv" or Path(args.source).exists():
        system = read_system(args.system) if args.system else None
        dataset = read_csv(args.source, system)
        truth = read_truth(args.truth) if args.truth else None
    else:
        raise InputError(f"{args.source!r} is neither a built-in scenario ({', '.join(SCENARIOS)}) nor a CSV file")
    methods = None
    if args.methods:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
        if not methods:
            raise InputError("--methods is empty")
    names = list(METHODS) if methods is None else methods
    options = {}
    for name in names:
        info = get_method(name)
        try:
            options[name] = info.cli_kwargs(args)
        except ModuleNotFoundError:
            options[name] = {}
    bar = Progress(len(names), "compare", enabled=False if args.quiet else None)
    try:
        comp = compare(dataset, methods, system=system, truth=truth, options=options,
                       callback=lambda i, total, note="": bar.update(i, note))
    finally:
        bar.close()
    print(comp.table())
    if args.out:
        files = write_report(comp, Path(args.out))
        print(f"report: {files[0]} ({', '.join(p.name for p in files[1:])})")
    return 0
