"""The one result type every method returns (modelled on SciPy's ``OptimizeResult``)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .core.outputs import atomic_write_text, dumps_json, jsonable
from .errors import CertificateWarning, ConvergenceWarning, category_of

__all__ = ["IOCResult", "Summary"]


@dataclass
class IOCResult:
    """Recovered cost and everything needed to judge it.

    Attributes
    ----------
    method : str
    S, R : ndarray
        Recovered state and input weights.
    P : ndarray or None
        Riccati solution (value-function kernel) for ``(S, R)``.
    K : ndarray
        Gain of the recovered cost.
    converged : bool
        Whether the method's own solve met its stopping test (False when an iteration stopped at its
        budget). Neither the certificate nor a precision statement changes it.
    success : bool
        ``converged`` and the certificate passed: the one flag to filter on.
    status : str
        ``"certified"``, ``"not-certified"`` (the certificate failed, or was not computed) or
        ``"not-converged"`` (the solve stopped on a budget).
    message : str
        One sentence saying which, and why.
    iterations : int or None
    seconds : float
    warnings : list of str
    diagnostics : dict
        Method-specific facts: ranks, residuals, solver status, ...
    history : dict of ndarray
        Per-iteration arrays (e.g. ``"K"``, ``"P"``, ``"S"``, ``"R"`` of shape (i, ...)).
    certificate : Certificate or None
        The certificate of the fit (:mod:`ioc.assess.certificate`).
    uncertainty : dict or None
        Elementwise standard errors and intervals, when :func:`ioc.fit` was asked for them.
    dt : float or None
        Sampling period of a discrete-time result (None: continuous time).
    N : ndarray or None
        Cross weight of the cost ``x'Sx + 2x'Nu + u'Ru`` (``cross=True``; None otherwise).
    x_ref, u_ref : ndarray or None
        The operating point ``(x*, u*)`` of an expert ``u = u* - K (x - x*)``, whose cost is in
        deviations from it (``offset=True``; None otherwise).

    Notes
    -----
    Names: ioc's ``S`` (the state weight, as in the paper) is python-control's ``Q`` (also
    readable as ``result.Q``); ioc's ``P`` (the Riccati solution) is python-control's ``S``.

    See Also
    --------
    fit : Returns it.
    scipy.optimize.OptimizeResult : The model: attributes, item access, ``keys()``, ``success``, ``status``
        and ``message``.
    statsmodels.regression.linear_model.RegressionResults.summary : The model of :meth:`summary`.

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> result = ioc.fit(ioc.get_scenario("f16-nondiagonal").dataset(), "oneshot")
    >>> result.success, result.status, result.converged
    (True, 'certified', True)
    >>> result.message
    'certified: the solve converged and the certificate passed'
    >>> np.round(result["R"], 6)  # item access, as OptimizeResult's
    array([[2.]])
    >>> result.keys()[:9]  # mapping access, as OptimizeResult's
    ['method', 'S', 'R', 'P', 'K', 'converged', 'success', 'status', 'message']
    >>> print(result.summary())  # doctest: +ELLIPSIS, +NORMALIZE_WHITESPACE
    ioc fit: oneshot
    ==============================================================================
    Method:      oneshot                    Status:      certified
    ...
                  estimate       std err         lower         upper
    ------------------------------------------------------------------------------
    S[0,0]      5.0000e+00             —             —             —
    S[0,1]      2.0000e+00             —             —             —
    ...
    R[0,0]      2.0000e+00             —             —             —
    ==============================================================================
    Certificate (false-alarm level 0.01): passed
    ...
    >>> sorted(result.to_dict())[:5]
    ['K', 'N', 'P', 'R', 'S']
    >>> result.N is None, result.x_ref is None  # no cross term (cross=True), no operating point (offset=True)
    (True, True)
    >>> bool((result.Q == result.S).all())  # python-control's name of the state weight
    True
    """

    method: str
    S: np.ndarray
    R: np.ndarray
    P: np.ndarray | None
    K: np.ndarray
    converged: bool = True
    iterations: int | None = None
    seconds: float = 0.0
    warnings: list = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)
    history: dict = field(default_factory=dict, repr=False)
    #: :class:`ioc.certificate.Certificate` of the fit (None only where no data and no system allow one).
    certificate: Any = None
    #: Elementwise standard errors and intervals (:mod:`ioc.uncertainty`), when asked for.
    uncertainty: dict | None = None
    #: Sampling period of a discrete-time result (None: continuous time).
    dt: float | None = None
    #: The Cramér–Rao bound of the data design (:func:`ioc.crlb`: ``S_std``, ``R_std``), when asked for.
    crlb: dict | None = None
    #: Internal: what the certificate and the uncertainty need from the solve (not serialised).
    extras: dict = field(default_factory=dict, repr=False)
    #: Cross weight of the cost ``x'Sx + 2x'Nu + u'Ru`` (``cross=True``; None otherwise).
    N: np.ndarray | None = None
    #: Operating point ``(x*, u*)`` of an expert ``u = u* - K (x - x*)`` (``offset=True``; None otherwise).
    x_ref: np.ndarray | None = None
    u_ref: np.ndarray | None = None

    @property
    def success(self) -> bool:
        return self.status == "certified"

    @property
    def status(self) -> str:
        if not self.converged:
            return "not-converged"
        if self.certificate is None or not self.certificate.passed:
            return "not-certified"
        return "certified"

    @property
    def message(self) -> str:

        status = self.status

        def first(category):
            return next((str(w) for w in self.warnings if issubclass(category_of(w), category)), None)

        if status == "not-converged":
            return "not converged: " + (first(ConvergenceWarning) or "the solve stopped before its stopping test was "
                                        "met")
        if status == "not-certified":
            if self.certificate is None:
                return "not certified: " + (first(CertificateWarning) or "no certificate was computed (certify=False)")
            return "not certified: " + (first(CertificateWarning) or "the certificate failed")
        return "certified: the solve converged and the certificate passed"

    @property
    def Q(self) -> np.ndarray:
        """The state weight ``S`` under python-control's name (``control.lqr(A, B, Q, R)``)."""
        return self.S

    # OptimizeResult-style mapping access: result["S"], result.keys(), dict(result)
    def keys(self) -> list:
        """The result's keys, as ``OptimizeResult.keys()``: its attributes and ``success``, ``status``, ``message``."""
        names = [f.name for f in fields(self) if f.name != "extras"]
        at = names.index("converged") + 1
        return names[:at] + ["success", "status", "message"] + names[at:]

    def __getitem__(self, key):
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key) -> bool:
        return key in self.keys()

    def __iter__(self):
        return iter(self.keys())

    def get(self, key, default=None):
        return getattr(self, key) if key in self.keys() else default

    def values(self) -> list:
        return [getattr(self, k) for k in self.keys()]

    def items(self) -> list:
        return [(k, getattr(self, k)) for k in self.keys()]

    def conf_int(self, level: float | None = None) -> dict:
        """Elementwise confidence intervals ``{"S": (lower, upper), "R": ..., "K": ..., "P": ...}``.

        Parameters
        ----------
        level : float, optional
            The coverage; the uncertainty's own level (0.95 unless asked otherwise) by default.
            Intervals are ``estimate ± q·std`` with ``q`` Student's t quantile of the level at each
            entry's degrees of freedom where the uncertainty has them (``S_dof``: a sandwich), else
            the normal one (docs/design.md §8), so another level rescales the same standard errors.

        Returns
        -------
        dict of (ndarray, ndarray)
            For each matrix the uncertainty reaches (``K`` and ``P`` where the result has them).

        Raises
        ------
        InputError
            The fit was not asked for its uncertainty, or a level outside (0, 1).

        Examples
        --------
        >>> import ioc
        >>> data = ioc.get_scenario("f16-nondiagonal").dataset(seed=2, noise=1e-3)
        >>> r = ioc.fit(data, "utility-ls", uncertainty="linearized")
        >>> lower, upper = r.conf_int()["R"]
        >>> bool(lower[0, 0] < r.R[0, 0] < upper[0, 0])
        True
        >>> wide, narrow = r.conf_int(0.99)["S"], r.conf_int(0.5)["S"]
        >>> bool((wide[1] - wide[0] >= narrow[1] - narrow[0]).all())
        True
        """
        from .errors import InputError

        u = self.uncertainty
        if u is None:
            raise InputError("the result has no uncertainty: fit with uncertainty='auto' (or 'bootstrap', "
                             "'linearized') for intervals")
        if level is None:
            level = float(u["level"])
        if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0 < float(level) < 1:
            raise InputError(f"level must be a number strictly between 0 and 1, got {level!r}")
        same = np.isclose(float(level), float(u["level"]), rtol=0, atol=1e-12)
        out = {}
        for key in ("S", "R", "K", "P"):
            std = u.get(f"{key}_std")
            if std is None or getattr(self, key) is None:
                continue
            if same and u.get(f"{key}_lower") is not None:
                out[key] = (np.asarray(u[f"{key}_lower"], float), np.asarray(u[f"{key}_upper"], float))
            else:
                z = _z(level)
                if u.get(f"{key}_dof") is not None:  # a sandwich's intervals: Student's t at each entry's dof
                    from .core.distributions import student_quantile

                    z = student_quantile(0.5 + float(level) / 2, np.asarray(u[f"{key}_dof"], float))
                est = np.asarray(getattr(self, key), float)
                out[key] = (est - z * np.asarray(std, float), est + z * np.asarray(std, float))
        return out

    def to_dict(self) -> dict[str, Any]:
        """The result JSON of docs/design.md §5 (history is not included)."""
        return {
            "method": self.method,
            "S": jsonable(self.S),
            "R": jsonable(self.R),
            "P": None if self.P is None else jsonable(self.P),
            "K": jsonable(self.K),
            "converged": bool(self.converged),
            "success": bool(self.success),
            "status": self.status,
            "message": self.message,
            "iterations": None if self.iterations is None else int(self.iterations),
            "seconds": float(self.seconds),
            "warnings": [str(w) for w in self.warnings],
            "diagnostics": jsonable(self.diagnostics),
            "dt": None if self.dt is None else float(self.dt),
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "uncertainty": None if self.uncertainty is None else jsonable(self.uncertainty),
            "N": None if self.N is None else jsonable(self.N),
            "x_ref": None if self.x_ref is None else jsonable(self.x_ref),
            "u_ref": None if self.u_ref is None else jsonable(self.u_ref),
            "crlb": None if self.crlb is None else jsonable(self.crlb),
        }

    def to_json(self, path=None) -> str:
        """The result JSON text (:meth:`to_dict`); written atomically to ``path`` when given."""

        text = dumps_json(self.to_dict())
        if path is not None:
            atomic_write_text(path, text)
        return text

    def to_frame(self):
        """Tidy pandas DataFrame, one row per matrix entry (S, R, P, K; N, x_ref, u_ref where fitted).

        Columns ``matrix, row, col, value`` and, as :meth:`summary`'s table, ``std`` (the standard
        error), ``lower`` and ``upper`` (the uncertainty's intervals at its level); NaN where the
        fit was not asked for its uncertainty or it does not reach the matrix.

        Examples
        --------
        >>> import ioc
        >>> r = ioc.fit(ioc.get_scenario("f16-nondiagonal").dataset(seed=2, noise=1e-3), "utility-ls",
        ...             uncertainty="linearized")
        >>> frame = r.to_frame()
        >>> list(frame.columns)
        ['matrix', 'row', 'col', 'value', 'std', 'lower', 'upper']
        >>> bool(((frame.lower <= frame.value) & (frame.value <= frame.upper))[frame.matrix == "S"].all())
        True
        """
        import pandas as pd

        rows = []
        for key in ("S", "R", "P", "K", "N", "x_ref", "u_ref"):
            M = getattr(self, key)
            if M is None:
                continue
            M = np.atleast_2d(np.asarray(M, dtype=float))
            std, lower, upper = (self._uncertainty_of(key, part, M.shape) for part in ("std", "lower", "upper"))
            rows += [(key, i, j, float(M[i, j]), float(std[i, j]), float(lower[i, j]), float(upper[i, j]))
                     for i in range(M.shape[0]) for j in range(M.shape[1])]
        return pd.DataFrame(rows, columns=["matrix", "row", "col", "value", "std", "lower", "upper"])

    def _uncertainty_of(self, key, part, shape) -> np.ndarray:
        u = self.uncertainty
        value = None if u is None else u.get(f"{key}_{part}")
        return np.full(shape, np.nan) if value is None else np.atleast_2d(np.asarray(value, dtype=float))

    def summary(self) -> Summary:
        """The fit at a glance, as statsmodels' ``summary()``: ``print(result.summary())``.

        A header (method, status, convergence, time domain, sizes), a table of every free entry
        of ``S`` and ``R`` (the upper triangles; ``K`` below them where the uncertainty reaches it)
        with its estimate, standard error and interval, in scientific notation, the
        certificate with its level and the precision the data allow, the warnings and the notes.

        Returns
        -------
        Summary
            Prints as text (``str(summary)``, :meth:`Summary.as_text`); :meth:`Summary.as_html`
            for notebooks (which show it so).

        Examples
        --------
        >>> import ioc
        >>> r = ioc.fit(ioc.get_scenario("f16-nondiagonal").dataset(seed=2, noise=1e-3), "utility-ls",
        ...             uncertainty="linearized")
        >>> text = r.summary().as_text()
        >>> "S[0,1]" in text and "R[0,0]" in text and "[0.025" in text
        True
        >>> r.summary().as_html().startswith("<table")
        True
        """
        return Summary.of(self)


def _z(level: float) -> float:
    from .core.distributions import normal_quantile

    return float(normal_quantile(0.5 + float(level) / 2))


def _sci(v) -> str:
    """A number in the tables: scientific notation, 4 decimals (``1.0000e-04``); ``—`` for none."""
    if v is None or not np.isfinite(v):
        return "—"
    return f"{v:.4e}"


class Summary(str):
    """What :meth:`IOCResult.summary` returns: the text (it is a ``str``), with :meth:`as_text` and :meth:`as_html`.

    Attributes
    ----------
    header : list of (str, str)
        The facts of the fit.
    columns : list of str
        The table's columns: ``estimate``, ``std err`` and the interval's bounds.
    rows : list of (str, list of float or None)
        One per free entry, ``("S[0,1]", [estimate, std, lower, upper])`` (None: not estimated,
        or fixed by the normalisation).
    footer : list of str
        The certificate, the precision, the warnings and the notes.
    """

    header: list
    columns: list
    rows: list
    footer: list

    @classmethod
    def of(cls, result) -> Summary:
        u = result.uncertainty
        level = None if u is None else float(u["level"])
        header = [("Method", result.method), ("Status", result.status), ("Success", str(result.success)),
                  ("Converged", str(result.converged)),
                  ("Episodes" if result.method == "hippocampal" else "Iterations",
                   "—" if result.iterations is None else str(result.iterations)),
                  ("Seconds", f"{result.seconds:.3f}"),
                  ("Time", "continuous" if result.dt is None else f"discrete, dt={result.dt:g} s"),
                  ("Size", f"n={np.atleast_2d(result.S).shape[0]}, m={np.atleast_2d(result.R).shape[0]}"),
                  ("Uncertainty", "not estimated (uncertainty='auto' for it)" if u is None else
                   f"{u['method']}, {u['samples']} {'resamples' if u['method'] == 'bootstrap' else 'blocks'}")]
        if level is None:
            columns = ["estimate", "std err", "lower", "upper"]
        else:
            tail = (1 - level) / 2
            columns = ["estimate", "std err", f"[{tail:.3g}", f"{1 - tail:.3g}]"]
        rows = []
        for key in ("S", "R", "N", "K", "x_ref", "u_ref"):
            if getattr(result, key, None) is None:
                continue
            M = np.atleast_2d(np.asarray(getattr(result, key), float))
            if key == "K" and (u is None or u.get("K_std") is None):
                continue
            std, lower, upper = (result._uncertainty_of(key, part, M.shape) for part in ("std", "lower", "upper"))
            square = key in ("S", "R")
            for i in range(M.shape[0]):
                for j in range(i if square else 0, M.shape[1]):
                    fixed = u is not None and std[i, j] == 0 and lower[i, j] == upper[i, j]
                    cells = [float(M[i, j])] + ([None] * 3 if fixed else
                                                [float(std[i, j]), float(lower[i, j]), float(upper[i, j])])
                    label = f"{key}[{j}]" if key in ("x_ref", "u_ref") else f"{key}[{i},{j}]"
                    rows.append((label + (" (fixed)" if fixed else ""), cells))
        footer = []
        c = result.certificate
        if c is None:
            footer.append("Certificate: not computed (certify=False)")
        else:
            footer.append(f"Certificate (false-alarm level {c.level:g}): {'passed' if c.passed else 'FAILED'}")
            if c.gain_error is not None:
                footer.append(f"  gain error {_sci(c.gain_error)}, tolerance {_sci(c.gain_tolerance)}")
            if c.residual is not None:
                footer.append(f"  {c.family} residual {_sci(c.residual)}, tolerance {_sci(c.residual_tolerance)}")
            if c.precision:
                footer.append("  precision: the data's noise and quadrature error move "
                              + " and ".join(f"{k} by about {100 * c.precision[k]:.2g} %" for k in ("S", "R")
                                             if k in c.precision) + " (one standard error)")
        footer += [f"Warning: {w}" for w in result.warnings]
        footer += [f"Note: {n}" for n in result.diagnostics.get("notes", ())]
        obj = super().__new__(cls, _text(header, columns, rows, footer))
        obj.header, obj.columns, obj.rows, obj.footer = header, columns, rows, footer
        return obj

    def as_text(self) -> str:
        """The summary as plain text (what ``print`` shows)."""
        return str.__str__(self)

    def as_html(self) -> str:
        """The summary as HTML tables (what a notebook shows)."""
        from html import escape

        head = "".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in self.header)
        cols = "".join(f"<th>{escape(c)}</th>" for c in self.columns)
        body = "".join(f"<tr><th>{escape(name)}</th>" + "".join(f"<td>{_sci(v)}</td>" for v in cells) + "</tr>"
                       for name, cells in self.rows)
        foot = "".join(f"<li>{escape(line.strip())}</li>" for line in self.footer)
        return (f"<table class=\"ioc-summary\">{head}</table>\n<table class=\"ioc-summary\"><tr><th></th>{cols}</tr>"
                f"{body}</table>\n<ul>{foot}</ul>")

    def _repr_html_(self) -> str:
        return self.as_html()

    def __repr__(self) -> str:
        return self.as_text()


_WIDTH = 78


def _text(header, columns, rows, footer) -> str:
    import textwrap

    rule = "=" * _WIDTH
    half = [f"{k + ':':<13}{v}" for k, v in header]
    pairs = [half[i:i + 2] for i in range(0, len(half), 2)]
    lines = [f"ioc fit: {header[0][1]}".center(_WIDTH).rstrip(), rule]
    for pair in pairs:
        left = pair[0] if len(pair[0]) <= 38 else None
        if left is not None and len(pair) == 2 and len(pair[1]) <= 38:
            lines.append(f"{left:<40}{pair[1]}")
        else:
            lines += pair
    lines.append(rule)
    name_width = max([8] + [len(name) for name, _ in rows])
    lines.append(" " * name_width + "".join(f"{c:>14}" for c in columns))
    lines.append("-" * _WIDTH)
    lines += [f"{name:<{name_width}}" + "".join(f"{_sci(v):>14}" for v in cells) for name, cells in rows]
    lines.append(rule)
    for line in footer:
        indent = len(line) - len(line.lstrip())
        lines += textwrap.wrap(line, _WIDTH, subsequent_indent=" " * (indent + 2), break_on_hyphens=False) or [""]
    return "\n".join(lines)
