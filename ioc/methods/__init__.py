"""The method registry: one module per method, each declaring a :class:`Method`.

A method module defines ``METHOD = Method(name, summary, ..., options=(...), solve=_solve)``:
its option table (:class:`ioc.options.Option`) and one private solver over an already-prepared
:class:`ioc.pipeline.Problem`. Everything around the solve — coercing the data and the system,
checking sizes and the time domain, validating options, unit normalisation, the non-finite
guard, timing and progress — is done once, for every method, by :func:`ioc.fit`.

Adding a method is one module with its ``METHOD`` and one entry in ``_MODULES`` below (see
docs/design.md §6.5 for a worked example). Method modules import only numpy at their top level;
heavy solvers (CVXPY, CasADi) are imported inside the solve, so the CLI starts fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field

from ..errors import InputError

__all__ = ["Method", "get_method", "method_names", "option_takers", "METHODS"]


@dataclass(frozen=True)
class Method:
    """What a method is, what it needs, its options and its solver.

    Attributes
    ----------
    name : str
        Registry name (``ioc.fit(data, name)``, ``ioc fit --method name``).
    summary : str
        One line for tables and reports.
    model_based : bool
        Needs the system ``(A, B)``.
    needs_probe : bool
        Needs exploratory data (a known probing signal) for persistent excitation.
    options : tuple of Option
    solve : callable(Problem) -> IOCResult
    data_optional : bool
        May run without data (e.g. from a given gain alone).
    discrete : bool
        Implements the discrete-time (digital controller) equations of docs/design.md §3.6.
    equations : tuple of str
        The equation families its answer must satisfy (:mod:`ioc.certificate`): ``"fixed-point"``
        (the window equations at ``K̂``), ``"utility"``, ``"optimality"`` (the model-based
        conditions), ``"input"`` (the input residuals of the implied gain).
    influence : callable(Problem, IOCResult) -> Influence, optional
        Per-block first-order influences (:mod:`ioc.influence`), for the linearized uncertainty
        and the certificate's gain tolerance.
    refuse_uncertified : callable(IOCResult) -> str or None, optional
        For a method (or mode) whose only test of success is its certificate: given a result whose
        certificate failed, the refusal's message (the fit then raises
        :class:`~ioc.errors.SolverError`, exit 4), or None to return it flagged ``converged=False``.
    """

    name: str
    summary: str
    model_based: bool
    needs_probe: bool
    options: tuple = ()
    solve: Callable = field(default=None, repr=False)
    data_optional: bool = False
    discrete: bool = False
    equations: tuple = ()
    influence: Callable = field(default=None, repr=False)
    refuse_uncertified: Callable = field(default=None, repr=False)

    def validate(self, options: dict) -> dict:
        from ..options import validate

        return validate(self.name, self.options, options, option_takers())


#: Registry name -> module under ioc.methods.
_MODULES = {
    "hippocampal": "hippocampal",
    "oneshot": "oneshot",
    "sdp": "sdp",
    "trajectory": "trajectory",
    "utility-ls": "utility_ls",
}


def method_names() -> list[str]:
    return list(_MODULES)


def get_method(name: str) -> Method:
    """The :class:`Method` registered as ``name`` (imports its module: numpy-only, cheap)."""
    try:
        module = _MODULES[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown method {name!r}; choose from {', '.join(_MODULES)}") from None
    return importlib.import_module(f"{__name__}.{module}").METHOD


def option_takers() -> dict:
    """``{option name: [methods that take it]}`` over the whole registry."""
    out = {}
    for name in _MODULES:
        for opt in get_method(name).options:
            out.setdefault(opt.name, []).append(name)
    return out


class _Registry(dict):
    """``METHODS[name]`` -> :class:`Method`, imported on first access."""

    def __missing__(self, key):
        value = get_method(key)
        self[key] = value
        return value

    def __iter__(self):
        return iter(_MODULES)

    def __len__(self):
        return len(_MODULES)

    def __contains__(self, key):
        return key in _MODULES

    def keys(self):
        return list(_MODULES)

    def values(self):
        return [self[k] for k in _MODULES]

    def items(self):
        return [(k, self[k]) for k in _MODULES]


METHODS = _Registry()
