"""ioc — inverse optimal control of linear-quadratic regulators.

Recover the hidden cost ``(S, R)`` of an optimal linear controller from expert data::

    import ioc
    data = ioc.read_csv("expert.csv")            # or ioc.get_scenario("f16-nondiagonal").dataset()
    result = ioc.fit(data, "oneshot")            # every method behind one pipeline
    print(result.S, result.R, result.converged)

See docs/design.md for the equations, the data model and the contracts.

Examples
--------
>>> import numpy as np
>>> import ioc
>>> scenario = ioc.get_scenario("f16-nondiagonal")
>>> result = ioc.fit(scenario.dataset(), "utility-ls")
>>> result.success, bool(np.allclose(result.S, scenario.cost.S))
(True, True)
"""

import importlib
from typing import TYPE_CHECKING

__version__ = "0.2.0"

if TYPE_CHECKING:  # what type checkers see; at run time each name is loaded on first use (below)
    from . import io
    from .apps.comparison import Comparison, compare
    from .apps.plots import plot_fit
    from .core.riccati import gain_error, lqr
    from .data.dataset import Dataset
    from .data.model import LinearSystem, QuadraticCost, Trajectory
    from .data.scenarios import get_scenario, scenario_names
    from .data.simulate import SinusoidProbe, simulate_dataset, simulate_trajectory
    from .equations.identifiability import IdentifiabilityReport, identifiability_report
    from .errors import (
        CertificateWarning,
        ConvergenceWarning,
        DataWarning,
        DivergenceError,
        InputError,
        IOCError,
        IOCWarning,
        NotIdentifiableError,
        NotPersistentlyExcitingError,
        PrecisionWarning,
        SolverError,
    )
    from .io import read_csv, read_system, read_truth, write_csv
    from .methods import get_method, method_names
    from .pipeline import fit
    from .result import IOCResult
    from .statistics.gain import estimate_gain
    from .statistics.moments import WindowMoments, utility_rows, window_moments

# Every public name, loaded from its module on first use (PEP 562, as scipy's submodules): ``import ioc``
# imports no NumPy, so that the ``ioc`` command can set up NumPy's BLAS before loading it.
_EXPORTS = {
    "apps.comparison": ["Comparison", "compare"],
    "apps.plots": ["plot_fit"],
    "assess.crlb": ["crlb"],
    "errors": ["CertificateWarning", "ConvergenceWarning", "DataWarning", "DivergenceError", "InputError", "IOCError",
               "IOCWarning", "NotIdentifiableError", "NotPersistentlyExcitingError", "PrecisionWarning", "SolverError"],
    "statistics.gain": ["estimate_gain"],
    "equations.identifiability": ["IdentifiabilityReport", "identifiability_report"],
    "io": ["read_csv", "read_system", "read_truth", "write_csv"],
    "methods": ["get_method", "method_names"],
    "data.dataset": ["Dataset"],
    "data.model": ["LinearSystem", "QuadraticCost", "Trajectory"],
    "statistics.moments": ["WindowMoments", "utility_rows", "window_moments"],
    "pipeline": ["fit"],
    "result": ["IOCResult"],
    "core.riccati": ["gain_error", "lqr"],
    "data.scenarios": ["get_scenario", "scenario_names"],
    "data.simulate": ["SinusoidProbe", "simulate_dataset", "simulate_trajectory"],
}
_LAZY = {name: module for module, names in _EXPORTS.items() for name in names}
_SUBMODULES = ("apps", "assess", "core", "data", "equations", "errors", "io", "methods", "pipeline", "result",
               "statistics")


def __getattr__(name: str):
    if name in _LAZY:
        value = globals()[name] = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
        return value
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_SUBMODULES))


__all__ = [
    "Dataset", "LinearSystem", "QuadraticCost", "Trajectory", "WindowMoments", "window_moments", "utility_rows",
    "IOCResult", "fit", "method_names", "get_method", "estimate_gain", "lqr", "gain_error", "get_scenario",
    "scenario_names", "SinusoidProbe", "simulate_dataset", "simulate_trajectory", "IOCError", "InputError",
    "NotIdentifiableError", "NotPersistentlyExcitingError", "SolverError", "DivergenceError", "read_csv",
    "read_system", "read_truth", "write_csv", "compare", "Comparison", "identifiability_report",
    "IdentifiabilityReport", "io", "IOCWarning", "CertificateWarning", "PrecisionWarning", "ConvergenceWarning",
    "DataWarning", "plot_fit", "crlb",
]
