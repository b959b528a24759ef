"""Run every applicable method on one dataset and tabulate the results (``ioc compare``).

A method that refuses the data (no system for a model-based method, no probe for a
model-free one, a cost the data do not determine) appears as a row with its reason; a
method whose solver fails appears with the failure. Nothing is left out silently.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..core.linalg import relative_error
from ..core.riccati import gain_error, lqr
from ..data.dataset import Dataset
from ..data.model import LinearSystem
from ..errors import InputError, IOCError, NotIdentifiableError, SolverError
from ..methods import get_method, method_names
from ..pipeline import fit
from ..result import IOCResult
from ..statistics.gain import estimate_gain
from ..statistics.hold import check_hold

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from ..core.hints import Progress, SystemLike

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
    #: Exit code of the refusal or failure (docs/design.md §5), 0 for "ok".
    exit_code: int = 0
    #: Factor applied to (S, R) before comparing with the truth (the data leave the scale open).
    truth_scale: float | None = None
    #: ``‖S_std‖ / ‖S‖`` from the result's uncertainty (None when not estimated).
    S_spread: float | None = None
    #: Registry name of the method (``method`` is the row's label, e.g. the paper's α = 0.5 row).
    method_name: str = ""
    #: ``‖Ŝ - S‖ / ‖S_std‖`` and the same for R: the error against the Cramér–Rao bound (:func:`ioc.crlb`).
    S_over_bound: float | None = None
    R_over_bound: float | None = None

    @property
    def certificate_cell(self) -> str:
        """``passed (r× tol.)`` or ``FAILED (r× tol.)``, ``r`` the worse of the two figure / tolerance ratios."""
        c = None if self.result is None else self.result.certificate
        if c is None:
            return NOT_APPLICABLE
        r = c.worst_ratio
        return ("passed" if c.passed else "FAILED") + ("" if r is None else f" ({r:.3g}× tol.)")

    @property
    def S_half_width(self) -> float | None:
        """``z ‖S_std‖ / ‖S‖``: the half-width of the row's intervals of S at their level, relative to ‖S‖."""
        if self.S_spread is None or self.result is None or self.result.uncertainty is None:
            return None
        return z_of(self.result.uncertainty["level"]) * self.S_spread

    @property
    def trusted(self) -> bool:
        return self.status == "ok" and self.result is not None and self.result.success

    def as_dict(self) -> dict:
        out = {k: getattr(self, k) for k in ("method", "method_name", "status", "reason", "S_error", "R_error",
                                             "gain_error", "gain_source", "converged", "iterations", "seconds",
                                             "truth_scale")}
        out["result"] = None if self.result is None else self.result.to_dict()
        out["certificate"] = self.certificate_cell
        out["S_spread"] = self.S_spread
        out["S_over_bound"], out["R_over_bound"] = self.S_over_bound, self.R_over_bound
        return out


@dataclass
class Comparison:
    """All rows, plus what they were measured against.

    Attributes
    ----------
    rows : list of ComparisonRow
        One per method: ``status`` (``"ok"``, ``"refused"`` or ``"failed"``), the errors against
        the truth, the gain error, ``result`` (the :class:`~ioc.result.IOCResult`) or ``reason``.
    K_expert : ndarray
        The expert's gain estimated from the data, which every gain error is measured against.
    truth : dict or None
    source : str
        Where the data came from (the scenario's name or the file).

    See Also
    --------
    compare : Builds it.

    Examples
    --------
    >>> import ioc
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> comparison = ioc.compare(scenario.dataset(), ["oneshot", "utility-ls"], truth=scenario.truth(),
    ...                          uncertainty=None)
    >>> [(row.method, row.status, row.S_error < 1e-9) for row in comparison.rows]
    [('oneshot', 'ok', True), ('utility-ls', 'ok', True)]
    >>> print(comparison.table())  # doctest: +ELLIPSIS
    method      rel. err S  rel. err R  ±S (95 % CI)  gain err  err/CRLB S, R  certificate (figure/tol.)  ...
    ...
    oneshot     ...
    utility-ls  ...
    """

    rows: list
    K_expert: np.ndarray
    truth: dict | None
    source: str
    #: The data and the system the methods were fitted to (for :func:`ioc.plot_fit` in the report).
    dataset: Dataset | None = field(default=None, repr=False)
    system: LinearSystem | None = field(default=None, repr=False)
    #: The Cramér–Rao bound of the design at the truth (:func:`ioc.crlb`), where the truth is known.
    bound: dict | None = None
    #: Why there is no bound (no truth, a design that leaves the cost open, noise-free data), or "".
    bound_note: str = ""

    def table(self) -> str:
        """Plain-text table: method, S/R errors, gain error, converged, iterations, seconds, note.

        Every row has every column ("—" where a figure does not apply), so a refused or failed
        method keeps the alignment; its reason goes in the last column.
        """
        head = _head(self.rows)
        lines = [_cells(r) for r in self.rows]
        widths = [max([len(head[i])] + [len(ln[i]) for ln in lines]) for i in range(len(head) - 1)]
        out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)) + "  " + head[-1],
               "  ".join("-" * w for w in widths) + "  " + "-" * len(head[-1])]
        out += ["  ".join(c.ljust(w) for c, w in zip(ln, widths)) + ("  " + ln[-1] if ln[-1] else "") for ln in lines]
        return "\n".join(ln.rstrip() for ln in out)

    def markdown_table(self) -> str:
        head = "| " + " | ".join(_head(self.rows)) + " |"
        out = [head, "|" + "---|" * len(_head(self.rows))]
        for r in self.rows:
            out.append("| " + " | ".join(c.replace("|", "\\|") for c in _cells(r)) + " |")
        return "\n".join(out)

    @property
    def succeeded(self) -> list:
        """The rows with an answer."""
        return [r for r in self.rows if r.status == "ok"]

    def exit_code(self) -> int:
        """0 when some method gave an answer; else the code of why none did (docs/design.md §5).

        3 (the data do not determine the answer) when any method refused the data for that
        reason, else 4 when a solver failed, else 2 (every method lacked an input, e.g. the system).
        """
        if self.succeeded or not self.rows:
            return 0
        codes = {r.exit_code for r in self.rows}
        for code in (3, 4, 2):
            if code in codes:
                return code
        return max(codes)

    def trust(self) -> str:
        """In words: which methods' answers can be trusted, and why the others cannot."""
        ok = [r.method for r in self.rows if r.trusted]
        flagged = [r for r in self.rows if r.status == "ok" and not r.trusted]
        refused = [r.method for r in self.rows if r.status != "ok"]
        out = []
        if ok:
            out.append(f"Trust: {', '.join(ok)} — converged, and certified against the data's own noise and "
                       "quadrature error.")
        else:
            out.append("Trust: no method's answer is certified on these data.")
        for r in flagged:
            out.append(f"Do not trust {r.method} as it stands: {r.result.message}"
                       if r.result is not None else f"Do not trust {r.method}.")
        if refused:
            out.append(f"Refused or failed (no answer): {', '.join(refused)}.")
        return "\n".join(out)

    def estimates(self) -> str:
        """The recovered S and R of each method that gave an answer (for runs without a truth)."""
        out = []
        with np.printoptions(precision=6, suppress=True, linewidth=100):
            for r in self.succeeded:
                out.append(f"{r.method}:")
                for key in ("S", "R"):
                    text = np.array2string(np.asarray(getattr(r.result, key)))
                    out.append(f"  {key} =")
                    out += ["    " + ln for ln in text.splitlines()]
        return "\n".join(out)

    def as_dict(self) -> dict:
        return {"source": self.source, "K_expert": self.K_expert, "truth": self.truth,
                "rows": [r.as_dict() for r in self.rows], "crlb": self.bound, "crlb_note": self.bound_note}


#: The row of the paper's fixed-step rule (α = 0.5) beside the robust default.
PAPER_ROW = "hippocampal (paper, α = 0.5)"

#: Shown where a figure does not apply (not measured, or meaningless for this row).
NOT_APPLICABLE = "—"


def z_of(level: float) -> float:
    """The normal quantile of a two-sided interval at ``level`` (intervals are ``estimate ± z·std``)."""
    from ..core.distributions import normal_quantile

    return float(normal_quantile(0.5 + float(level) / 2))


def interval_level(rows) -> float:
    """The level of the rows' intervals (a comparison asks every method for the same)."""
    return next((r.result.uncertainty["level"] for r in rows if r.result is not None and r.result.uncertainty), 0.95)


def _head(rows) -> list:
    """The table's column labels: the interval's level and what the certificate's ratio is, said in the head."""
    return ["method", "rel. err S", "rel. err R", f"±S ({100 * interval_level(rows):g} % CI)", "gain err",
            "err/CRLB S, R", "certificate (figure/tol.)", "converged", "iterations", "seconds", "note"]


def _fmt(v) -> str:
    return NOT_APPLICABLE if v is None else f"{v:.2e}"


def _cells(r) -> list:
    """The table cells of one row (the same for the text and the markdown table)."""
    if r.status != "ok":
        secs = NOT_APPLICABLE if r.seconds is None else f"{r.seconds:.3f}"
        return [r.method, *[NOT_APPLICABLE] * 6, r.status, NOT_APPLICABLE, secs, r.reason]
    notes = []
    if r.truth_scale is not None:
        notes.append(f"errors after scaling (S, R) by {r.truth_scale:.4g} to the truth's tr R")
    if r.gain_error is None and r.gain_source:
        notes.append(f"gain error: {r.gain_source}")
    half = r.S_half_width  # the same half-width as the report's paragraph (not one standard error)
    spread = NOT_APPLICABLE if half is None else f"{100 * half:.2g}%"
    if half is not None and half >= 1:
        spread += " (open)"
        notes.append("the intervals of S do not close: the data leave it essentially undetermined")
    bound = (NOT_APPLICABLE if r.S_over_bound is None else f"{r.S_over_bound:.3g}, {r.R_over_bound:.3g}")
    return [r.method, _fmt(r.S_error), _fmt(r.R_error), spread, _fmt(r.gain_error), bound, r.certificate_cell,
            "yes" if r.converged else "NO",
            NOT_APPLICABLE if r.iterations is None else str(r.iterations), f"{r.seconds:.3f}", "; ".join(notes)]


def _check_truth(truth, dataset) -> dict | None:
    """The truth's S and R must have the data's sizes (an input error naming both)."""
    if truth is None:
        return None
    if not isinstance(truth, dict) or "S" not in truth or "R" not in truth:
        raise InputError("truth must be a dict with the true 'S' and 'R'")
    out = dict(truth)
    for key, size, what in (("S", dataset.n, "states"), ("R", dataset.m, "inputs")):
        M = np.atleast_2d(np.asarray(truth[key], dtype=float))
        if M.shape != (size, size):
            raise InputError(f"the truth's {key} is {M.shape[0]}×{M.shape[1]} but the data have {size} {what} "
                             f"(n={dataset.n}, m={dataset.m}): the truth is for another system")
        out[key] = M
    if truth.get("K") is not None:
        K = np.atleast_2d(np.asarray(truth["K"], dtype=float))
        if K.shape != (dataset.m, dataset.n):
            raise InputError(f"the truth's K is {K.shape[0]}×{K.shape[1]} but the data need "
                             f"{dataset.m}×{dataset.n}")
    return out


#: Modules a method imports on first use; imported before any timing so that no method's
#: seconds include the import (the first method would otherwise absorb it).
_HEAVY_IMPORTS = ("scipy.linalg", "scipy.optimize", "control", "cvxpy", "clarabel", "casadi")


def _warm_up(names) -> None:
    import importlib

    for name in names:
        get_method(name)
    for module in _HEAVY_IMPORTS:
        try:
            importlib.import_module(module)
        except ImportError:
            pass


def compare(dataset: Dataset, methods: Sequence[str] | None = None, *, system: SystemLike | None = None,
            truth: Mapping[str, Any] | None = None, options: Mapping[str, Mapping[str, Any]] | None = None,
            callback: Progress | None = None, uncertainty: str | None = "auto", samples: int = 50,
            hold: str = "auto", crlb: bool = True) -> Comparison:
    """Fit ``dataset`` with each method and measure every result the same way.

    Parameters
    ----------
    dataset : Dataset
    methods : list of str, optional
        Default: every registered method.
    system : LinearSystem or "identify", optional
        Needed by the model-based methods; ``dataset.system`` is used when not given.
        ``"identify"``: every method is fitted with the data's own estimate of ``[A B]``
        (:func:`ioc.fit`'s ``system="identify"``, probed data), the gain error uses the system
        each fit identified, and the Cramér–Rao bound is the model-free one (the system unknown).
    truth : dict, optional
        ``S`` and ``R`` (and optionally ``K``) for the error columns.
    options : dict, optional
        ``{method: {keyword: value}}`` passed to each method.
    callback : callable, optional
        ``callback(i, total, note)`` after each method (progress).
    uncertainty : {"auto", "bootstrap", "linearized", None}
        Each method's uncertainty (the ``±S`` column: the half-width of the 95 % intervals of S
        relative to ``‖S‖``, ``z ‖S_std‖ / ‖S‖``, as the report states it); None to skip.
    samples : int
        Bootstrap resamples per method (fewer than a single fit's default: a comparison runs many).
    hold : {"auto", "smooth", "foh", "zoh"}
        How the input moved between samples, for every fit (:func:`ioc.fit`).
    crlb : bool
        Where the truth is known, rate each error against the Cramér–Rao bound of the design at the
        truth (:func:`ioc.crlb`, noise estimated from the data; model-based when the system is known):
        the ``err/CRLB`` column, ``‖Ŝ - S‖ / ‖S_std‖`` (about 1 for an efficient estimator).

    Returns
    -------
    Comparison
        The gain error is ``||K(Ŝ, R̂) - K̂_e|| / ||K̂_e||`` with ``K(Ŝ, R̂)`` from ``lqr`` when
        the system is known, otherwise the method's own gain (``gain_source`` says which).

    Raises
    ------
    InputError
        An unknown method, or a truth whose shapes do not fit the data. A method the data do
        not allow, or whose solver fails, is a row (``"refused"``, ``"failed"``), not an error.

    See Also
    --------
    fit : One method.
    Comparison : The rows and the table.
    method_names : The default ``methods``.

    Examples
    --------
    >>> import ioc
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> comparison = ioc.compare(scenario.dataset(), ["oneshot", "utility-ls"], truth=scenario.truth(),
    ...                          uncertainty=None)
    >>> [row.method for row in comparison.succeeded]
    ['oneshot', 'utility-ls']
    >>> print(comparison.trust())
    Trust: oneshot, utility-ls — converged, and certified against the data's own noise and quadrature error.
    """
    names = method_names() if methods is None else list(methods)
    for name in names:
        get_method(name)
    check_hold(hold, dataset.is_discrete)
    identify = isinstance(system, str)
    if identify and system != "identify":
        raise InputError(f"system must be a LinearSystem, (A, B), a control.StateSpace or 'identify', got {system!r}")
    system = "identify" if identify else LinearSystem.coerce(system) if system is not None else dataset.system
    truth = _check_truth(truth, dataset)
    options = options or {}
    _warm_up(names)
    K_expert = estimate_gain(dataset)
    rows = []
    runs = [(name, name, options.get(name, {})) for name in names]
    if "hippocampal" in names and "alpha" not in options.get("hippocampal", {}):
        # the paper's own rule beside the robust default (issue: the paper's method in its own regime)
        at = names.index("hippocampal")
        runs.insert(at, (PAPER_ROW, "hippocampal", {**options.get("hippocampal", {}), "alpha": 0.5}))
    for i, (label, name, opts) in enumerate(runs):
        info = get_method(name)
        if info.model_based and system is None:
            rows.append(ComparisonRow(label, "refused", "model-based: needs the system (A, B)", exit_code=2,
                                      method_name=name))
        else:
            row = _run_one(info, dataset, system, truth, K_expert, opts, uncertainty, samples, hold)
            row.method, row.method_name = label, name
            rows.append(row)
        if callback is not None:
            callback(i + 1, len(runs), label)
    if identify:  # the report's system: the one the fits identified (the same data: the same estimate)
        system = next((_identified(row.result) for row in rows if row.result is not None
                       and _identified(row.result) is not None), None)
        bound, note = _bound(dataset, None, truth, hold) if crlb else (None, "not asked for")
    else:
        bound, note = _bound(dataset, system, truth, hold) if crlb else (None, "not asked for")
    if bound is not None:
        for row in rows:
            if row.S_error is not None:
                scale = row.truth_scale or 1.0
                row.S_over_bound = float(np.linalg.norm(scale * row.result.S - truth["S"]) /
                                         max(np.linalg.norm(bound["S_std"]), 1e-300))
                row.R_over_bound = float(np.linalg.norm(scale * row.result.R - truth["R"]) /
                                         max(np.linalg.norm(bound["R_std"]), 1e-300))
    return Comparison(rows, K_expert, truth, str(dataset.meta.get("scenario") or dataset.meta.get("source", "")),
                      dataset, system, bound, note)


#: A bound below this (relative to the truth) says the data carry no noise the estimate can see: not shown.
_NOISELESS = 1e-7


def _identified(result):
    """The system a ``system="identify"`` fit estimated (its ``diagnostics["system"]``), or None."""
    note = result.diagnostics.get("system") or {}
    if note.get("source") != "identified":
        return None
    return LinearSystem(np.asarray(note["A"], float), np.asarray(note["B"], float), note.get("dt"))


def _bound(dataset, system, truth, hold):
    """``(bound or None, note)``: the Cramér–Rao bound of the design at the truth."""
    if truth is None:
        return None, "no truth"
    from ..assess.crlb import crlb

    try:
        bound = crlb(dataset, system, truth, hold=hold)
    except IOCError as exc:
        return None, " ".join(str(exc).split())
    if np.linalg.norm(bound["S_std"]) < _NOISELESS * np.linalg.norm(truth["S"]):
        return None, "the data show no measurement noise: the bound is zero to the model's accuracy"
    return bound, ""


def _run_one(info, dataset, system, truth, K_expert, opts, uncertainty=None, samples=50,
             hold="auto") -> ComparisonRow:

    start = time.perf_counter()
    try:
        result = fit(dataset, info.name, system, uncertainty=uncertainty, samples=samples, hold=hold, **opts)
    except NotIdentifiableError as exc:
        return ComparisonRow(info.name, "refused", " ".join(str(exc).split()), exit_code=exc.exit_code)
    except (SolverError, InputError) as exc:
        return ComparisonRow(info.name, "failed", " ".join(str(exc).split()),
                             seconds=time.perf_counter() - start, exit_code=exc.exit_code)
    except IOCError as exc:
        return ComparisonRow(info.name, "failed", " ".join(str(exc).split()), exit_code=exc.exit_code)
    row = ComparisonRow(info.name, "ok", converged=bool(result.converged), iterations=result.iterations,
                        seconds=float(result.seconds), result=result)
    if result.uncertainty is not None:
        row.S_spread = float(np.linalg.norm(result.uncertainty["S_std"]) / max(np.linalg.norm(result.S), 1e-300))
    if truth is not None:
        S, R = result.S, result.R
        if opts.get("normalize") is not None or opts.get("R_fixed") is not None or not dataset.has_utility:
            # The data fix the cost only up to scale: compare in the truth's normalisation (tr R).
            tr = float(np.trace(np.atleast_2d(R)))
            if tr > 0:
                row.truth_scale = float(np.trace(truth["R"])) / tr
                S, R = row.truth_scale * S, row.truth_scale * R
        row.S_error = relative_error(S, truth["S"])
        row.R_error = relative_error(R, truth["R"])
    if isinstance(system, str):  # "identify": the system this fit estimated
        system = _identified(result)
    if system is None:
        # Without the system the recovered cost cannot be turned into a gain; the method's own
        # gain is the estimate it started from, so a zero "error" would say nothing.
        row.gain_source = "not applicable without the system"
        return row
    try:
        K = lqr(system, result.S, result.R)[0]
        row.gain_source = "lqr(S, R)"
        row.gain_error = gain_error(K, K_expert)
    except SolverError as exc:
        row.gain_source = f"lqr failed: {exc}"
    return row
