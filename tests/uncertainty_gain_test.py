"""Intervals of K and P (docs/design.md §8): the Riccati derivative, the sandwich's delta method, coverage, JSON."""

import dataclasses
import json

import numpy as np
import pytest

import ioc
from ioc.core.linalg import unvech, vech, vech_size
from ioc.data.dataset import Dataset
from ioc.data.model import LinearSystem, Trajectory
from ioc.equations.influence import least_squares_influence, riccati_jacobian

UNC_KEYS = {"method", "level", "samples", "S_std", "R_std", "S_lower", "S_upper", "R_lower", "R_upper"}
KP_KEYS = {f"{k}_{s}" for k in "KP" for s in ("std", "lower", "upper")}
DOF_KEYS = {f"{k}_dof" for k in "SRKP"}  # each entry's degrees of freedom (None for the bootstrap)
BIAS_KEYS = {"S_bias", "R_bias"}  # the certificate's bias in S's and R's standard errors (None for the bootstrap)


def _without_system(ds):
    return Dataset(tuple(ds), None, dict(ds.meta), dt=ds.dt)


def _oracle(A, B, S, R, dt):
    """python-control's care / dare (the forward oracle), not ioc's own re-solve."""
    import control

    K, P, _ = control.lqr(A, B, S, R) if dt is None else control.dlqr(A, B, S, R)
    return np.asarray(K), np.asarray(P)


@pytest.mark.parametrize("name", ["f16-nondiagonal", "two-mass-mimo", "dc-servo-200hz", "two-mass-100hz"])
def test_riccati_derivative_is_the_central_difference_of_the_riccati_solver(name):
    # continuous (f16, two-mass) and discrete (dc-servo-200hz, two-mass-100hz) time, single and two inputs;
    # the cost is moved off the scenario's so that no entry of the derivative is special
    sc = ioc.get_scenario(name)
    A, B, dt = sc.system.A, sc.system.B, sc.system.dt
    n, m = B.shape
    rng = np.random.default_rng(0)
    L = rng.standard_normal((n, n))
    S = sc.cost.S + 0.1 * L @ L.T
    R = sc.cost.R + 0.05 * np.eye(m)
    J_K, J_P = riccati_jacobian(sc.system, S, R)
    pn = vech_size(n)
    theta = np.concatenate([vech(S), vech(R)])
    num_K, num_P = [], []
    for k in range(theta.size):
        h = 1e-5 * max(abs(theta[k]), 1e-2 * np.abs(theta).max())  # relative to the entry (R may be small)
        e = np.zeros(theta.size)
        e[k] = h
        (Kp, Pp), (Km, Pm) = (_oracle(A, B, unvech(t[:pn], n), unvech(t[pn:], m), dt) for t in (theta + e, theta - e))
        num_K.append((Kp - Km).ravel() / (2 * h))
        num_P.append(vech(Pp - Pm) / (2 * h))
    num_K, num_P = np.array(num_K).T, np.array(num_P).T
    assert J_K.shape == (m * n, theta.size) and J_P.shape == (pn, theta.size)
    # central differences are accurate to about h² (the truncation) and ε/h (rounding): 1e-6 relative here
    np.testing.assert_allclose(J_K, num_K, rtol=0, atol=1e-6 * np.abs(num_K).max())
    np.testing.assert_allclose(J_P, num_P, rtol=0, atol=1e-6 * np.abs(num_P).max())


def _problem(name, dataset, system=None):
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    spec = ioc.get_method(name)
    p = Problem(name, dataset, system, spec.validate({}), Scaling.identity(dataset.n, dataset.m))
    return spec, p, spec.solve(p)


@pytest.mark.parametrize("name", ["f16-nondiagonal", "dc-servo-200hz"])
def test_delta_method_agrees_with_the_refits_own_gains(name):
    # two routes to the same influence on K and P: the refits' own K, P (central differences of the block
    # weights, each refit's K, P from lqr at its own S, R) and the refits' influence on (S, R) times the Riccati
    # derivative; they differ by the second-order terms of the differences only (continuous time, and
    # discrete time: the DARE's derivative)
    from ioc.assess.uncertainty import gain_rows, numerical_influence

    sc = ioc.get_scenario(name)
    spec, p, r = _problem("utility-ls", sc.dataset(seed=4, noise=1e-2), sc.system)
    numeric = numerical_influence(p, r, spec, backend="serial")
    K_rows, P_rows = gain_rows(p, r, dataclasses.replace(numeric, K=None, P=None))
    assert numeric.K.shape == K_rows.shape == (p.statistics().blocks, 3) and np.abs(K_rows).max() > 0
    np.testing.assert_allclose(numeric.K, K_rows, rtol=0, atol=1e-3 * np.abs(K_rows).max())
    np.testing.assert_allclose(numeric.P, P_rows, rtol=0, atol=1e-3 * np.abs(P_rows).max())


def test_delta_method_of_the_analytic_sandwich_agrees_with_refits():
    # the analytic least-squares influence on (S, R) (utility-ls, exact in the block weights) times the Riccati
    # derivative against the refits' own K: the whole analytic route of oneshot and utility-ls with a system
    from ioc.assess.uncertainty import gain_rows, numerical_influence

    sc = ioc.get_scenario("f16-nondiagonal")
    spec, p, r = _problem("utility-ls", sc.dataset(seed=4, noise=1e-2), sc.system)
    numeric = numerical_influence(p, r, spec, backend="serial")
    inf = spec.influence(p, r)
    assert inf.K is None and inf.P is None  # with a system: the Riccati route
    # the refits measure the plain derivative: compare the influence without spec.influence's CR2 correction
    Ru = p.reduced_utility()
    theta = np.concatenate([vech(r.S), vech(r.R)])
    plain = least_squares_influence(Ru[:, :-1], theta, [(Rb[:, :-1], -Rb[:, -1]) for Rb in
                                                        p.statistics().utility.blocks])
    K_rows, P_rows = gain_rows(p, r, dataclasses.replace(inf, cost=plain))
    np.testing.assert_allclose(numeric.K, K_rows, rtol=0, atol=2e-2 * np.abs(K_rows).max())
    np.testing.assert_allclose(numeric.P, P_rows, rtol=0, atol=2e-2 * np.abs(P_rows).max())


def test_without_a_system_oneshots_K_is_the_gain_estimate_and_its_P_the_least_squares():
    # no system: K is K̂ (its influence is the gain regression's) and P the least squares' own block
    from ioc.equations.influence import BLOCK_LEVERAGE, gain_influence

    sc = ioc.get_scenario("f16-nondiagonal")
    spec, p, r = _problem("oneshot", _without_system(sc.dataset(seed=1, noise=1e-2)))
    inf = spec.influence(p, r)
    # (leverage-corrected as the cost's influences are: the same footing for S, R and K)
    np.testing.assert_allclose(inf.K, gain_influence(p.statistics(), p.gain(), leverage=BLOCK_LEVERAGE))
    assert inf.P.shape == (p.statistics().blocks, 6) and np.abs(inf.P).max() > 0
    spec, p, r = _problem("oneshot", sc.dataset(seed=1, noise=1e-2), sc.system)
    inf = spec.influence(p, r)
    assert inf.K is None and inf.P is None  # the Riccati solution's: ioc.assess.uncertainty differentiates it


def _design(sc, seed, noise):
    # random initial states per seed, as comparisons/calibration.py draws them (the designs differ)
    rng = np.random.default_rng(1000 + seed)
    specs = tuple(dataclasses.replace(s, x0=tuple(rng.standard_normal(len(s.x0)) * np.abs(s.x0).max()))
                  for s in sc.specs)
    return dataclasses.replace(sc, specs=specs).dataset(seed=seed, noise=noise)


def test_seeded_coverage_of_the_gains_intervals():
    # oneshot on two-mass-mimo at 1 % noise, the system given (K = lqr at the recovered cost, its sandwich
    # through the Riccati derivative), 30 designs x 8 entries of K against python-control's gain at the true
    # cost. A run of exactly this (before the bounds were set): 30 of 30 least-squares fits, coverage 0.946,
    # median |z| 0.70; the bounds leave room for the binomial error (about 0.015) and a design or two more
    sc = ioc.get_scenario("two-mass-mimo")
    K_true, _ = _oracle(sc.system.A, sc.system.B, sc.cost.S, sc.cost.R, None)
    z = []
    for seed in range(30):
        r = ioc.fit(_design(sc, seed, 1e-2), "oneshot", certify=False, uncertainty="linearized")
        if r.diagnostics["mode"] == "lstsq":  # (auto bootstraps a constrained optimum; none here on that run)
            z += list(np.ravel((r.K - K_true) / r.uncertainty["K_std"]))
    z = np.abs(z)
    assert z.size >= 8 * 25
    assert 0.85 <= np.mean(z <= 1.959964) <= 1.0
    assert 0.4 <= np.median(z) <= 1.0  # neither uselessly wide nor far too narrow


@pytest.mark.parametrize("method,kind", [("oneshot", "linearized"), ("oneshot", "bootstrap"), ("sdp", "linearized")])
def test_json_round_trip_of_the_gains_intervals(method, kind):
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=2, noise=1e-2), method, uncertainty=kind, samples=30)
    u = json.loads(r.to_json())["uncertainty"]
    assert set(u) == UNC_KEYS | KP_KEYS | DOF_KEYS | BIAS_KEYS and u["method"] == kind
    from scipy.stats import t as student

    for key, X in (("K", r.K), ("P", r.P)):
        std = np.array(u[f"{key}_std"])
        assert std.shape == X.shape and np.all(std > 0) and np.all(np.isfinite(std))
        np.testing.assert_array_equal(std, r.uncertainty[f"{key}_std"])
        q = 1.959964 if u[f"{key}_dof"] is None else student.ppf(0.975, np.array(u[f"{key}_dof"]))
        np.testing.assert_allclose(np.array(u[f"{key}_upper"]) - X, q * std, rtol=1e-6)
        np.testing.assert_allclose(X - np.array(u[f"{key}_lower"]), q * std, rtol=1e-6)
    np.testing.assert_allclose(u["P_std"], np.array(u["P_std"]).T)  # a symmetric matrix's
    text = r.summary()
    assert "K[0,0]" in text  # the gain's intervals in the table too


def test_keys_are_null_where_the_result_has_no_P():
    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(_without_system(sc.dataset(seed=2, noise=1e-2)), "utility-ls", uncertainty="auto")
    assert r.P is None
    u = json.loads(r.to_json())["uncertainty"]
    assert set(u) == UNC_KEYS | KP_KEYS | DOF_KEYS | BIAS_KEYS
    assert u["P_std"] is None and u["P_lower"] is None and u["P_upper"] is None
    assert np.all(np.array(u["K_std"]) > 0)  # K is K̂ there: the gain regression's own sandwich
    assert "K[0,0]" in r.summary()


def test_gains_intervals_map_back_like_the_gain():
    # K = Du K̃ Dx⁻¹ and P = c Dx⁻¹ P̃ Dx⁻¹ (docs/design.md §6.3): a standard error in the scaled units maps with
    # the same positive factors, entry by entry
    from ioc.assess.uncertainty import to_user_units
    from ioc.data.scaling import Scaling

    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=1, noise=1e-3), "oneshot")
    scaling = Scaling(np.array([10.0, 100.0, 0.1]), np.array([1e3]), 1e-2)
    K_s, P_s = np.array([[1.0, 2.0, 3.0]]), np.arange(1.0, 10.0).reshape(3, 3)
    unc = {"method": "linearized", "level": 0.9, "samples": 48, "S_std": np.abs(r.S), "R_std": np.abs(r.R),
           "K_std": K_s, "P_std": P_s + P_s.T}
    out = to_user_units(unc, r, scaling)
    np.testing.assert_allclose(out["K_std"], 1e3 * K_s / np.array([10.0, 100.0, 0.1]))
    np.testing.assert_allclose(out["P_std"], 1e-2 * (P_s + P_s.T) / np.outer([10.0, 100.0, 0.1], [10.0, 100.0, 0.1]))
    np.testing.assert_allclose(out["K_upper"] - r.K, 1.6448536 * out["K_std"])


def test_gains_intervals_are_in_the_users_units_end_to_end():
    # the same data with the states in milli-units: x → 1000 x, so K → K / 1000 and P → P / 10⁶; the fit
    # runs in scaled units (Scaling.decades). With the utility weight given, the fit and its intervals are
    # equivariant to rounding (the automatic weight is estimated in the fit's own units, which moves the
    # answer by about 0.1 % and its grouped sandwich by up to 10 %)
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset(seed=3, noise=1e-2)
    c = 1e3
    milli = Dataset(tuple(Trajectory(tr.t, c * tr.X, tr.U, tr.V, tr.xi, name=tr.name) for tr in ds),
                    LinearSystem(sc.system.A, c * sc.system.B), dict(ds.meta))
    plain = ioc.fit(ds, "oneshot", uncertainty="linearized", utility_weight=1.0).uncertainty
    scaled_fit = ioc.fit(milli, "oneshot", uncertainty="linearized", utility_weight=1.0)
    assert not np.all(scaled_fit.diagnostics["scaling"]["dx"] == 1)  # the fit did run in other units
    u = scaled_fit.uncertainty
    np.testing.assert_allclose(c ** 2 * u["S_std"], plain["S_std"], rtol=1e-8)
    np.testing.assert_allclose(c * u["K_std"], plain["K_std"], rtol=1e-8)
    np.testing.assert_allclose(c ** 2 * u["P_std"], plain["P_std"], rtol=1e-8)


def test_bootstrap_through_a_reference_moves_K_with_the_references_change():
    # the trajectory fit is bootstrapped through sdp: each resample's K is the fit's K plus the change of
    # sdp's K on it, so the spread is sdp's own resampled spread of K
    from ioc.assess.uncertainty import _bootstrap

    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset(seed=5, noise=1e-2)
    spec, p, r = _problem("trajectory", ds, sc.system)
    std, count, failed, note = _bootstrap(p, r, spec, 20, 3, None, backend="serial")
    assert "reference method 'sdp'" in note and count + failed == 20
    spec_sdp, p_sdp, r_sdp = _problem("sdp", ds, sc.system)
    own, *_ = _bootstrap(p_sdp, r_sdp, spec_sdp, 20, 3, None, backend="serial")
    np.testing.assert_allclose(std["K"], own["K"], rtol=1e-8)
    np.testing.assert_allclose(std["P"], own["P"], rtol=1e-8)
    assert np.all(std["K"] > 0)


def test_the_comparison_report_states_the_gains_intervals():
    from ioc.apps.comparison import ComparisonRow
    from ioc.apps.report import _paragraph

    sc = ioc.get_scenario("f16-nondiagonal")
    r = ioc.fit(sc.dataset(seed=2, noise=1e-2), "oneshot", uncertainty="linearized")
    spread = float(np.linalg.norm(r.uncertainty["S_std"]) / np.linalg.norm(r.S))
    row = ComparisonRow("oneshot", "ok", result=r, S_spread=spread, converged=True, seconds=0.1)
    text = _paragraph(row)
    half = 100 * 1.959964 * np.linalg.norm(r.uncertainty["K_std"]) / np.linalg.norm(r.K)
    assert f"Those of its gain K have a half-width of {half:.2g} % of ||K||." in text


@pytest.mark.parametrize("name", ["f16-nondiagonal", "dc-servo-200hz"])
def test_the_riccati_route_only_where_K_and_P_are_the_riccati_solution(name):
    # K, P from lqr at the recovered cost take the delta method; a K (or P) from elsewhere (the hippocampal
    # method's model-free iterate, say) is not the Riccati solution's, and gets no derivative of it
    from ioc.assess.uncertainty import _riccati_solution, gain_rows

    sc = ioc.get_scenario(name)
    spec, p, r = _problem("oneshot", sc.dataset(seed=1, noise=1e-2), sc.system)
    assert _riccati_solution(p.system, r.S, r.R, r.K, r.P)
    inf = spec.influence(p, r)
    K_rows, P_rows = gain_rows(p, r, inf)
    assert K_rows is not None and P_rows is not None
    r.K = r.K * (1 + 1e-4)
    assert not _riccati_solution(p.system, r.S, r.R, r.K, r.P)
    K_rows, P_rows2 = gain_rows(p, r, inf)
    assert K_rows is None
    np.testing.assert_allclose(P_rows2, P_rows)  # P is still the Riccati solution (found by the re-solve)
    r.P = r.P * (1 + 1e-4)
    assert gain_rows(p, r, inf) == (None, None)
