"""The worked example of docs/design.md §6.5 ("Adding a method") runs as written.

The code block that starts ``# ioc/methods/utility_ridge.py`` is executed as the module
``ioc.methods.utility_ridge``, registered in ``_MODULES`` for the duration of the test, and used
through the library, the comparison and the command line.
"""

import json
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import ioc
import ioc.methods
from ioc.apps.cli import main
from ioc.io import write_csv

DESIGN = Path(__file__).resolve().parents[1] / "docs" / "design.md"
MODULE = "ioc.methods.utility_ridge"


def _python_blocks(text):
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def example_source() -> str:
    blocks = [b for b in _python_blocks(DESIGN.read_text()) if b.startswith("# ioc/methods/utility_ridge.py")]
    assert len(blocks) == 1, "docs/design.md must hold exactly one ioc/methods/utility_ridge.py block"
    return blocks[0]


@pytest.fixture
def ridge_method(monkeypatch):
    module = types.ModuleType(MODULE)
    module.__package__ = "ioc.methods"
    module.__file__ = str(DESIGN)
    monkeypatch.setitem(sys.modules, MODULE, module)
    exec(compile(example_source(), f"{DESIGN}:utility_ridge", "exec"), module.__dict__)
    monkeypatch.setitem(ioc.methods._MODULES, "utility-ridge", "utility_ridge")
    yield module.METHOD


def test_the_registration_block_names_the_module():
    text = DESIGN.read_text()
    assert '"utility-ridge": "utility_ridge",' in text
    assert "_MODULES" in text


def test_example_method_fits_a_scenario(ridge_method):
    assert "utility-ridge" in ioc.method_names()
    assert ioc.get_method("utility-ridge") is ridge_method
    sc = ioc.get_scenario("f16-nondiagonal")
    model_free = ioc.Dataset(sc.dataset().trajectories)  # a scenario's dataset carries its system; drop it
    result = ioc.fit(model_free, "utility-ridge", ridge=1e-12)
    assert result.method == "utility-ridge" and result.P is None
    assert np.linalg.norm(result.S - sc.cost.S) / np.linalg.norm(sc.cost.S) < 1e-6
    assert np.linalg.norm(result.R - sc.cost.R) / np.linalg.norm(sc.cost.R) < 1e-6
    with_system = ioc.fit(sc.dataset(), "utility-ridge", sc.system)
    assert with_system.P is not None
    assert ioc.gain_error(with_system.K, sc.truth()["K"]) < 1e-6


def test_example_method_in_discrete_time_and_in_other_units(ridge_method):
    sc = ioc.get_scenario("dc-servo-200hz")
    result = ioc.fit(sc.dataset(), "utility-ridge", sc.system, ridge=1e-12)
    assert np.linalg.norm(result.S - sc.cost.S) / np.linalg.norm(sc.cost.S) < 1e-6
    data = sc.dataset()
    scaled = ioc.Dataset(tuple(ioc.Trajectory(tr.t, tr.X * 1e4, tr.U, tr.V, tr.xi) for tr in data), dt=data.dt)
    r = ioc.fit(scaled, "utility-ridge", ridge=1e-12)  # runs in normalised units, answer mapped back
    assert np.linalg.norm(r.S * 1e8 - sc.cost.S) / np.linalg.norm(sc.cost.S) < 1e-6


def test_example_method_refuses_data_without_utility(ridge_method):
    data = ioc.get_scenario("f16-nondiagonal").dataset()
    bare = ioc.Dataset(tuple(ioc.Trajectory(tr.t, tr.X, tr.U, tr.V) for tr in data))
    with pytest.raises(ioc.NotIdentifiableError):
        ioc.fit(bare, "utility-ridge")
    with pytest.raises(ioc.InputError, match="does not apply"):
        ioc.fit(data, "utility-ridge", alpha=0.5)


def test_example_method_in_compare_and_on_the_command_line(ridge_method, tmp_path, capsys):
    from ioc.apps.comparison import compare

    sc = ioc.get_scenario("f16-nondiagonal")
    comp = compare(sc.dataset(), ["utility-ridge", "utility-ls"], system=sc.system, truth=sc.truth())
    assert "utility-ridge" in comp.table()
    write_csv(sc.dataset(), tmp_path / "d.csv")
    code = main(["fit", str(tmp_path / "d.csv"), "--method", "utility-ridge", "--ridge", "1e-12", "--quiet",
                 "--json", str(tmp_path / "r.json")])
    assert code == 0, capsys.readouterr().err
    out = json.loads((tmp_path / "r.json").read_text())
    assert out["method"] == "utility-ridge"
    assert np.allclose(out["S"], sc.cost.S, rtol=1e-6, atol=1e-6)


# ---- every "§x" the code cites exists in docs/design.md --------------------------------------------

ROOT = DESIGN.parent.parent
_CITE = re.compile(r"(?:DESIGN|design\.md) §(\d+(?:\.\d+)*)")


def design_sections() -> set:
    heads = re.findall(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", DESIGN.read_text(), flags=re.M)
    return set(heads)


def test_every_cited_section_exists():
    cited = {}
    for folder in ("ioc", "comparisons", "examples", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            for number in _CITE.findall(path.read_text(encoding="utf-8")):
                cited.setdefault(number, []).append(str(path.relative_to(ROOT)))
    assert cited
    missing = {k: v for k, v in cited.items() if k not in design_sections()}
    assert not missing, f"sections cited but absent from docs/design.md: {missing}"


# ---- the Python blocks of the guide pages run as written ------------------------------------------

GUIDES = ("index.md", "getting-started.md", "which-method.md")
_BLOCKS = [(page, i) for page in GUIDES
           for i, _ in enumerate(_python_blocks((DESIGN.parent / page).read_text()))]


def test_every_guide_has_python_blocks():
    for page in GUIDES:
        assert any(p == page for p, _ in _BLOCKS), page


@pytest.mark.parametrize(("page", "index"), _BLOCKS, ids=[f"{p}-{i}" for p, i in _BLOCKS])
def test_guide_python_block_runs(page, index, tmp_path, monkeypatch, capsys):
    code = _python_blocks((DESIGN.parent / page).read_text())[index]
    if "import pandas" in code:
        pytest.importorskip("pandas")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"docs/{page}:python-block-{index}", "exec"), {"__name__": "__docs__"})
    assert capsys.readouterr().out
