"""Uncertainty machinery on cases with a known answer."""

import numpy as np
import pytest

import ioc
from ioc.equations.influence import Influence, least_squares_influence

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
    # the §7 keys exactly, §8's extension for K and P (tests/uncertainty_gain_test.py), each matrix's
    # degrees of freedom (None for the bootstrap: its intervals use the normal quantile) and the size of the
    # certificate's bias in S's and R's standard errors (None for the bootstrap)
    assert UNC_KEYS <= set(u) and set(u) - UNC_KEYS == (
        {f"{k}_{s}" for k in "KP" for s in ("std", "lower", "upper")} | {f"{k}_dof" for k in "SRKP"}
        | {"S_bias", "R_bias"})
    assert (u["S_dof"] is None) == (kind == "bootstrap") == (u["S_bias"] is None)
    assert u["method"] == kind and u["level"] == 0.95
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
    with pytest.raises(ioc.InputError, match="bootstrap samples must be"):
        ioc.fit(ds, "oneshot", uncertainty="bootstrap", samples=3)


def test_resample_keeps_every_trajectorys_block_count():
    from ioc.assess.uncertainty import _resample
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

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


def _problem(name, dataset, system=None):
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    spec = ioc.get_method(name)
    p = Problem(name, dataset, system, spec.validate({}), Scaling.identity(dataset.n, dataset.m))
    return spec, p, spec.solve(p)


def test_numerical_influence_of_a_least_squares_is_its_analytic_influence():
    # the utility regression is a plain least squares: the derivative of its answer with respect to one
    # block's weight is (F'F)⁻¹ F_b' r_b exactly, so central differences of refits reproduce the analytic
    # influence up to their second-order error
    from ioc.assess.uncertainty import numerical_influence

    sc = ioc.get_scenario("f16-nondiagonal")
    from ioc.core.linalg import vech

    spec, p, r = _problem("utility-ls", sc.dataset(seed=4, noise=1e-2))
    Ru = p.reduced_utility()
    theta = np.concatenate([vech(r.S), vech(r.R)])
    analytic = least_squares_influence(Ru[:, :-1], theta, [(Rb[:, :-1], -Rb[:, -1]) for Rb in
                                                           p.statistics().utility.blocks])
    numeric = numerical_influence(p, r, spec).cost
    assert np.abs(analytic).max() > 0
    np.testing.assert_allclose(numeric, analytic, rtol=0, atol=2e-2 * np.abs(analytic).max())
    np.testing.assert_allclose(np.diag(numeric.T @ numeric), np.diag(analytic.T @ analytic), rtol=2e-2)


def test_utility_sandwich_matches_the_exact_covariance_of_a_simulated_regression():
    # known answer: a utility regression with exact features and independent noise on ξ only has
    # Cov(θ̂) = σ²(F'F)⁻¹; the block sandwich of ioc estimates it from one sample
    from ioc.equations.influence import least_squares_influence

    rng = np.random.default_rng(5)
    F = rng.standard_normal((2000, 4))
    sigma = 0.05
    theta = np.array([1.0, 0.3, -0.2, 2.0])
    exact = sigma ** 2 * np.linalg.inv(F.T @ F)
    est = []
    for _ in range(3):
        y = F @ theta + sigma * rng.standard_normal(2000)
        th = np.linalg.lstsq(F, y, rcond=None)[0]
        IF = least_squares_influence(F, th, [(F[i:i + 50], y[i:i + 50]) for i in range(0, 2000, 50)])
        est.append(np.diag(Influence.covariance_of(IF, parameters=4)))
    # 40 blocks: each variance estimate has a relative sampling error of about sqrt(2/40) = 0.22
    np.testing.assert_allclose(np.mean(est, axis=0), np.diag(exact), rtol=0.3)


@pytest.mark.parametrize("method", ["sdp", "utility-ls"])
def test_linearized_is_available_for_every_method_and_auto_uses_it(method):
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=3, noise=1e-2), method, sc.system, uncertainty="auto")
    assert r.uncertainty["method"] == "linearized"
    assert np.all(r.uncertainty["S_std"] > 0) and np.all(np.isfinite(r.uncertainty["R_std"]))
    assert "sandwich" in r.diagnostics["uncertainty"]["note"]


def test_seeded_coverage_of_the_numerical_sandwich():
    # a small seeded calibration check of the generic mechanism (sdp through numerical influences):
    # 8 designs (random initial states) at 1 % noise, 7 entries each; the benchmark has the real numbers
    import dataclasses

    sc = ioc.get_scenario("f16-nondiagonal")
    iu = np.triu_indices(3)
    z = []
    for seed in range(8):
        rng = np.random.default_rng(1000 + seed)
        specs = tuple(dataclasses.replace(s, x0=tuple(rng.standard_normal(3) * np.abs(s.x0).max())) for s in sc.specs)
        ds = dataclasses.replace(sc, specs=specs).dataset(seed=seed, noise=1e-2)
        r = ioc.fit(ds, "sdp", sc.system, uncertainty="linearized", certify=False)
        u = r.uncertainty
        z += list(((r.S - sc.cost.S) / u["S_std"])[iu]) + list(((r.R - sc.cost.R) / u["R_std"]).ravel())
    z = np.abs(z)
    assert 0.8 <= np.mean(z <= 1.96) and 0.35 <= np.median(z) <= 1.0


def test_bootstrap_scale_is_robust_to_a_heavy_tail():
    from ioc.assess.uncertainty import _robust_scale

    draws = np.random.default_rng(0).standard_normal((4000, 2))
    draws[:40] *= 100.0  # 1 % of wild resamples (a dropped dominant block)
    np.testing.assert_allclose(_robust_scale(draws), 1.0, rtol=0.08)
    assert np.all(draws.std(axis=0) > 5)


def test_intervals_that_do_not_close_are_reported():
    from ioc.assess.uncertainty import to_user_units

    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=1, noise=1e-3), "oneshot")
    unc = {"method": "linearized", "level": 0.95, "samples": 48, "S_std": np.abs(r.S), "R_std": 1e-3 * np.abs(r.R)}
    out = to_user_units(unc, r, None)
    assert np.allclose(out["S_upper"] - out["S_lower"], 2 * 1.959964 * np.abs(r.S))
    assert any("intervals of S do not close" in w for w in r.warnings)
    assert not any("intervals of S and R" in w for w in r.warnings)


def test_leverage_correction_is_the_cr2_sandwich():
    # known answer: with one row per block, CR2 is HC2, r_i / sqrt(1 - h_ii) with h the hat matrix's diagonal
    rng = np.random.default_rng(7)
    X = rng.standard_normal((60, 3))
    X[0] *= 20.0  # one high-leverage row
    y = X @ np.array([0.5, -1.0, 2.0]) + 0.1 * rng.standard_normal(60)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    IF = least_squares_influence(X, beta, [(X[i:i + 1], y[i:i + 1]) for i in range(60)], leverage=True)
    h = np.einsum("ij,jk,ik->i", X, np.linalg.inv(X.T @ X), X)
    assert 0.5 < h[0] < 0.99  # (inside the clip of 1 - h at 1e-2)
    r = (y - X @ beta) / np.sqrt(1 - h)
    expected = (np.linalg.inv(X.T @ X) @ (X * r[:, None]).T).T
    np.testing.assert_allclose(IF, expected, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("rows", [2, 12])  # fewer and more rows per block than unknowns (both code paths)
def test_leverage_correction_of_power_one_is_the_block_jackknife(rows):
    # known answer: for a least squares, (I - H_bb)^-1 r_b gives (M'M)⁻¹M_b'(I - H_bb)^-1 r_b = θ̂ - θ̂_(-b),
    # the change of the answer when block b is left out (CR3), here against refits without each block
    rng = np.random.default_rng(11)
    X = rng.standard_normal((20 * rows, 4)) * np.repeat(np.geomspace(8.0, 0.5, 20), rows)[:, None]
    y = X @ np.array([0.5, -1.0, 2.0, 0.3]) + 0.1 * np.abs(X[:, 0]) * rng.standard_normal(X.shape[0])
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    blocks = [(X[i:i + rows], y[i:i + rows]) for i in range(0, X.shape[0], rows)]
    IF = least_squares_influence(X, beta, blocks, leverage=1.0)
    keep = [np.setdiff1d(np.arange(X.shape[0]), np.arange(i, i + rows)) for i in range(0, X.shape[0], rows)]
    deleted = np.array([beta - np.linalg.lstsq(X[k], y[k], rcond=None)[0] for k in keep])
    h = [np.linalg.eigvalsh(Mb @ np.linalg.solve(X.T @ X, Mb.T)).max() for Mb, _ in blocks]
    assert max(h) < 0.9  # (inside the cap of the factor at 10)
    np.testing.assert_allclose(IF, deleted, rtol=1e-8, atol=1e-10 * np.abs(deleted).max())
    # CR2 lies between the plain sandwich and the jackknife
    plain, cr2 = (np.abs(least_squares_influence(X, beta, blocks, leverage=a)).sum() for a in (False, True))
    assert plain < cr2 < np.abs(IF).sum()


@pytest.mark.parametrize("bad", [-0.5, 1.5])
def test_leverage_exponent_outside_zero_one_is_refused(bad):
    X = np.eye(3)
    with pytest.raises(ValueError, match="leverage"):
        least_squares_influence(X, np.zeros(3), [(X, np.zeros(3))], leverage=bad)


def test_auto_does_not_linearize_a_constrained_optimum():
    # sdp's residual mode (the equations have no solution inside the cones) is a constrained optimum, not a
    # smooth function of the data: auto bootstraps it and says why
    from ioc.assess.uncertainty import _not_linearizable

    sc = ioc.get_scenario("f16-nondiagonal")
    spec, p, r = _problem("sdp", sc.dataset(seed=0, noise=1e-2), sc.system)
    assert _not_linearizable(p, r) == ""
    r.diagnostics["mode"] = "residual"
    assert "constrained optimum" in _not_linearizable(p, r)
    r.diagnostics["mode"] = "exact"
    r.warnings.append("the regression's estimate was not a valid cost (noisy utility); projected S onto S ⪰ 0")
    assert "projected" in _not_linearizable(p, r)
    spec, p, r = _problem("sdp", sc.dataset(seed=0, noise=1e-2), sc.system)
    r.diagnostics["mode"] = "residual"
    from ioc.assess.uncertainty import estimate_uncertainty

    unc = estimate_uncertainty(p, r, spec, "auto", samples=20)
    assert unc["method"] == "bootstrap" and "constrained optimum" in unc["note"]


def test_auto_linearizes_a_constrained_least_squares_as_the_free_one():
    # oneshot's constrained mode (dc-servo-200hz at 1 %: the least squares' S is outside the cone) has an
    # analytic influence, that of its free least squares: auto takes that conservative sandwich and says so
    from ioc.assess.uncertainty import _not_linearizable

    sc = ioc.get_scenario("dc-servo-200hz")
    r = ioc.fit(sc.dataset(seed=0, noise=1e-2), "oneshot", uncertainty="auto")
    assert r.diagnostics["mode"] == "constrained"
    assert r.uncertainty["method"] == "linearized"
    assert "linearised as the free least squares" in r.diagnostics["uncertainty"]["note"]
    assert np.all(np.asarray(r.uncertainty["S_std"]) > 0)
    spec, p, r2 = _problem("oneshot", sc.dataset(seed=0, noise=1e-2), sc.system)
    assert "constrained optimum" in _not_linearizable(p, r2)  # without the method's influence: not linearised
    assert _not_linearizable(p, r2, spec) == ""


def test_refits_give_the_same_answer_on_every_backend(monkeypatch):
    # the resamples are drawn before dispatch and the refits return in order, so the bootstrap and the
    # numerical influences do not depend on where the refits run (serial, joblib workers, Dask workers)
    import ioc.core.parallel
    from ioc.assess.uncertainty import _bootstrap, numerical_influence

    monkeypatch.setattr(ioc.core.parallel, "parallel_pays", lambda *a, **k: True)  # workers even for these quick refits

    sc = ioc.get_scenario("f16-nondiagonal")
    spec, p, r = _problem("utility-ls", sc.dataset(seed=2, noise=1e-2))
    boot = {b: _bootstrap(p, r, spec, 12, 7, None, backend=b)[0] for b in ("serial", "processes", "dask")}
    for b in ("processes", "dask"):
        for key in ("S", "R", "K"):
            np.testing.assert_array_equal(boot[b][key], boot["serial"][key])
    serial = numerical_influence(p, r, spec, backend="serial").cost
    np.testing.assert_array_equal(numerical_influence(p, r, spec, backend="dask").cost, serial)


def test_a_crashing_refit_is_not_counted_as_a_failed_resample(monkeypatch):
    # a resample whose fit fails (an ioc error) is counted and skipped; anything else is a bug and surfaces
    import ioc.assess.uncertainty as unc

    sc = ioc.get_scenario("f16-nondiagonal")
    spec, p, r = _problem("utility-ls", sc.dataset(seed=2, noise=1e-2))

    def broken(case):
        raise KeyError("boom")

    monkeypatch.setattr(unc, "_refit", broken)
    with pytest.raises(ioc.IOCError, match="crashed: KeyError"):
        unc._bootstrap(p, r, spec, 10, 0, None, backend="serial")
