"""The one result type every method returns (modelled on SciPy's ``OptimizeResult``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .core.outputs import atomic_write_text, dumps_json, jsonable
from .errors import CertificateWarning, ConvergenceWarning, category_of

__all__ = ["IOCResult"]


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

    See Also
    --------
    fit : Returns it.
    scipy.optimize.OptimizeResult : The model: attributes, item access, ``success`` and ``message``.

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
    >>> print(result.summary())  # doctest: +ELLIPSIS
    method:     oneshot
    converged:  True
    status:     certified
    iterations: -
    seconds:    ...
    certificate: passed: gain error ...
    S =
        [[5. 2. 1.]
         [2. 3. 2.]
         [1. 2. 4.]]
    R =
        [[2.]]
    >>> sorted(result.to_dict())[:4]
    ['K', 'P', 'R', 'S']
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
    #: Internal: what the certificate and the uncertainty need from the solve (not serialised).
    extras: dict = field(default_factory=dict, repr=False)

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

    def __getitem__(self, key):  # OptimizeResult-style access
        return getattr(self, key)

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
        }

    def to_json(self, path=None) -> str:
        """The result JSON text (:meth:`to_dict`); written atomically to ``path`` when given."""

        text = dumps_json(self.to_dict())
        if path is not None:
            atomic_write_text(path, text)
        return text

    def to_frame(self):
        """Tidy pandas DataFrame, one row per matrix entry: ``matrix, row, col, value`` (S, R, P, K)."""
        import pandas as pd

        rows = []
        for key in ("S", "R", "P", "K"):
            M = getattr(self, key)
            if M is None:
                continue
            M = np.atleast_2d(np.asarray(M, dtype=float))
            rows += [(key, i, j, float(M[i, j])) for i in range(M.shape[0]) for j in range(M.shape[1])]
        return pd.DataFrame(rows, columns=["matrix", "row", "col", "value"])

    def summary(self) -> str:
        """Short human-readable summary."""
        with np.printoptions(precision=6, suppress=True, linewidth=100):
            lines = [
                f"method:     {self.method}",
                f"converged:  {self.converged}",
                f"status:     {self.status}",
                f"{'episodes:  ' if self.method == 'hippocampal' else 'iterations:'} "
                f"{self.iterations if self.iterations is not None else '-'}",
                f"seconds:    {self.seconds:.3f}",
                *([] if self.certificate is None else [f"certificate: {_certificate_line(self.certificate)}"]),
                "S =", _indent(np.array2string(np.asarray(self.S))),
                "R =", _indent(np.array2string(np.asarray(self.R))),
            ]
            if self.uncertainty is not None:
                u = self.uncertainty
                lines += [f"uncertainty ({u['method']}, {u['samples']} samples; ± one standard error):",
                          "S ± =", _indent(np.array2string(np.asarray(u["S_std"]))),
                          "R ± =", _indent(np.array2string(np.asarray(u["R_std"])))]
                # K and P (docs/design.md §8's extension): absent from older results, None where not estimated
                for key in ("K", "P"):
                    if u.get(f"{key}_std") is not None:
                        lines += [f"{key} =", _indent(np.array2string(np.asarray(getattr(self, key)))),
                                  f"{key} ± =", _indent(np.array2string(np.asarray(u[f"{key}_std"])))]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _certificate_line(c) -> str:
    parts = []
    if c.gain_error is not None:
        parts.append(f"gain error {c.gain_error:.2e} (tolerance {c.gain_tolerance:.2e})")
    if c.residual is not None:
        parts.append(f"{c.family} residual {c.residual:.2e} (tolerance {c.residual_tolerance:.2e})")
    return ("passed" if c.passed else "FAILED") + (": " + ", ".join(parts) if parts else "")


def _indent(text, pad="    "):
    return "\n".join(pad + line for line in text.splitlines())
