"""One module per method; every method is ``fit_*(dataset, system=None, **options) -> IOCResult``.

The registry below is what the command line and the comparisons iterate over. Modules are
imported on first use, so heavy solvers (CVXPY, CasADi) never load at CLI start-up.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from ..errors import InputError

__all__ = ["MethodInfo", "METHODS", "get_method", "method_names", "fit"]


@dataclass(frozen=True)
class MethodInfo:
    """What a method is and what it needs from the data."""

    name: str
    module: str
    function: str
    model_based: bool
    needs_probe: bool
    summary: str

    def load(self):
        """The method's ``fit`` function (imports its module), run in normalised units.

        :func:`ioc.normalize.normalized` is idempotent: a method that already normalises
        its own input passes through unchanged.
        """
        from ..normalize import normalized

        fit = getattr(importlib.import_module(self.module), self.function)
        return fit if getattr(fit, "_ioc_normalized", False) else normalized(fit)

    def cli_kwargs(self, args) -> dict:
        """Method options from parsed command-line arguments."""
        return importlib.import_module(self.module).cli_kwargs(args)


METHODS = {
    info.name: info
    for info in (
        MethodInfo("hippocampal", "ioc.methods.hippocampal", "fit_hippocampal", False, True,
                   "the paper's off-policy PI + kernel gradient step + constrained batch LS"),
        MethodInfo("oneshot", "ioc.methods.oneshot", "fit_oneshot", False, True,
                   "model-free one-shot convex IOC at the paper's fixed point"),
        MethodInfo("sdp", "ioc.methods.sdp", "fit_sdp", True, False,
                   "SDP-constrained inverse LQR (CVXPY + Clarabel)"),
        MethodInfo("trajectory", "ioc.methods.trajectory", "fit_trajectory", True, False,
                   "CasADi/IPOPT fit of inputs, states and utility"),
        MethodInfo("utility-ls", "ioc.methods.utility_ls", "fit_utility_ls", False, False,
                   "baseline: regress the measured utility on (xx', uu')"),
    )
}


def method_names() -> list[str]:
    return list(METHODS)


def get_method(name: str) -> MethodInfo:
    try:
        return METHODS[name]
    except KeyError:
        raise InputError(f"unknown method {name!r}; choose from {', '.join(METHODS)}") from None


def fit(dataset, method: str, system=None, **options):
    """Fit ``dataset`` with the named method: ``ioc.fit(data, "oneshot")``.

    Parameters
    ----------
    dataset : Dataset
    method : str
        One of :func:`method_names`.
    system : LinearSystem, control.StateSpace or (A, B), optional
        Needed by the model-based methods (``dataset.system`` otherwise).
    **options
        The method's own keyword options.

    Returns
    -------
    IOCResult
    """
    info = get_method(method)
    system = system if system is not None else dataset.system
    if info.model_based and system is None:
        raise InputError(f"method {method!r} is model-based and needs the system (A, B)")
    return info.load()(dataset, system, **options)
