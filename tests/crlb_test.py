"""ioc.crlb: the Cramér–Rao bound of a data design (docs/design.md §3.7)."""

import json

import numpy as np
import pytest

import ioc
from ioc.data.simulate import TrajectorySpec

PLANT = ioc.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]])
COST = ioc.QuadraticCost([[2.0, 0.3], [0.3, 1.0]], [[0.5]])
SPECS = (TrajectorySpec((1.0, -0.5), 4.0, 0.02, name="expert"),
         TrajectorySpec((-0.5, 0.5), 4.0, 0.02, ioc.SinusoidProbe((0.7, 1.9, 4.3), (1.0, 0.7, 0.4), seed=1),
                        name="probed"))


def small(utility="all", noise=0.0, seed=0, specs=SPECS, system=PLANT):
    return ioc.simulate_dataset(system, COST, specs, utility=utility, noise=noise, seed=seed)


def rel(std, X):
    return float(np.linalg.norm(std) / np.linalg.norm(X))


def test_positive_finite_and_shaped_like_the_cost():
    b = ioc.crlb(small(), PLANT, COST, noise=0.01)
    assert set(b) == {"S_std", "R_std"}
    S_std, R_std = np.array(b["S_std"]), np.array(b["R_std"])
    assert S_std.shape == (2, 2) and R_std.shape == (1, 1)
    assert isinstance(b["S_std"], list) and isinstance(b["S_std"][0], list)
    assert np.isfinite(S_std).all() and (S_std > 0).all() and (R_std > 0).all()
    assert np.allclose(S_std, S_std.T)
    json.dumps(b)  # plain JSON


def test_linear_in_the_noise_level():
    data = small()
    lo, hi = (ioc.crlb(data, PLANT, COST, noise=s) for s in (0.002, 0.02))
    for key in ("S_std", "R_std"):
        assert np.allclose(10 * np.array(lo[key]), hi[key], rtol=1e-6)


def test_does_not_move_with_the_difference_step():
    data = small()
    a, b = (ioc.crlb(data, PLANT, COST, noise=0.01, step=h) for h in (1e-4, 1e-6))
    exact = ioc.crlb(data, PLANT, COST, noise=0.01)  # the exact Jacobian (the default)
    for key in ("S_std", "R_std"):
        assert np.allclose(a[key], b[key], rtol=1e-4)
        assert np.allclose(exact[key], b[key], rtol=1e-6)


def test_model_free_bound_is_no_smaller_than_model_based():
    data = small()
    known = ioc.crlb(data, PLANT, COST, noise=0.01)
    free = ioc.crlb(data, None, COST, noise=0.01)  # A and B as nuisance (at the data's system)
    for key in ("S_std", "R_std"):
        assert (np.array(free[key]) >= np.array(known[key]) * (1 - 1e-6)).all()


def test_utility_on_the_expert_only_is_a_weaker_design():
    everywhere = ioc.crlb(small("all"), PLANT, COST, noise=0.01)
    expert = ioc.crlb(small("expert"), PLANT, COST, noise=0.01)
    assert rel(expert["S_std"], COST.S) > rel(everywhere["S_std"], COST.S)


def test_noise_estimated_from_the_data_matches_the_level_added():
    # the divided-difference estimate of 1 % noise gives about the bound at 1 %
    est = ioc.crlb(small(noise=0.01, seed=3), PLANT, COST)
    given = ioc.crlb(small(noise=0.01, seed=3), PLANT, COST, noise=0.01)
    assert 0.7 < rel(est["S_std"], COST.S) / rel(given["S_std"], COST.S) < 1.4


def test_without_utility_the_scale_is_tr_R():
    # n = m = 1: the gain determines the cost up to its scale, and tr(R) = R fixes it
    plant = ioc.LinearSystem([[-0.5]], [[1.0]])
    specs = (TrajectorySpec((1.0,), 3.0, 0.02, name="expert"),
             TrajectorySpec((0.5,), 3.0, 0.02, ioc.SinusoidProbe((1.1, 2.9), 0.5, seed=2), name="probed"))
    data = ioc.simulate_dataset(plant, ioc.QuadraticCost([[3.0]], [[1.0]]), specs, utility="none")
    b = ioc.crlb(data, plant, ioc.QuadraticCost([[3.0]], [[1.0]]), noise=0.01)
    assert np.array(b["R_std"]).item() == pytest.approx(0.0, abs=1e-12)
    assert np.array(b["S_std"]).item() > 0


def test_a_design_that_leaves_a_family_open_is_not_identifiable():
    # one pure expert trajectory and no utility: the gain leaves a family of costs beyond the scale
    data = small(utility="none", specs=SPECS[:1])
    with pytest.raises(ioc.NotIdentifiableError, match="do not determine"):
        ioc.crlb(data, PLANT, COST, noise=0.01)


def test_discrete_time():
    digital = ioc.LinearSystem(PLANT.A * 0.05 + np.eye(2), PLANT.B * 0.05, 0.05)
    specs = (TrajectorySpec((1.0, -0.5), 4.0, 0.05, name="expert"),
             TrajectorySpec((-0.5, 0.5), 4.0, 0.05, ioc.SinusoidProbe((0.7, 1.9, 4.3), 1.0, seed=1), name="probed"))
    data = small(specs=specs, system=digital)
    b = ioc.crlb(data, digital, COST, noise=0.01)
    assert np.isfinite(b["S_std"]).all() and (np.array(b["S_std"]) > 0).all()


def test_at_the_fitted_cost_by_default():
    data = small(noise=0.01, seed=1)
    b = ioc.crlb(data, PLANT, noise=0.01)
    truth = ioc.crlb(data, PLANT, COST, noise=0.01)
    assert 0.8 < rel(b["S_std"], COST.S) / rel(truth["S_std"], COST.S) < 1.25


@pytest.mark.parametrize("kwargs, match", [
    ({"cost": ioc.QuadraticCost(np.eye(3), 1.0)}, "the data need"),
    ({"cost": "S=1"}, "cost must be"),
    ({"cost": ([[1.0, 0.0], [0.0, 1.0]], [[-1.0]])}, "positive definite"),
    ({"cost": COST, "noise": -0.1}, "non-negative"),
    ({"cost": COST, "noise": {"y": 1.0}}, "unknown keys"),
    ({"cost": COST, "noise": "loud"}, "noise must be"),
    ({"cost": COST, "step": 0.5}, "step"),
    ({"cost": COST, "system": (np.eye(3), np.ones((3, 1)))}, "(n, m)"),
])
def test_bad_input_is_a_clear_error(kwargs, match):
    kwargs = dict(kwargs)
    system = kwargs.pop("system", PLANT)
    with pytest.raises(ioc.InputError, match=match):
        ioc.crlb(small(), system, **kwargs)


def test_needs_data():
    with pytest.raises(ioc.InputError, match="needs data"):
        ioc.crlb(None, PLANT, COST)


def test_non_uniform_sampling_is_refused():
    tr = small()[1]
    t = tr.t.copy()
    t[5:] += 0.001
    data = ioc.Dataset([small()[0], ioc.Trajectory(t, tr.X, tr.U, tr.V, tr.xi)])
    with pytest.raises(ioc.InputError, match="uniformly sampled"):
        ioc.crlb(data, PLANT, COST, noise=0.01)


def test_cli_fit_crlb_key(tmp_path, capsys):
    from conftest import run_cli

    data = small(noise=0.01, seed=2)
    ioc.write_csv(data, tmp_path / "d.csv")
    (tmp_path / "sys.json").write_text(json.dumps({"A": PLANT.A.tolist(), "B": PLANT.B.tolist()}))
    code, _, err = run_cli(capsys, "fit", tmp_path / "d.csv", "--method", "utility-ls", "--system",
                           tmp_path / "sys.json", "--crlb", "--json", tmp_path / "r.json")
    assert code == 0, err
    out = json.loads((tmp_path / "r.json").read_text())
    assert np.array(out["crlb"]["S_std"]).shape == (2, 2) and (np.array(out["crlb"]["S_std"]) > 0).all()
    code, _, err = run_cli(capsys, "fit", tmp_path / "d.csv", "--method", "utility-ls", "--json",
                           tmp_path / "r2.json")
    assert code == 0, err
    assert json.loads((tmp_path / "r2.json").read_text())["crlb"] is None


def test_compare_rates_errors_against_the_bound():
    data = small(noise=0.01, seed=5)
    truth = {"S": COST.S, "R": COST.R}
    cmp = ioc.compare(data, ["utility-ls"], system=PLANT, truth=truth, uncertainty=None)
    row = cmp.rows[0]
    assert cmp.bound is not None and row.S_over_bound is not None
    expected = np.linalg.norm(row.result.S - COST.S) / np.linalg.norm(cmp.bound["S_std"])
    assert row.S_over_bound == pytest.approx(expected)
    assert "err/CRLB" in cmp.table()
    # no truth: no bound, and the column says so
    assert ioc.compare(data, ["utility-ls"], system=PLANT, uncertainty=None).rows[0].S_over_bound is None
