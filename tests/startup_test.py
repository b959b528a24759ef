"""Start-up of the command (issue 32): ``ioc --version`` and ``ioc --help`` answer without importing NumPy."""

import subprocess
import sys
from pathlib import Path

import pytest

import ioc
from ioc.apps.cli import build_parser

ROOT = Path(ioc.__file__).resolve().parents[1]  # ``-m ioc`` from here runs the package under test


def _imported(stderr: str) -> set:
    """Module names in ``python -X importtime`` output (``import time: self | cumulative | name``)."""
    return {line.rsplit("|", 1)[-1].strip() for line in stderr.splitlines() if line.startswith("import time:")}


@pytest.mark.parametrize("flag", ["--version", "--help", "-h"])
def test_version_and_help_do_not_import_numpy(flag):
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "ioc", flag], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    modules = _imported(proc.stderr)
    assert "ioc.apps.cli" in modules  # the listing is the command's own
    assert not {m for m in modules if m == "numpy" or m.startswith("numpy.")}, flag
    if flag == "--version":
        assert proc.stdout.strip() == f"ioc {ioc.__version__}"
    else:
        assert proc.stdout == build_parser().format_help()  # the same help as the full parser's


def test_the_light_parser_is_the_full_one_at_the_top_level():
    full, light = build_parser(), build_parser(light=True)
    assert light.format_help() == full.format_help()
    with pytest.raises(SystemExit) as exc:
        light.parse_args(["--version"])
    assert exc.value.code == 0


def _console_script_target():
    """``(module, function)`` of the ``ioc`` console script, from the package's metadata (pyproject.toml's)."""
    import tomllib

    spec = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]["ioc"]
    module, _, func = spec.partition(":")
    return module, func


@pytest.mark.parametrize("flag", ["--version", "--help"])
def test_the_console_script_does_not_import_numpy(flag):
    # What pip's ``ioc`` launcher runs: import the entry point and exit with its return value.
    module, func = _console_script_target()
    launcher = f"import sys; from {module} import {func}; sys.argv[0] = 'ioc'; sys.exit({func}())"
    proc = subprocess.run([sys.executable, "-X", "importtime", "-c", launcher, flag], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    modules = _imported(proc.stderr)
    assert module in modules
    assert not {m for m in modules if m == "numpy" or m.startswith("numpy.")}, flag
    assert proc.stdout.startswith("ioc ") if flag == "--version" else proc.stdout.startswith("usage: ioc")


def test_a_certified_fit_does_not_import_scipy_stats(tmp_path):
    # scipy.stats parses every distribution's docstring at import (about a second of CPU, issue 32): the
    # quantiles the certificate, the intervals and the operating-point check use come from scipy.special
    from ioc.io import write_csv

    path = tmp_path / "data.csv"
    write_csv(ioc.get_scenario("f16-nondiagonal").dataset(), path)
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "ioc", "fit", str(path), "--method", "oneshot",
                           "--uncertainty", "linearized", "--json", str(tmp_path / "out.json"), "--quiet"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    modules = _imported(proc.stderr)
    assert "ioc.assess.certificate" in modules and "scipy.special" in modules  # certified, with intervals
    assert not {m for m in modules if m == "scipy.stats" or m.startswith("scipy.stats.")}
    import json

    out = json.loads((tmp_path / "out.json").read_text())
    assert out["uncertainty"] is not None and out["certificate"] is not None


def test_a_fit_imports_only_its_own_method():
    # The registry's other methods (their modules and what they import) are loaded only to name the methods
    # that take an option the chosen one does not (issue 32): not for a fit whose options are its own
    code = ("import sys, ioc; ds = ioc.get_scenario('f16-nondiagonal').dataset(); "
            "r = ioc.fit(ds, 'oneshot', window=10); assert r.success; "
            "print(' '.join(m for m in sys.modules if m.startswith('ioc.methods.')))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded = set(proc.stdout.split())
    from ioc.methods import get_method, method_names

    others = {get_method(name).solve.__module__ for name in method_names() if name != "oneshot"}
    assert len(others) == len(method_names()) - 1
    assert "ioc.methods.oneshot" in loaded and not others & loaded


def test_an_option_of_other_methods_names_them():
    import inspect

    from ioc.methods import get_method, method_names, option_takers

    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    own = {o.name for o in get_method("oneshot").options} | set(inspect.signature(ioc.fit).parameters)
    for name, takers in option_takers().items():
        if name in own:
            continue
        with pytest.raises(ioc.InputError, match="it is an option of") as exc:
            ioc.fit(ds, "oneshot", **{name: None})
        named = str(exc.value).rsplit("it is an option of", 1)[1]
        assert {m for m in method_names() if m in named.replace(",", " ").split()} == set(takers), name
