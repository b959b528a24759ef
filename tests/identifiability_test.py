"""Identifiability diagnostics (docs/design.md §4): regressor ranks and the undetermined dimension."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ioc
from ioc.core.linalg import solve_with_nullspace, unvech, vech
from ioc.equations.identifiability import (
    check_persistent_excitation,
    identifiability_report,
    policy_iteration_rank,
    undetermined_from_gain,
)
from ioc.equations.optimality import model_based_nullity, optimality_map
from ioc.statistics.moments import utility_rows, window_moments

F16 = ("f16-diagonal", "f16-nondiagonal")


def _without_utility(ds):
    return ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, t.V, None, t.name) for t in ds], ds.system)


def test_formula_values():
    assert undetermined_from_gain(3, 1) == 3  # the F-16
    assert undetermined_from_gain(4, 2) == 4
    assert undetermined_from_gain(2, 2) == 1
    assert undetermined_from_gain(1, 1) == 0


def test_optimality_map_matches_direct_evaluation(rng):
    """H θ reproduces B'P - RK and A'P + PA - K'RK + S evaluated directly, for random θ."""
    n, m = 4, 2
    A, B, K = rng.standard_normal((n, n)), rng.standard_normal((n, m)), rng.standard_normal((m, n))
    H = optimality_map(A, B, K)
    r1, r2 = slice(0, m * n), slice(m * n, None)
    P, S, R = (unvech(rng.standard_normal(k)) for k in (10, 10, 3))
    out = H @ np.concatenate([vech(P), vech(S), vech(R)])
    np.testing.assert_allclose(out[r1], (B.T @ P - R @ K).reshape(-1), atol=1e-12)
    E2 = A.T @ P + P @ A - K.T @ R @ K + S
    iu, ju = np.triu_indices(n)
    np.testing.assert_allclose(out[r2], E2[iu, ju] * np.where(iu == ju, 1, np.sqrt(2)), atol=1e-12)


@pytest.mark.parametrize("name", F16)
def test_truth_is_in_the_null_space_and_gain_alone_leaves_three(name):
    sc = ioc.get_scenario(name)
    tr = sc.truth()
    H = optimality_map(sc.system.A, sc.system.B, tr["K"])
    theta = np.concatenate([vech(tr["P"]), vech(tr["S"]), vech(tr["R"])])
    assert np.linalg.norm(H @ theta) <= 1e-12 * np.linalg.norm(H) * np.linalg.norm(theta)
    rep = identifiability_report(None, sc.system, tr["K"])
    assert rep.undetermined == rep.undetermined_from_gain == rep.formula == 3
    assert model_based_nullity(sc.system, tr["K"]) == 4  # 3 plus the scale


def test_dimension_is_unit_independent():
    """Scale-aware tolerance: the count does not move when the states are measured in other units."""
    sc = ioc.get_scenario("f16-nondiagonal")
    T = np.diag([1e-4, 1.0, 1e4])  # x = T x'
    A = np.linalg.solve(T, sc.system.A @ T)
    B = np.linalg.solve(T, sc.system.B)
    K = sc.truth()["K"] @ T
    assert model_based_nullity((A, B), K) - 1 == 3


@st.composite
def systems(draw):
    n = draw(st.integers(1, 6))
    m = draw(st.integers(1, min(3, n)))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    return n, m, seed


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems())
def test_gain_alone_dimension_on_random_systems(case):
    n, m, seed = case
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    system = ioc.LinearSystem(A, B)
    if not system.is_stabilizable():
        return
    L = rng.standard_normal((n, n))
    G = rng.standard_normal((m, m))
    cost = ioc.QuadraticCost(L @ L.T + 0.1 * np.eye(n), G @ G.T + 0.5 * np.eye(m))
    K, _ = cost.lqr(system)
    rep = identifiability_report(None, system, K)
    assert rep.undetermined == (n - m) * (n - m + 1) // 2 + m - 1


@pytest.mark.parametrize("name", ("f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility"))
def test_expert_utility_samples_leave_nothing_open(name):
    ds = ioc.get_scenario(name).dataset()
    rep = identifiability_report(ds)
    assert rep.undetermined == 0 and rep.source.startswith("model-based map with the utility rows")
    # the utility regressor alone is short by m(m+1)/2 = 1 on pure expert samples ...
    assert (rep.regressors["utility"].rank, rep.regressors["utility"].needed) == (6, 7)
    # ... but with the window equations the model-free system has full rank 13 of 13
    comb = rep.regressors["fixed-point + utility"]
    assert (comb.rank, comb.needed) == (13, 13)
    model_free = identifiability_report(ioc.Dataset(ds.trajectories))
    assert model_free.undetermined == 0


def test_without_utility_report_names_the_family():
    ds = _without_utility(ioc.get_scenario("f16-diagonal").dataset())
    rep = identifiability_report(ds)
    assert rep.undetermined == 3 and not rep.has_utility
    assert "utility" not in rep.regressors
    assert rep.regressors["fixed-point"].rank == rep.regressors["fixed-point"].needed == 9
    assert "3" in rep.summary()
    assert rep.as_dict()["undetermined"] == 3


def test_pure_expert_data_ranks():
    """On u = -Kx data the PI regressor has rank 6 of 9 (docs/design.md §4) and the fixed-point one is short too."""
    ds = ioc.get_scenario("f16-diagonal").dataset()
    expert = ioc.Dataset(ds.trajectories[:1], ds.system)
    Rf = window_moments(expert).reduced()
    K = ioc.estimate_gain(expert)
    assert (policy_iteration_rank(Rf, K).rank, policy_iteration_rank(Rf, K).needed) == (6, 9)
    rep = identifiability_report(expert)
    assert rep.regressors["fixed-point"].rank < rep.regressors["fixed-point"].needed
    with pytest.raises(ioc.NotPersistentlyExcitingError, match="rank 6 of 9"):
        check_persistent_excitation(expert.has_probe, Rf, K, "test")


def test_solve_with_nullspace_exact_and_open_directions(rng):
    M = rng.standard_normal((6, 8)) * np.logspace(-6, 6, 8)[None, :]  # badly scaled columns
    x = rng.standard_normal(8)
    ns = solve_with_nullspace(M, M @ x)
    assert ns.rank == 6 and ns.dimension == 2
    assert np.linalg.norm(M @ ns.theta - M @ x) <= 1e-10 * np.linalg.norm(M @ x)
    assert np.linalg.norm(M @ ns.basis) <= 1e-9 * np.linalg.norm(M) * np.linalg.norm(ns.basis)
    # x lies in theta + span(basis)
    coef, *_ = np.linalg.lstsq(ns.basis, x - ns.theta, rcond=None)
    assert np.linalg.norm(ns.basis @ coef - (x - ns.theta)) <= 1e-10 * np.linalg.norm(x - ns.theta)


def test_utility_rows_only_on_expert_reduce_rank_by_m():
    ds = ioc.get_scenario("two-mass-mimo").dataset()
    expert = ioc.Dataset(ds.trajectories[:1], ds.system)
    rep = identifiability_report(expert)
    u = rep.regressors["utility"]
    assert u.needed - u.rank == 3  # m(m+1)/2 for m = 2
    assert rep.undetermined == 0  # the model-based map with expert utility still fixes everything
    assert utility_rows(expert).count == expert[0].k
