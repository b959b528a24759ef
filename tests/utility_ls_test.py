"""Baseline utility regression (docs/design.md §3.5)."""

import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.io import write_csv


@pytest.mark.parametrize("name", ("f16-diagonal", "f16-nondiagonal", "two-mass-mimo"))
def test_exploratory_utility_identifies_the_cost(name):
    sc = ioc.get_scenario(name)
    r = ioc.fit(sc.dataset(), "utility-ls")
    assert relative_error(r.S, sc.cost.S) <= 1e-10  # exact features: no quadrature involved
    assert relative_error(r.R, sc.cost.R) <= 1e-10
    assert ioc.gain_error(r.K, sc.truth()["K"]) <= 1e-8
    assert r.diagnostics["K_source"].startswith("lqr")
    free = ioc.fit(ioc.Dataset(sc.dataset().trajectories), "utility-ls")
    assert free.P is None and free.diagnostics["K_source"].startswith("estimated")


@pytest.mark.parametrize("noise", (0.0, 0.01))
def test_refuses_pure_expert_utility(noise):
    ds = ioc.get_scenario("f16-nondiagonal-expert-utility").dataset(noise=noise)
    with pytest.raises(ioc.NotIdentifiableError, match="rank 6 of the 7 needed") as exc:
        ioc.fit(ds, "utility-ls")
    assert exc.value.dimension == 1  # m(m+1)/2 directions open
    assert "pure expert" in str(exc.value)


def test_refuses_mimo_pure_expert_utility_with_its_dimension():
    ds = ioc.get_scenario("two-mass-mimo").dataset()
    expert = ioc.Dataset(ds.trajectories[:1], ds.system)
    with pytest.raises(ioc.NotIdentifiableError, match="rank 10 of the 13") as exc:
        ioc.fit(expert, "utility-ls")
    assert exc.value.dimension == 3


def test_refuses_data_without_utility():
    ds = ioc.get_scenario("f16-diagonal").dataset()
    bare = ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, t.V) for t in ds])
    with pytest.raises(ioc.NotIdentifiableError, match="no utility"):
        ioc.fit(bare, "utility-ls")


def test_noisy_utility_gives_a_valid_cost():
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(noise=0.02), "utility-ls")
    assert np.linalg.eigvalsh(r.S).min() >= 0 and np.linalg.eigvalsh(r.R).min() > 0
    assert relative_error(r.S, sc.cost.S) < 0.1


def test_cli_utility_ls(tmp_path, capsys):
    sc = ioc.get_scenario("f16-diagonal")
    data, out = tmp_path / "d.csv", tmp_path / "r.json"
    write_csv(sc.dataset(), data)
    code, _, err = run_cli(capsys, "fit", data, "--method", "utility-ls", "--json", out, "--quiet")
    assert code == 0, err
    res = json.loads(out.read_text())
    assert res["method"] == "utility-ls" and relative_error(res["S"], sc.cost.S) <= 1e-10
    write_csv(ioc.get_scenario("f16-diagonal-expert-utility").dataset(), data)
    code, _, err = run_cli(capsys, "fit", data, "--method", "utility-ls", "--quiet")
    assert code == 3 and "pure expert" in err
    assert_one_error_line(err)
