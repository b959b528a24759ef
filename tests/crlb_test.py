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


# ---- the cross-term and operating-point models (issue 33) ----------------------------------------------------------

CROSS_N = np.array([[0.3], [-0.2]])
DIGITAL = ioc.LinearSystem(PLANT.A * 0.05 + np.eye(2), PLANT.B * 0.05, 0.05)
DIGITAL_SPECS = tuple(TrajectorySpec(s.x0, 4.0, 0.05, s.probe, s.name) for s in SPECS)


def _fd_bound(data, system, cost, sigma, cross, offset):
    """The bound from first principles: central differences of the model's samples, F = J'W²J, its inverse's cost
    block (the nuisance profiled out by the inverse itself, not by the projection crlb uses)."""
    from ioc.equations import likelihood as lk

    des = lk.design(data)
    lay = lk.Layout(2, 1, len(des.tracks), system is None, cross=cross, offset=offset)
    point = data.meta.get("x_ref", np.zeros(2)), data.meta.get("u_ref", np.zeros(1))
    # noise-free data: each trajectory's first sample less the point is its initial deviation
    theta = lay.pack(cost.S, cost.R, [tr.X[0] - point[0] for tr in des.tracks], data.system.A, data.system.B,
                     N=data.meta.get("N"), x_ref=point[0], u_ref=point[1])
    h = 1e-6 * np.maximum(np.abs(theta), 1.0)
    J = np.stack([(lk.means(des, lay, theta + e, system)[0] - lk.means(des, lay, theta - e, system)[0]) / (2 * hi)
                  for e, hi in zip(np.diag(h), h)], axis=1)
    w = np.concatenate([np.full(size, 1 / s) for size, s in zip(des.channel_sizes(), sigma(des))])
    F = (J * w[:, None]).T @ (J * w[:, None])
    return np.sqrt(np.diag(np.linalg.inv(F))[lay.cost])


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
@pytest.mark.parametrize("model_free", [False, True], ids=["model-based", "model-free"])
@pytest.mark.parametrize("cross,offset", [(True, False), (False, True), (True, True)],
                         ids=["cross", "offset", "both"])
def test_cross_and_offset_bounds_are_the_finite_difference_fisher_information(system, model_free, cross, offset):
    pattern = ({"N": CROSS_N} if cross else {}) | ({"x_ref": [0.2, -0.1], "u_ref": [0.3]} if offset else {})
    data = ioc.simulate_dataset(system, COST, DIGITAL_SPECS if system.dt else SPECS, **pattern)
    cost = {"S": COST.S, "R": COST.R, "N": pattern.get("N"), "x_ref": pattern.get("x_ref"),
            "u_ref": pattern.get("u_ref")}
    noise = {"x": [0.01, 0.02], "u": 0.015, "xi": 0.03}  # absolute levels: the same whatever the point

    def sigma(des):
        return np.concatenate([[0.01, 0.02, 0.015] + ([0.03] if tr.rows.size else []) for tr in des.tracks])

    b = ioc.crlb(data, None if model_free else system, cost, noise=noise, cross=cross, offset=offset)
    got = np.concatenate([np.array(b["S_std"])[np.triu_indices(2)], np.ravel(b["R_std"])]
                         + ([np.ravel(b["N_std"])] if cross else []))
    ref = _fd_bound(data, None if model_free else system, COST, sigma, cross, offset)
    assert got.shape == ref.shape
    assert np.allclose(got, ref, rtol=1e-4), (got, ref)


@pytest.mark.parametrize("model", [{"cross": True}, {"offset": True}, {"cross": True, "offset": True}],
                         ids=["cross", "offset", "both"])
def test_the_larger_model_never_has_a_smaller_bound(model):
    # on the plain expert's data (N = 0, no point) the models are nested: more unknowns, no more information
    data = small(noise=0.01)
    plain = ioc.crlb(data, PLANT, COST, noise=0.01)
    big = ioc.crlb(data, PLANT, COST, noise=0.01, **model)
    for key in ("S_std", "R_std"):
        assert (np.array(big[key]) >= np.array(plain[key]) * (1 - 1e-9)).all(), key
    assert "N_std" in big if model.get("cross") else "N_std" not in big


@pytest.mark.parametrize("utility", ["none", "expert"])
def test_cross_term_without_utility_on_probed_samples_is_not_identifiable(utility):
    # with N free any stabilising gain is optimal for some cost, and on the expert's own samples x'Nu = -x'NKx
    # folds into S: only utility on probed samples fixes (S, R, N)
    data = small(utility=utility)
    if utility == "expert":
        ioc.crlb(data, PLANT, COST, noise=0.01)  # the plain model: identifiable from the same data
    with pytest.raises(ioc.NotIdentifiableError):
        ioc.crlb(data, PLANT, COST, noise=0.01, cross=True)


def test_cross_and_offset_flags_are_checked():
    with pytest.raises(ioc.InputError, match="cross"):
        ioc.crlb(small(), PLANT, COST, noise=0.01, cross="yes")
    with pytest.raises(ioc.InputError, match="N"):
        ioc.crlb(small(), PLANT, {"S": COST.S, "R": COST.R, "N": [[1.0, 2.0, 3.0]]}, noise=0.01, cross=True)


def test_cli_fit_crlb_bounds_the_model_the_fit_used(tmp_path, capsys):
    from conftest import run_cli

    data = ioc.simulate_dataset(PLANT, COST, SPECS, noise=0.01, seed=2, N=CROSS_N)
    ioc.write_csv(data, tmp_path / "d.csv")
    (tmp_path / "sys.json").write_text(json.dumps({"A": PLANT.A.tolist(), "B": PLANT.B.tolist()}))
    code, _, err = run_cli(capsys, "fit", tmp_path / "d.csv", "--method", "utility-ls", "--system",
                           tmp_path / "sys.json", "--cross", "--crlb", "--json", tmp_path / "r.json")
    assert code == 0, err
    bound = json.loads((tmp_path / "r.json").read_text())["crlb"]
    assert np.array(bound["N_std"]).shape == (2, 1)
    plain = ioc.crlb(data, PLANT, {"S": COST.S, "R": COST.R}, noise=None)
    assert np.linalg.norm(bound["S_std"]) > np.linalg.norm(plain["S_std"])  # N free: a weaker bound on S
