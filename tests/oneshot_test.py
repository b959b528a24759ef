"""Model-free one-shot convex IOC (docs/design.md §3.2)."""

import importlib.util
import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.core.linalg import relative_error
from ioc.io import write_csv

F16_ALL = ("f16-diagonal", "f16-nondiagonal", "f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility")


def _strip_utility(ds):
    return ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, t.V, None, t.name) for t in ds], ds.system)


@pytest.fixture(scope="module")
def datasets():
    return {name: ioc.get_scenario(name).dataset() for name in F16_ALL}


@pytest.mark.parametrize("name", F16_ALL)
def test_recovers_f16_cost(name, datasets):
    sc = ioc.get_scenario(name)
    ds = datasets[name]
    r = ioc.fit(ds, "oneshot")
    assert relative_error(r.S, sc.cost.S) <= 1e-6
    assert relative_error(r.R, sc.cost.R) <= 1e-6
    assert ioc.gain_error(r.K, sc.truth()["K"]) <= 1e-6  # lqr re-solve (the dataset carries the system)
    assert r.diagnostics["mode"] == "lstsq" and r.diagnostics["undetermined"] == 0
    assert r.diagnostics["K_source"].startswith("lqr")
    # model-free: without a system K is the estimated expert gain
    free = ioc.fit(ioc.Dataset(ds.trajectories), "oneshot")
    assert free.diagnostics["K_source"].startswith("estimated expert gain")
    assert ioc.gain_error(free.K, sc.truth()["K"]) <= 1e-10
    assert relative_error(free.S, r.S) <= 1e-12
    # and agrees with the model-based method
    s = ioc.fit(ds, "sdp")
    assert relative_error(r.S, s.S) <= 1e-6 and relative_error(r.R, s.R) <= 1e-6


def test_constrained_variant_agrees_on_noise_free_data(datasets):
    sc = ioc.get_scenario("f16-nondiagonal-expert-utility")
    r = ioc.fit(datasets[sc.name], "oneshot", mode="residual")
    assert r.diagnostics["mode"] == "constrained" and r.diagnostics["solver"] == "CLARABEL"
    assert relative_error(r.S, sc.cost.S) <= 1e-6
    assert relative_error(r.R, sc.cost.R) <= 1e-6


def test_constrained_variant_on_noisy_data_returns_a_valid_cost():
    # Three noise draws: on some the data determine the cost and the plain least squares gives an
    # indefinite S, on others the data leave a family and every mode refuses alike.
    answered = 0
    for seed in (0, 1, 3):
        ds = ioc.get_scenario("f16-nondiagonal-expert-utility").dataset(seed=seed, noise=0.01)
        try:
            r = ioc.fit(ds, "oneshot", mode="residual")
        except ioc.NotIdentifiableError as exc:  # the only refusal allowed, and all three modes agree on it
            assert exc.dimension >= 1, seed
            for mode in ("exact", "auto"):
                with pytest.raises(ioc.NotIdentifiableError):
                    ioc.fit(ds, "oneshot", mode=mode, certify=False)
            continue
        assert r.diagnostics["mode"] == "constrained", seed
        assert np.linalg.eigvalsh(r.S).min() >= -1e-6 * np.abs(r.S).max()
        assert np.linalg.eigvalsh(r.R).min() > 0
        try:
            ioc.fit(ds, "oneshot", mode="exact", certify=False)
        except ioc.SolverError as exc:  # the plain least squares gave an indefinite S
            assert exc.status == "invalid_cost"
        else:
            continue  # valid already: nothing for the constrained fallback to do
        answered += 1
        auto = ioc.fit(ds, "oneshot", certify=False)
        assert auto.diagnostics["mode"] == "constrained"  # auto falls back to the cone program, and says so
        assert any("constrained" in w for w in auto.warnings)
        np.testing.assert_allclose(auto.S, r.S, rtol=1e-6, atol=1e-8 * np.abs(r.S).max())
    assert answered >= 1, answered


@pytest.mark.parametrize("name", ("two-mass-mimo", "cartpole-unstable"))
def test_recovers_other_scenarios(name):
    sc = ioc.get_scenario(name)
    r = ioc.fit(sc.dataset(), "oneshot")
    assert relative_error(r.S, sc.cost.S) <= 1e-6 and relative_error(r.R, sc.cost.R) <= 1e-6


def test_refuses_data_without_probe(datasets):
    ds = datasets["f16-diagonal"]
    expert = ioc.Dataset(ds.trajectories[:1], ds.system)
    with pytest.raises(ioc.NotPersistentlyExcitingError, match="rank 6 of 9") as exc:
        ioc.fit(expert, "oneshot")
    assert exc.value.exit_code == 3


def test_without_utility_names_the_family_or_returns_a_member(datasets):
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = _strip_utility(datasets[sc.name])
    with pytest.raises(ioc.NotIdentifiableError, match="3-dimensional family") as exc:
        ioc.fit(ds, "oneshot")
    assert exc.value.dimension == 3
    r = ioc.fit(ds, "oneshot", normalize="trace")
    assert r.diagnostics["mode"] == "selected"
    assert r.diagnostics["undetermined"] == 3 and any("3-dimensional family" in w for w in r.warnings)
    assert np.trace(r.R) == pytest.approx(1.0, rel=1e-6)
    assert ioc.gain_error(r.K, sc.truth()["K"]) <= 1e-6  # a member: same gain as the expert
    # the same member as the model-based method picks by the same rule
    s = ioc.fit(ds, "sdp", normalize="trace")
    assert relative_error(r.S, s.S) <= 1e-5


def test_cli_oneshot(tmp_path, capsys, datasets):
    sc = ioc.get_scenario("f16-diagonal")
    data, out = tmp_path / "d.csv", tmp_path / "r.json"
    write_csv(datasets[sc.name], data)
    code, _, err = run_cli(capsys, "fit", data, "--method", "oneshot", "--json", out, "--quiet")
    assert code == 0, err
    res = json.loads(out.read_text())
    assert res["method"] == "oneshot" and relative_error(res["S"], sc.cost.S) <= 1e-6
    assert res["diagnostics"]["pe_rank"] == 9
    expert = tmp_path / "e.csv"
    write_csv(ioc.Dataset(datasets[sc.name].trajectories[:1]), expert)
    code, _, err = run_cli(capsys, "fit", expert, "--method", "oneshot", "--quiet")
    assert code == 3 and "not persistently exciting" in err
    assert_one_error_line(err)


@pytest.mark.skipif(importlib.util.find_spec("ioc.methods.hippocampal") is None,
                    reason="ioc.methods.hippocampal not available")
@pytest.mark.parametrize("name", ("f16-diagonal", "f16-nondiagonal"))
def test_agrees_with_hippocampal(name, datasets):

    h = ioc.fit(datasets[name], "hippocampal")
    assert h.converged
    for method in ("oneshot", "sdp"):
        r = ioc.fit(datasets[name], method)
        assert relative_error(r.S, h.S) <= 1e-6
        assert relative_error(r.R, h.R) <= 1e-6
