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

from ..errors import InputError
from .problem import Method, Problem

__all__ = ["Method", "Problem", "get_method", "method_names", "option_takers", "validate_options", "METHODS"]


#: Registry name -> module under ioc.methods.
_MODULES = {
    "hippocampal": "hippocampal",
    "mle": "mle",
    "oneshot": "oneshot",
    "sdp": "sdp",
    "trajectory": "trajectory",
    "utility-ls": "utility_ls",
}


def method_names() -> list[str]:
    """The names :func:`ioc.fit` takes as ``method``, in registry order.

    Returns
    -------
    list of str

    See Also
    --------
    get_method : The method's summary and option table.
    fit : Runs one of them.

    Examples
    --------
    >>> import ioc
    >>> ioc.method_names()
    ['hippocampal', 'mle', 'oneshot', 'sdp', 'trajectory', 'utility-ls']
    """
    return list(_MODULES)


def get_method(name: str) -> Method:
    """The :class:`Method` registered as ``name`` (imports its module: numpy-only, cheap).

    Parameters
    ----------
    name : str
        One of :func:`method_names`.

    Returns
    -------
    Method
        Its ``summary``, whether it is ``model_based``, and its ``options`` (the keywords
        :func:`ioc.fit` accepts for it, each with its default and help).

    Raises
    ------
    InputError
        An unknown name (the message lists the known ones).

    See Also
    --------
    method_names : The registered names.
    fit : Validates the options against this table.

    Examples
    --------
    >>> import ioc
    >>> spec = ioc.get_method("oneshot")
    >>> spec.model_based, spec.summary
    (False, "model-free one-shot convex IOC at the paper's fixed point")
    >>> [option.name for option in spec.options][:3]
    ['window', 'gain_estimator', 'gain']
    >>> ioc.get_method("sdp").model_based
    True
    """
    try:
        module = _MODULES[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown method {name!r}; choose from {', '.join(_MODULES)}") from None
    return importlib.import_module(f"{__name__}.{module}").METHOD


def validate_options(spec: Method, options: dict) -> dict:
    """``spec``'s options read and defaulted; an option of other methods only is named with them."""
    return spec.validate(options, option_takers)  # the whole registry only for an option the method lacks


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
