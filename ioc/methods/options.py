"""Method options, declared once: name, default, meaning and how to read them.

Every method lists its options in a table of :class:`Option` (see ``ioc/methods/*``). The
pipeline validates a call against that table (an unknown option, or one the method does not
take, is an :class:`~ioc.errors.InputError` that names the methods that do take it), and the
command line builds its flags from the same tables, so the library and the CLI cannot drift
apart. An option with one name means one thing in every method that takes it: the shared ones
are defined here once and reused.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError

__all__ = ["Option", "parse_matrix", "validate", "WINDOW", "GAIN_ESTIMATOR", "GAIN", "NORMALIZE", "R_FIXED", "S0",
           "R0", "SOLVER", "SOLVER_OPTIONS", "EPS", "MODE", "TOL", "MAX_ITER", "UTILITY_WEIGHT", "NORMALIZATIONS",
           "resolve_normalization", "CROSS"]


def parse_matrix(text: str, name: str) -> np.ndarray:
    """Parse a matrix from text: ``"2"`` (times I), ``"1,2"`` (diagonal), ``"1,0;0,2"`` or JSON ``[[1,0],[0,2]]``."""
    s = text.strip()
    try:
        if s.startswith("["):
            M = np.array(json.loads(s), dtype=float)
        else:
            rows = [[float(v) for v in r.split(",")] for r in s.split(";")]
            if len({len(r) for r in rows}) != 1:
                raise ValueError("rows of unequal length")
            M = np.array(rows, dtype=float)
            if M.shape[0] == 1:
                M = M[0]
    except (ValueError, TypeError, json.JSONDecodeError) as exc:
        raise InputError(f"{name}: cannot parse {text!r} as a matrix ({exc})") from None
    if not np.isfinite(M).all():
        raise InputError(f"{name}: non-finite entry in {text!r}")
    if M.ndim == 0 or M.size == 1 and M.ndim == 1:
        return M.reshape(())
    if M.ndim == 1:
        return np.diag(M)
    return M


# ---- value readers: (value, option name) -> value, raising InputError ---------------------------

def _number(value, name):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be a number, got {value!r}") from None
    v = float(value)
    if not np.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    return v


def integer(minimum: int = 1):
    def read(value, name):
        if isinstance(value, bool):
            raise InputError(f"{name} must be an integer, got {value!r}")
        try:
            v = int(value)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be an integer, got {value!r}") from None
        if v != value and not isinstance(value, str):
            raise InputError(f"{name} must be an integer, got {value!r}")
        if v < minimum:
            raise InputError(f"{name} must be at least {minimum}, got {value!r}")
        return v
    return read


def number(minimum: float = 0.0, strict: bool = False):
    def read(value, name):
        v = _number(value, name)
        if v < minimum or (strict and v == minimum):
            raise InputError(f"{name} must be {'>' if strict else '>='} {minimum:g}, got {value!r}")
        return v
    return read


def choice(*values):
    def read(value, name):
        if value not in values:
            shown = ", ".join(repr(v) for v in values)
            raise InputError(f"{name} must be one of {shown}, got {value!r}")
        return value
    return read


def number_or(*words, minimum: float = 0.0, strict: bool = True):
    """A number, or one of the given words (e.g. ``"auto"``)."""
    num = number(minimum, strict)

    def read(value, name):
        if isinstance(value, str) and value in words:
            return value
        try:
            return num(value, name)
        except InputError:
            raise InputError(f"{name} must be a {'positive' if strict else 'non-negative'} number or "
                             f"{' or '.join(repr(w) for w in words)}, got {value!r}") from None
    return read


def matrix(value, name):
    """A square matrix option: a scalar (times I), a vector (a diagonal), a matrix, or CLI text."""
    if isinstance(value, str):
        return parse_matrix(value, name)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be numeric (a scalar, a vector or a matrix), got {value!r}") from None
    if not np.isfinite(arr).all():
        raise InputError(f"{name} has a non-finite entry")
    if arr.ndim > 2:
        raise InputError(f"{name} must be a scalar, a vector or a matrix, got shape {arr.shape}")
    return arr


def mapping(value, name):
    if value is None:
        return None
    if not isinstance(value, dict):
        raise InputError(f"{name} must be a dict, got {type(value).__name__}")
    return dict(value)


def boolean(value, name):
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and value.lower() in ("true", "false", "yes", "no", "1", "0"):
        return value.lower() in ("true", "yes", "1")
    raise InputError(f"{name} must be true or false, got {value!r}")


def bool_or(*words):
    def read(value, name):
        if isinstance(value, str) and value in words:
            return value
        try:
            return boolean(value, name)
        except InputError:
            raise InputError(f"{name} must be true, false or {' or '.join(repr(w) for w in words)}, "
                             f"got {value!r}") from None
    return read


@dataclass(frozen=True)
class Option:
    """One method option.

    Attributes
    ----------
    name : str
        Keyword name (``ioc.fit(..., name=value)``); the CLI flag is ``--name`` with ``_`` as ``-``.
    default
        Value when not given (``None``: the method decides, e.g. "not used").
    help : str
        One line: what it means (shown by ``ioc fit --help``).
    read : callable(value, name) -> value
        Converts and checks a value (from Python or from CLI text), raising InputError.
    kind : {"plain", "state_weight", "input_weight", "gain"}
        How the unit normalisation maps it (matrices in scaled units).
    cli : bool
        Whether the command line has a flag for it (dict-valued options are Python-only).
    choices : tuple, optional
        For the CLI's help and completion.
    """

    name: str
    default: Any
    help: str
    read: Callable = field(repr=False, default=None)
    kind: str = "plain"
    cli: bool = True
    choices: tuple | None = None
    metavar: str | None = None

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    def default_to(self, value) -> Option:
        """The same option with another default (its meaning stays the same)."""
        from dataclasses import replace

        return replace(self, default=value)

    def __call__(self, value):
        if value is None:
            return None
        return self.read(value, self.name) if self.read is not None else value


NORMALIZATIONS = ("trace", "priess", "priess-relaxed", "fixed")

# ---- options shared by several methods (one meaning each) ---------------------------------------

WINDOW = Option("window", None, "sample intervals per moment window (at least 2; default 10, in discrete time "
                "fewer where the record has too few windows for the unknowns, see ioc.statistics.moments.auto_window)",
                integer(2), metavar="N")
GAIN_ESTIMATOR = Option("gain_estimator", "ls", "expert-gain estimator: ls (eq. 7) or tls (eq. 8, for noisy states)",
                        choice("ls", "tls"), choices=("ls", "tls"))
GAIN = Option("gain", None, "use this expert gain K̂ (m×n) instead of estimating it from the data", matrix, kind="gain",
              metavar="K")
NORMALIZE = Option("normalize", None, "scale normalisation and member choice when the data leave a family of costs "
                   "open: trace (tr R = 1), priess (Priess et al.'s LMI: S ⪰ I, R ⪰ I, least condition-number bound), "
                   "priess-relaxed (the same without S ⪰ I, for a singular S) or fixed (R = R_fixed); default: "
                   "refuse (exit 3)",
                   choice(*NORMALIZATIONS), choices=NORMALIZATIONS)
R_FIXED = Option("R_fixed", None, "fix R to this matrix (scalar, diagonal '1,2' or '1,0;0,2'); implies "
                 "normalize=fixed", matrix, kind="input_weight", metavar="R")
S0 = Option("S0", None, "starting state weight S: scalar, diagonal '1,2,3' or '1,0;0,1'", matrix, kind="state_weight",
            metavar="S")
R0 = Option("R0", None, "starting input weight R", matrix, kind="input_weight", metavar="R")
SOLVER = Option("solver", "CLARABEL", "CVXPY solver of the cone program", lambda v, n: str(v).upper(), metavar="NAME")
SOLVER_OPTIONS = Option("solver_options", None, "extra keyword arguments of the CVXPY solve", mapping, cli=False)
EPS = Option("eps", 1e-8, "margin of R ≻ 0 (R ⪰ eps·I relative to the scale of R)", number(0.0, strict=True))
MODE = Option("mode", "auto", "exact: impose the linear equations; residual: minimise their residual inside the "
              "cones; auto: exact when possible", choice("auto", "exact", "residual"),
              choices=("auto", "exact", "residual"))
UTILITY_WEIGHT = Option("utility_weight", 1.0, "factor on the utility rows relative to plain stacking with the "
                        "window rows (1 = the paper's batch LS); auto (oneshot): weight each block by its residual "
                        "level", number_or("auto"), metavar="W")
CROSS = Option("cross", False, "fit a cost with a cross term x'Sx + 2x'Nu + u'Ru (result key N), with "
               "[[S, N], [N', R]] ⪰ 0; minimal: where the data leave a family open, return its member of least "
               "||N|| (trace(R) = 1 unless normalize says otherwise)", bool_or("minimal"),
               metavar="{true,false,minimal}")
TOL = Option("tol", None, "convergence tolerance of the method's iteration", number(0.0), metavar="TOL")
MAX_ITER = Option("max_iter", None, "iteration budget of each of the method's solves (spending it gives converged: "
                  "false)", integer(1), metavar="N")


def resolve_normalization(opts: dict, method: str) -> dict:
    """``R_fixed`` implies ``normalize="fixed"``, which needs ``R_fixed`` (one rule for every method)."""
    if opts.get("R_fixed") is not None and opts.get("normalize") is None:
        opts["normalize"] = "fixed"
    if opts.get("normalize") == "fixed" and opts.get("R_fixed") is None:
        raise InputError(f"{method}: normalize='fixed' needs R_fixed=... (the fixed R)")
    if opts.get("R_fixed") is not None and opts.get("normalize") != "fixed":
        raise InputError(f"{method}: R_fixed goes with normalize='fixed', not {opts['normalize']!r}")
    return opts


#: Why a method does not take an option that others do (said with the refusal, docs/design.md §3.7).
NOT_TAKEN: dict = {}


def validate(method: str, table, options: dict, takers) -> dict:
    """Options of ``method`` from ``options``: every one known to its table, read and defaulted.

    ``takers`` maps every option name of every method to the methods that take it, for the
    message when an option does not apply; or it is a function returning that map, called only
    then (building it imports every method's module, about 0.04 s of CPU: issue 32).
    """
    by_name = {o.name: o for o in table}
    out = {}
    for key, value in options.items():
        if key not in by_name:
            if callable(takers):
                takers = takers()
            if key in takers:
                why = NOT_TAKEN.get((key, method))
                raise InputError(f"option {key!r} does not apply to method {method!r}"
                                 f"{f' ({why})' if why else ''}; it is an option of {', '.join(takers[key])}")
            near = [n for n in by_name if n.lower() == key.lower().replace("-", "_")]
            hint = f"; did you mean {near[0]!r}?" if near else ""
            raise InputError(f"unknown option {key!r} for method {method!r}{hint} (its options: "
                             f"{', '.join(by_name) or 'none'})")
        out[key] = by_name[key](value)
    for o in table:
        out.setdefault(o.name, o.default)
    return out
