"""Published cases, second part (issue 30, items 5, 7, 9, 11): costs outside the model, the deadbeat
plant, Priess et al.'s LMI, and what the messages claim.

The data come from :mod:`published_cases_test` (python-control's ``lqr``/``dlqr`` and
``forced_response``, independent of ``ioc.simulate``). python-control's ``test_dare``
(``mateqn_test.py``) solves the DARE for an indefinite ``Q = [[2, 1], [1, 0]]``: its gain is
stabilising, but no cost with ``S ⪰ 0`` gives it.
"""

import numpy as np
import pytest
from published_cases_test import ALTAIR1, CAREX1, DAREX5, DEADBEAT, DIESEL, INTEGRATOR, arrays, data, expert

import ioc

DARE_INDEFINITE = dict(A=[[-0.6, 0.0], [-0.1, -0.4]], B=[[2.0, 1.0], [0.0, 1.0]], Q=[[2.0, 1.0], [1.0, 0.0]],
                       R=np.eye(2), dt=1.0)


@pytest.fixture(scope="module")
def dare_indefinite():
    assert np.linalg.eigvalsh(np.asarray(DARE_INDEFINITE["Q"])).min() < 0  # the published Q is indefinite
    return data(DARE_INDEFINITE, "all")


@pytest.mark.parametrize("method", ["hippocampal", "oneshot", "sdp", "utility-ls"])
def test_indefinite_published_cost_is_reported_not_a_valid_cost_by_every_method(dare_indefinite, method):
    r = ioc.fit(dare_indefinite, method)
    assert not r.success  # never certified as if it were a cost of the model
    assert np.linalg.eigvalsh(r.S).min() >= -1e-9 * np.abs(r.S).max()  # what is returned lies inside S ⪰ 0
    assert np.linalg.eigvalsh(r.R).min() > 0
    assert any("not a valid cost" in w for w in r.warnings)  # the shared sentence (ioc.methods.cone)


# ---- the deadbeat plant (python-control's dlqr test: A = 0, B = 1, so K = 0 for every cost) ----------

@pytest.fixture(scope="module")
def deadbeat_all():
    np.testing.assert_array_equal(expert(DEADBEAT)[0], [[0.0]])
    return data(DEADBEAT, "all")


def test_hippocampal_recovers_the_deadbeat_cost(deadbeat_all):
    # a zero expert gain: the gain error is measured against the data's scale, not against ‖K̂‖ = 0
    r = ioc.fit(deadbeat_all, "hippocampal")
    _, _, Q, R, _ = arrays(DEADBEAT)
    assert r.success
    np.testing.assert_allclose(r.S, Q, rtol=1e-9)
    np.testing.assert_allclose(r.R, R, rtol=1e-9)
    assert np.abs(r.K).max() < 1e-12


@pytest.mark.parametrize("utility", ["none", "expert"])
def test_sdp_residual_mode_on_the_deadbeat_plant_returns_a_member(utility):
    # B'P(A - BK) = RK holds for every cost here (both sides vanish): the residual weights must not divide by it
    ds = data(DEADBEAT, utility)
    r = ioc.fit(ds, "sdp", normalize="trace", mode="residual")
    assert np.linalg.eigvalsh(r.S).min() >= 0 and np.linalg.eigvalsh(r.R).min() > 0
    assert np.abs(r.K).max() < 1e-12  # every cost gives the deadbeat gain
    if utility == "expert":  # u = 0 there, so the utility x'Sx fixes S
        np.testing.assert_allclose(r.S, arrays(DEADBEAT)[2], rtol=1e-8)
    else:
        assert np.trace(r.R) == pytest.approx(1.0)


# ---- Priess et al. 2015's LMI and its relaxation ---------------------------------------------------

def lmi_bound(case, relaxed):
    """The optimal value α of Priess et al.'s LMI, transcribed from the paper (unique even where its member
    is not): min α over P, Q, R with the optimality conditions for the known gain, P ⪰ 0,
    I ⪯ Q ⪯ αI (relaxed: 0 ⪯ Q ⪯ αI) and I ⪯ R ⪯ αI. None when infeasible."""
    import cvxpy as cp

    A, B, _, _, dt = arrays(case)
    K = expert(case)[0]
    n, m = B.shape
    P, Q, R = (cp.Variable((k, k), symmetric=True) for k in (n, n, m))
    a = cp.Variable()
    if dt is None:
        cons = [B.T @ P == R @ K, A.T @ P + P @ A - K.T @ R @ K + Q == 0]
    else:
        AK = A - B @ K
        cons = [B.T @ P @ AK == R @ K, AK.T @ P @ AK - P + K.T @ R @ K + Q == 0]
    cons += [P >> 0, Q >> (0 if relaxed else 1) * np.eye(n), Q << a * np.eye(n), R >> np.eye(m), R << a * np.eye(m)]
    problem = cp.Problem(cp.Minimize(a), cons)
    problem.solve(solver="CLARABEL")
    return float(a.value) if problem.status == "optimal" else None


def bound_of(r):
    """The member's α at its scale (min eigenvalue of S, R set to 1 for the published rule)."""
    wS, wR = np.linalg.eigvalsh(r.S), np.linalg.eigvalsh(r.R)
    return max(wS.max(), wR.max()) / wR.min()


@pytest.mark.parametrize("name, case", [("carex1", CAREX1), ("darex5", DAREX5), ("diesel", DIESEL),
                                        ("deadbeat", DEADBEAT)])
@pytest.mark.parametrize("rule", ["priess", "priess-relaxed"])
def test_priess_rules_attain_the_published_lmi_optimum(name, case, rule):
    A, B, _, _, dt = arrays(case)
    r = ioc.fit(None, "sdp", ioc.LinearSystem(A, B, dt), gain=expert(case)[0], normalize=rule)
    wS, wR = np.linalg.eigvalsh(r.S), np.linalg.eigvalsh(r.R)
    assert wR.min() >= 1 - 1e-6 and wS.min() >= (1 - 1e-6 if rule == "priess" else -1e-9)  # inside the LMI
    assert min(wS.min(), wR.min()) == pytest.approx(1.0, rel=1e-6) or rule == "priess-relaxed"
    alpha = max(wS.max(), wR.max())
    assert alpha == pytest.approx(lmi_bound(case, relaxed=rule == "priess-relaxed"), rel=1e-5)
    assert ioc.gain_error(r.K, expert(case)[0]) < 1e-8


def test_published_lmi_differs_from_its_relaxation_where_S_would_be_singular():
    # DAREX #5: the relaxation's bound 2 needs a singular S; the LMI's is 7 (both by the transcription)
    assert lmi_bound(DAREX5, relaxed=True) == pytest.approx(2.0, rel=1e-6)
    assert lmi_bound(DAREX5, relaxed=False) == pytest.approx(7.0, rel=1e-6)


@pytest.mark.parametrize("name, case, S, R", [
    ("deadbeat", DEADBEAT, [[1.0]], [[1.0]]),              # K = 0 for every cost: α = 1 forces S = R = 1
    ("integrator", INTEGRATOR, [[5.0]], [[1.0]]),          # S/R = 5 (truth 10, 2): R = 1 is the least bound
    ("carex1", CAREX1, np.diag([1.0, 2.0]), [[1.0]])])     # family S = [[r, c], [c, 2r]]: α = 2r at c = 0, r = 1
def test_published_lmi_members_derived_by_hand(name, case, S, R):
    A, B, _, _, dt = arrays(case)
    for ds in (None, data(case, "none", duration=4.0)):
        kw = dict(gain=expert(case)[0]) if ds is None else {}
        r = ioc.fit(ds, "sdp", ioc.LinearSystem(A, B, dt) if ds is None else None, normalize="priess", **kw)
        np.testing.assert_allclose(r.S, S, atol=1e-6)
        np.testing.assert_allclose(r.R, R, atol=1e-6)


def test_published_lmi_refuses_a_gain_whose_every_cost_has_a_singular_S():
    # Altair example 1: B'P = rK with K₁ = 0 gives p₁₂ = -p₁₁, so S₁₁ = -(A'P + PA)₁₁ = -1.6(p₁₁ + p₁₂) = 0
    A, B, _, _, _ = arrays(ALTAIR1)
    K = expert(ALTAIR1)[0]
    for method, ds in (("sdp", None), ("oneshot", data(ALTAIR1, "none", duration=4.0))):
        kw = dict(gain=K) if ds is None else {}
        system = ioc.LinearSystem(A, B) if ds is None else None
        with pytest.raises(ioc.SolverError, match="priess-relaxed") as exc:
            ioc.fit(ds, method, system, normalize="priess", **kw)
        assert exc.value.exit_code == 4
        r = ioc.fit(ds, method, system, normalize="priess-relaxed", **kw)
        assert np.linalg.eigvalsh(r.R).min() == pytest.approx(1.0, rel=1e-6)
        assert abs(r.S[0, 0]) < 1e-6 * np.abs(r.S).max()


# ---- what the messages claim ------------------------------------------------------------------------

@pytest.mark.parametrize("name, case", [("carex1", CAREX1), ("darex5", DAREX5), ("deadbeat", DEADBEAT)])
def test_every_method_counts_the_family_as_the_identifiability_report_does(name, case):
    # one convention: without utility the family is counted up to scale (docs/design.md §4.2)
    ds = data(case, "none", duration=4.0)
    expected = ioc.identifiability_report(system=ds.system, K=expert(case)[0]).undetermined_from_gain
    for method in ("hippocampal", "oneshot", "sdp", "trajectory"):
        with pytest.raises(ioc.NotIdentifiableError) as exc:
            ioc.fit(ds, method)
        assert exc.value.dimension == expected, method


def test_full_rank_without_a_probe_on_noise_free_data_is_not_blamed_on_noise():
    # the probe is in the inputs but not recorded: noise-free data whose rank comes from it
    ds = data(CAREX1, "all", duration=4.0)
    hidden = ioc.Dataset([ioc.Trajectory(t.t, t.X, t.U, None, t.xi, t.name) for t in ds], ds.system)
    for method in ("oneshot", "hippocampal"):
        with pytest.raises(ioc.NotPersistentlyExcitingError) as exc:
            ioc.fit(hidden, method)
        assert exc.value.rank == exc.value.needed
        assert "noise alone" not in str(exc.value)


def test_a_small_condition_number_is_not_called_near_singular():
    from ioc.equations.identifiability import CONDITION_WARN, RankReport

    def report(cond):
        return RankReport("policy-iteration regressor", 5, 5, np.array([cond, 1.0]), cond)

    small = report(4.9).warning("oneshot", data_error=5e-3)  # costs up to 2.5 %: worth a warning
    assert small is not None and "near-singular" not in small
    assert "near-singular" in report(10 * CONDITION_WARN).warning("oneshot", data_error=1e-6)
    assert report(4.9).warning("oneshot", data_error=1e-6) is None  # costs 5e-6: nothing to say


@pytest.mark.parametrize("name, case", [("altair", ALTAIR1), ("darex5", DAREX5)])
def test_utility_ls_on_noise_free_data_with_a_singular_S_reports_no_invalid_cost(name, case):
    r = ioc.fit(data(case, "all", duration=4.0), "utility-ls")
    assert np.linalg.eigvalsh(np.asarray(case["Q"], float)).min() == 0  # the published S is singular
    assert r.success and not r.warnings
    np.testing.assert_allclose(r.S, case["Q"], atol=1e-9)


def test_trajectory_refuses_the_published_lmi_it_does_not_impose():
    ds = data(CAREX1, "none", duration=4.0)
    with pytest.raises(ioc.InputError, match="priess-relaxed") as exc:
        ioc.fit(ds, "trajectory", normalize="priess")
    assert exc.value.exit_code == 2


# ---- DAREX #5 under noise: a zero gain entry's condition is its noise alone -------------------------

def _white(ds, level, rng):
    """``ds`` with white noise of ``level`` times each channel's RMS on the states, inputs and utility."""
    def noisy(Y):
        return Y + level * np.sqrt(np.mean(Y ** 2, axis=0)) * rng.standard_normal(Y.shape)
    return ioc.Dataset(tuple(ioc.Trajectory(tr.t, noisy(tr.X), noisy(tr.U), tr.V, noisy(tr.xi[:, None])[:, 0],
                                            name=tr.name) for tr in ds), dt=ds.dt)


@pytest.mark.parametrize("method", ["sdp", "trajectory"])
def test_darex5_with_utility_everywhere_is_answered_under_noise(method):
    # K = [0, k]: the gain condition's row of the zero entry holds only the estimate's noise. Equilibrated up
    # to unit size it outweighed the utility and 9 of 20 noisy draws were refused as "not identifiable",
    # though the utility on every sample fixes the cost.
    A, B, Q, R, dt = arrays(DAREX5)
    clean = data(DAREX5, "all")
    rng = np.random.default_rng()
    for _ in range(4):
        r = ioc.fit(_white(clean, 0.01, rng), method, system=ioc.LinearSystem(A, B, dt))
        assert np.linalg.norm(r.S - Q) / np.linalg.norm(Q) < 0.1  # the ~1 % noise's answer, not a refusal
        assert np.linalg.norm(r.R - R) / np.linalg.norm(R) < 0.1
