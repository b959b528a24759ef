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
from .scenarios import get_scenario, scenario_names
from .simulate import SinusoidProbe, simulate_dataset, simulate_trajectory

__version__ = "0.2.0"

__all__ = [
    "Dataset", "LinearSystem", "QuadraticCost", "Trajectory", "WindowMoments", "window_moments", "utility_rows",
    "IOCResult", "fit", "method_names", "get_method", "estimate_gain", "lqr", "gain_error", "get_scenario",
    "scenario_names", "SinusoidProbe", "simulate_dataset", "simulate_trajectory", "IOCError", "InputError",
    "NotIdentifiableError", "NotPersistentlyExcitingError", "SolverError", "DivergenceError", "read_csv",
    "read_system", "read_truth", "write_csv", "compare", "Comparison", "identifiability_report",
    "IdentifiabilityReport", "io",
]
