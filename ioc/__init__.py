"""ioc — inverse optimal control of linear-quadratic regulators.

Recover the hidden cost ``(S, R)`` of an optimal linear controller from expert data::

    import ioc
    data = ioc.read_csv("expert.csv")            # or ioc.get_scenario("f16-nondiagonal").dataset()
    result = ioc.fit(data, "oneshot")            # every method behind one pipeline
    print(result.S, result.R, result.converged)

See docs/design.md for the equations, the data model and the contracts.
"""

import sys as _sys
import types as _types

__version__ = "0.2.0"

# Every public name, loaded from its module on first use (PEP 562): ``import ioc`` imports no
# NumPy, so that the ``ioc`` command can set up NumPy's BLAS before loading it (ioc.cli.run).
_EXPORTS = {
    "compare": ["Comparison", "compare"],
    "errors": ["CertificateWarning", "ConvergenceWarning", "DivergenceError", "InputError", "IOCError", "IOCWarning",
               "NotIdentifiableError", "NotPersistentlyExcitingError", "PrecisionWarning", "SolverError"],
    "gain": ["estimate_gain"],
    "identifiability": ["IdentifiabilityReport", "identifiability_report"],
    "io": ["read_csv", "read_system", "read_truth", "write_csv"],
    "methods": ["get_method", "method_names"],
    "model": ["Dataset", "LinearSystem", "QuadraticCost", "Trajectory"],
    "moments": ["WindowMoments", "utility_rows", "window_moments"],
    "pipeline": ["fit"],
    "result": ["IOCResult"],
    "riccati": ["gain_error", "lqr"],
    "scenarios": ["get_scenario", "scenario_names"],
    "simulate": ["SinusoidProbe", "simulate_dataset", "simulate_trajectory"],
}
_LAZY = {name: module for module, names in _EXPORTS.items() for name in names}


def __getattr__(name):
    import importlib
    import importlib.util

    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    # a submodule, as ``ioc.pipeline`` after ``import ioc`` (the import binds it here)
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY) | {"io"})


class _Package(_types.ModuleType):
    """The package's module type: the function ``ioc.compare`` outlives the import of the module ``ioc.compare``.

    Once a submodule is loaded, the import system binds it as an attribute of its package. With
    the names loaded lazily, that binding would replace the function by its module whenever the
    module ``ioc.compare`` is imported first.
    """

    def __setattr__(self, name, value):
        if name in _LAZY and isinstance(value, _types.ModuleType) and value.__name__ == f"{__name__}.{name}":
            value = getattr(value, name)
        super().__setattr__(name, value)

    def __reduce__(self):
        # pickled by name, as cloudpickle (joblib, Dask) pickles a plain module a function refers to
        import importlib

        return importlib.import_module, (self.__name__,)


_sys.modules[__name__].__class__ = _Package

__all__ = [
    "Dataset", "LinearSystem", "QuadraticCost", "Trajectory", "WindowMoments", "window_moments", "utility_rows",
    "IOCResult", "fit", "method_names", "get_method", "estimate_gain", "lqr", "gain_error", "get_scenario",
    "scenario_names", "SinusoidProbe", "simulate_dataset", "simulate_trajectory", "IOCError", "InputError",
    "NotIdentifiableError", "NotPersistentlyExcitingError", "SolverError", "DivergenceError", "read_csv",
    "read_system", "read_truth", "write_csv", "compare", "Comparison", "identifiability_report",
    "IdentifiabilityReport", "io", "IOCWarning", "CertificateWarning", "PrecisionWarning", "ConvergenceWarning",
]
