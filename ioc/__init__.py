"""ioc — inverse optimal control of linear-quadratic regulators.

Recover the hidden cost ``(S, R)`` of an optimal linear controller from expert data::

    import ioc
    data = ioc.read_csv("expert.csv")            # or ioc.get_scenario("f16-nondiagonal").dataset()
    result = ioc.fit(data, "oneshot")            # every method behind one pipeline
    print(result.S, result.R, result.converged)

See docs/design.md for the equations, the data model and the contracts.
"""

from . import io
from .compare import Comparison, compare
from .errors import (
    DivergenceError,
    InputError,
    IOCError,
    NotIdentifiableError,
    NotPersistentlyExcitingError,
    SolverError,
)
from .gain import estimate_gain
from .identifiability import IdentifiabilityReport, identifiability_report
from .io import read_csv, read_system, read_truth, write_csv
from .methods import get_method, method_names
from .model import Dataset, LinearSystem, QuadraticCost, Trajectory
from .moments import WindowMoments, utility_rows, window_moments
from .pipeline import fit
from .result import IOCResult
from .riccati import gain_error, lqr
from .simulate import SinusoidProbe, simulate_dataset, simulate_trajectory

__version__ = "0.2.0"

# The built-in scenarios need SciPy (zero-order holds) when built: loaded on first use, so
# that ``import ioc`` and the CLI's ``fit`` of a data file start without SciPy.
_LAZY = {"get_scenario": "scenarios", "scenario_names": "scenarios"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

__all__ = [
    "Dataset", "LinearSystem", "QuadraticCost", "Trajectory", "WindowMoments", "window_moments", "utility_rows",
    "IOCResult", "fit", "method_names", "get_method", "estimate_gain", "lqr", "gain_error", "get_scenario",
    "scenario_names", "SinusoidProbe", "simulate_dataset", "simulate_trajectory", "IOCError", "InputError",
    "NotIdentifiableError", "NotPersistentlyExcitingError", "SolverError", "DivergenceError", "read_csv",
    "read_system", "read_truth", "write_csv", "compare", "Comparison", "identifiability_report",
    "IdentifiabilityReport", "io",
]
