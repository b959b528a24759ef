"""The examples type-check against the package as installed, through its own ``py.typed`` (issue 31).

mypy resolves ``ioc`` the way it resolves any installed package: from a directory on the
interpreter's path that holds the package and nothing else (a link to it), so that the package
counts only if it carries the PEP 561 marker. Its cache lives in the system's temporary directory
(a few seconds once warm). Skipped where mypy is not installed (it is in the ``test`` extra).
"""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(tempfile.gettempdir()) / f"ioc-mypy-cache-{os.getuid() if hasattr(os, 'getuid') else 0}"


def run_mypy(tmp_path, target):
    """mypy on ``tmp_path / target`` with ``ioc`` installed alone on the path."""
    pytest.importorskip("mypy")
    site = tmp_path / "site"
    site.mkdir()
    (site / "ioc").symlink_to(ROOT / "ioc", target_is_directory=True)
    return subprocess.run([sys.executable, "-m", "mypy", "--python-executable", sys.executable, "--config-file",
                           str(ROOT / "pyproject.toml"), "--cache-dir", str(CACHE), target],
                          capture_output=True, text=True, cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(site)),
                          timeout=300)


def test_mypy_passes_on_the_examples_against_the_packages_py_typed(tmp_path):
    assert (ROOT / "ioc" / "py.typed").is_file()
    shutil.copytree(ROOT / "examples", tmp_path / "examples")
    proc = run_mypy(tmp_path, "examples")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_public_api_is_typed_for_mypy(tmp_path):
    # not Any: a public name used wrongly is an error (the lazy loader alone would make every name Any)
    (tmp_path / "misuse").mkdir()
    (tmp_path / "misuse" / "wrong.py").write_text(
        "import ioc\n\nresult = ioc.fit(None, 'sdp')\nresult.no_such_attribute\nioc.gain_error(1.0)\n"
        "K, P = ioc.lqr((1.0, 1.0), 1.0, 1.0)\nK.shape\n")
    proc = run_mypy(tmp_path, "misuse")
    assert proc.returncode == 1
    lines = {line.split(":")[1] for line in proc.stdout.splitlines() if line.startswith("misuse")}
    assert lines == {"4", "5"}, proc.stdout  # both misuses found, and the correct calls pass
