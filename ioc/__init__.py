"""ioc — inverse optimal control of linear-quadratic regulators.

Recover the hidden cost ``(S, R)`` of an optimal linear controller from expert data.
"""

from .errors import (
                     DivergenceError,
                     InputError,
                     IOCError,
                     NotIdentifiableError,
                     NotPersistentlyExcitingError,
                     SolverError,
)
from .gain import estimate_gain
from .lqr import gain_error, lqr
from .methods import fit, method_names
from .model import Dataset, LinearSystem, QuadraticCost, Trajectory
from .moments import WindowMoments, utility_rows, window_moments
from .result import IOCResult
from .scenarios import get_scenario, scenario_names
from .simulate import SinusoidProbe, simulate_dataset, simulate_trajectory

__version__ = "0.1.0"

__all__ = [
    "Dataset", "LinearSystem", "QuadraticCost", "Trajectory", "WindowMoments", "window_moments",
    "utility_rows", "IOCResult", "fit", "method_names", "estimate_gain", "lqr", "gain_error", "get_scenario",
    "scenario_names",
    "SinusoidProbe", "simulate_dataset", "simulate_trajectory", "IOCError", "InputError",
    "NotIdentifiableError", "NotPersistentlyExcitingError", "SolverError", "DivergenceError",
]
