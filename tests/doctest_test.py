"""The numpydoc Examples of the public API run as written (doctest), as scipy's and python-control's do.

Every name in ``ioc.__all__`` has at least one example in its own docstring. An example that
emits an :class:`ioc.IOCWarning` it does not catch fails: the rendered docs would show it.
"""

import doctest
import importlib
import io
import warnings

import pytest

import ioc

MODULES = ("ioc", "ioc.pipeline", "ioc.result", "ioc.methods", "ioc.data.dataset", "ioc.data.model",
           "ioc.data.scenarios", "ioc.data.simulate", "ioc.statistics.gain", "ioc.statistics.moments",
           "ioc.equations.identifiability", "ioc.core.riccati", "ioc.apps.comparison", "ioc.apps.plots", "ioc.errors",
           "ioc.io", "ioc.data.formats.csv", "ioc.data.formats.system", "ioc.assess.crlb")
FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE

_RUNS = {}


def run_examples(module_name):
    """``{test name: examples run}`` of the module's docstrings, and the runner's report of any failure."""
    if module_name not in _RUNS:
        module = importlib.import_module(module_name)
        runner = doctest.DocTestRunner(optionflags=FLAGS)
        report = io.StringIO()
        counts = {}
        for test in doctest.DocTestFinder().find(module):
            if not test.examples:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("error", ioc.IOCWarning)
                result = runner.run(test, out=report.write, clear_globs=True)
            counts[test.name] = (result.attempted, result.failed, test)
        _RUNS[module_name] = counts, report.getvalue()
    return _RUNS[module_name]


@pytest.mark.parametrize("module_name", MODULES)
def test_examples_pass(module_name):
    counts, report = run_examples(module_name)
    assert counts, f"{module_name} has no examples"
    failed = [name for name, (_, f, _) in counts.items() if f]
    assert not failed, f"failing examples in {failed}:\n{report}"


def _qualified(obj):
    if isinstance(obj, type(ioc)):
        return obj.__name__
    return f"{obj.__module__}.{obj.__qualname__}"


@pytest.mark.parametrize("name", sorted(ioc.__all__))
def test_every_public_name_has_a_running_example(name):
    key = _qualified(getattr(ioc, name))
    module_name = next((m for m in sorted(MODULES, key=len, reverse=True) if key == m or key.startswith(m + ".")),
                       None)
    assert module_name is not None, f"ioc.{name} ({key}) lives in a module the doctests do not cover"
    counts, _ = run_examples(module_name)
    assert counts.get(key, (0,))[0] > 0, f"ioc.{name} ({key}) has no example in its docstring"
