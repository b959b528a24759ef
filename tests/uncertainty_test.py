"""Uncertainty machinery on cases with a known answer."""

import numpy as np
import pytest

import ioc
from ioc.influence import Influence, least_squares_influence

UNC_KEYS = {"method", "level", "samples", "S_std", "R_std", "S_lower", "S_upper", "R_lower", "R_upper"}


def test_block_sandwich_of_a_linear_regression_is_the_textbook_formula():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((400, 3))
    y = X @ np.array([1.0, -2.0, 0.5]) + 0.1 * rng.standard_normal(400)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    blocks = [(X[i:i + 20], y[i:i + 20]) for i in range(0, 400, 20)]
    IF = least_squares_influence(X, beta, blocks)
    # Σ_b IF_b IF_b' = (X'X)⁻¹ (Σ_b X_b' r_b r_b' X_b) (X'X)⁻¹, the cluster-robust covariance
    Ginv = np.linalg.inv(X.T @ X)
    meat = sum(np.outer(Xb.T @ (yb - Xb @ beta), Xb.T @ (yb - Xb @ beta)) for Xb, yb in blocks)
    assert np.allclose(IF.T @ IF, Ginv @ meat @ Ginv, rtol=1e-10, atol=1e-14)
    # and with independent noise it agrees with σ²(X'X)⁻¹ to sampling accuracy (20 blocks)
    cov = Influence.covariance_of(IF)
    assert np.allclose(np.sqrt(np.diag(cov)), 0.1 * np.sqrt(np.diag(Ginv)), rtol=0.5)


@pytest.mark.parametrize("kind", ["linearized", "bootstrap"])
def test_result_json_carries_the_uncertainty(kind):
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=2, noise=0.01), "oneshot", uncertainty=kind, samples=30)
    u = r.to_dict()["uncertainty"]
    assert set(u) == UNC_KEYS and u["method"] == kind and u["level"] == 0.95
    S_std = np.array(u["S_std"])
    assert S_std.shape == (3, 3) and np.all(S_std > 0) and np.allclose(S_std, S_std.T)
    assert np.all(np.array(u["S_lower"]) < r.S) and np.all(r.S < np.array(u["S_upper"]))


def test_no_uncertainty_unless_asked():
    sc = ioc.get_scenario("f16-nondiagonal")
    assert ioc.fit(sc.dataset(), "sdp").to_dict()["uncertainty"] is None


def test_bad_requests_are_input_errors():
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    with pytest.raises(ioc.InputError, match="uncertainty must be one of"):
        ioc.fit(ds, "oneshot", uncertainty="jackknife")
    with pytest.raises(ioc.InputError, match="level must be"):
        ioc.fit(ds, "oneshot", uncertainty="auto", level=95)
    with pytest.raises(ioc.InputError, match="no linearized uncertainty"):
        ioc.fit(ds, "sdp", uncertainty="linearized")


def test_resample_keeps_every_trajectorys_block_count():
    from ioc.pipeline import Problem
    from ioc.scaling import Scaling
    from ioc.uncertainty import _resample

    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    p = Problem("oneshot", ds, None, ioc.get_method("oneshot").validate({}), Scaling.identity(3, 1))
    st = p.statistics()
    rs = _resample(st, np.random.default_rng(1))
    assert rs.windows.total.shape == st.windows.total.shape
    assert not np.allclose(np.abs(rs.windows.total), np.abs(st.windows.total))


def test_seeded_coverage_is_not_absurd():
    # a small seeded check of calibration (the benchmark under comparisons/ has the real numbers):
    # over 8 seeds at 0.1 % noise, the 95 % linearized intervals of the 7 distinct entries of S and R
    # cover the truth in most cases and are not uselessly wide
    sc = ioc.get_scenario("f16-nondiagonal")
    inside, width = [], []
    iu = np.triu_indices(3)
    for seed in range(8):
        r = ioc.fit(sc.dataset(seed=seed, noise=1e-3), "oneshot", uncertainty="linearized")
        u = r.uncertainty
        inside += list(((u["S_lower"] <= sc.cost.S) & (sc.cost.S <= u["S_upper"]))[iu])
        inside += list(((u["R_lower"] <= sc.cost.R) & (sc.cost.R <= u["R_upper"])).ravel())
        width.append(np.max(u["S_std"] / np.abs(sc.cost.S).max()))
    assert np.mean(inside) >= 0.7
    assert np.median(width) < 0.05


def test_small_sample_factor_of_the_sandwich():
    # CR1: the block residuals are shorter than the errors by the fitted degrees of freedom
    rows = np.random.default_rng(3).standard_normal((20, 4))
    centred = rows - rows.mean(axis=0)
    np.testing.assert_allclose(Influence.covariance_of(rows, parameters=5), centred.T @ centred * 20 / 15)
    np.testing.assert_allclose(Influence.covariance_of(rows), centred.T @ centred * 20 / 19)
