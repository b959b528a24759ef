"""Run every applicable method on one dataset and tabulate the results (``ioc compare``).

A method that refuses the data (no system for a model-based method, no probe for a
model-free one, a cost the data do not determine) appears as a row with its reason; a
method whose solver fails appears with the failure. Nothing is left out silently.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError, IOCError, NotIdentifiableError, SolverError
from .gain import estimate_gain
from .linalg import relative_error
from .methods import get_method, method_names
from .model import Dataset, LinearSystem
from .result import IOCResult
from .riccati import gain_error, lqr

__all__ = ["ComparisonRow", "Comparison", "compare"]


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
    names = method_names() if methods is None else list(methods)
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
    from .pipeline import fit

    start = time.perf_counter()
    try:
        result = fit(dataset, info.name, system, **opts)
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
