"""sdp with a cross term (``cross=True``; issue 33, docs/design.md §3.7).

Oracles: python-control's ``lqr(A, B, Q, R, N)`` / ``dlqr`` for the expert's gain, and the
minimal-||N|| LMI (the rule of DyadControlSystems' ``inverse_lqr``) written here on its own in
CVXPY, in the Riccati form rather than the method's closed-loop Lyapunov form.
"""

import warnings

import cvxpy as cp
import numpy as np
import pytest
from conftest import assert_cross_recovered, cross_oracle, quiet_fit

import ioc
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset, zero_order_hold
from ioc.equations.identifiability import undetermined_with_cross

_PROBE = SinusoidProbe(frequencies=(0.7, 1.9, 4.3, 8.9), amplitudes=(1.0, 0.8, 0.5, 0.3), seed=1)
_N = np.array([[0.5], [-0.3], [0.4]])




@pytest.fixture(scope="module", params=[False, True], ids=["continuous", "digital"])
def cross_expert(request):
    sc = get_scenario("f16-nondiagonal")
    h = 0.05 if request.param else 0.01
    system = zero_order_hold(sc.system, 0.05) if request.param else sc.system
    specs = (TrajectorySpec((1.0, -0.5, 0.8), 4.0, h, name="expert"),
             TrajectorySpec((-0.4, 0.6, -0.3), 4.0, h, _PROBE, name="exploratory"))
    return system, sc.cost, simulate_dataset(system, sc.cost, specs, N=_N)


def test_sdp_recovers_a_cross_term_expert_to_rounding(cross_expert):
    system, cost, ds = cross_expert
    r = quiet_fit(ds, "sdp", system, cross=True)
    assert_cross_recovered(r, system, cost, _N)
    assert r.diagnostics["undetermined"] == 0


def _lmi_minimal_N(A, B, K, discrete):
    """min ||N|| over the costs with [[Q, N], [N', R]] ⪰ 0 and trace(R) = 1 that make K optimal (Riccati form)."""
    n, m = B.shape
    P, Q, R = (cp.Variable((k, k), symmetric=True) for k in (n, n, m))
    N = cp.Variable((n, m))
    if discrete:  # (R + B'PB) K = B'PA + N',  P = A'PA - K'(R + B'PB)K + Q
        cons = [(R + B.T @ P @ B) @ K == B.T @ P @ A + N.T, A.T @ P @ A - P - K.T @ (R + B.T @ P @ B) @ K + Q == 0]
    else:  # R K = B'P + N',  A'P + PA - K'RK + Q = 0
        cons = [R @ K == B.T @ P + N.T, A.T @ P + P @ A - K.T @ R @ K + Q == 0]
    cons += [cp.bmat([[Q, N], [N.T, R]]) >> 0, P >> 0, cp.trace(R) == 1]
    prob = cp.Problem(cp.Minimize(cp.norm(N, "fro")), cons)
    # the least norm is flat along the sphere ||N|| = const (N's error is the square root of the gap): a tight
    # solve, whose last digits Clarabel may call reduced accuracy
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status in ("optimal", "optimal_inaccurate")
    W = np.block([[Q.value, N.value], [N.value.T, R.value]])
    assert np.linalg.eigvalsh(W).min() >= -1e-9 * np.linalg.norm(W)
    return N.value, prob.value


@pytest.mark.parametrize("discrete", [False, True], ids=["continuous", "digital"])
def test_minimal_member_agrees_with_an_independent_lmi(discrete):
    """A lightly damped gain that no cost without N gives: the least-||N|| member is unique in N."""
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    K = np.array([[1.0, 0.2]])  # |1 + K(jωI - A)⁻¹B| < 1 near ω = 1: not optimal for any (S, R) alone
    system = ioc.LinearSystem(A, B)
    if discrete:
        system = zero_order_hold(system, 0.1)
        K = np.array([[0.8, 0.3]])
        assert np.abs(np.linalg.eigvals(system.A - system.B @ K)).max() < 1
    N_lmi, norm_lmi = _lmi_minimal_N(system.A, system.B, K, discrete)
    assert norm_lmi > 1e-3  # a cross term is needed: the comparison is not at N = 0
    r = quiet_fit(None, "sdp", system, gain=K, cross="minimal")
    assert np.isclose(np.trace(r.R), 1.0, rtol=1e-10)
    assert np.linalg.norm(r.N - N_lmi) <= 1e-6 * np.linalg.norm(N_lmi)
    assert np.linalg.norm(r.N) <= norm_lmi * (1 + 1e-8)  # and no larger than the LMI's least norm
    assert ioc.gain_error(cross_oracle(system, r.S, r.R, r.N), K) <= 1e-8
    W = np.block([[r.S, r.N], [r.N.T, r.R]])
    assert np.linalg.eigvalsh(W).min() >= -1e-6 * np.linalg.norm(W)
    assert any("family" in w for w in r.warnings)


def test_the_gain_alone_leaves_the_stated_family_open():
    """With N free any stabilising gain is optimal for some cost: the refusal counts those directions."""
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    system = ioc.LinearSystem(A, B)
    with pytest.raises(ioc.NotIdentifiableError) as info:
        quiet_fit(None, "sdp", system, gain=np.array([[1.0, 0.2]]), cross=True)
    assert info.value.dimension == undetermined_with_cross(2, 1)
    # a rule picks one member, which gives the gain
    r = quiet_fit(None, "sdp", system, gain=np.array([[1.0, 0.2]]), cross=True, normalize="trace")
    assert ioc.gain_error(ioc.lqr(system, r.S, r.R, N=r.N)[0], np.array([[1.0, 0.2]])) <= 1e-8


def test_an_unstable_gain_with_cross_is_an_input_error():
    A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    with pytest.raises(ioc.InputError, match="stabil"):
        quiet_fit(None, "sdp", ioc.LinearSystem(A, B), gain=np.array([[-1.0, 0.2]]), cross="minimal")


def test_noisy_cross_fit_stays_in_the_cone_and_near_the_truth():
    sc = get_scenario("f16-nondiagonal")
    specs = (TrajectorySpec((1.0, -0.5, 0.8), 4.0, 0.01, name="expert"),
             TrajectorySpec((-0.4, 0.6, -0.3), 4.0, 0.01, _PROBE, name="exploratory"))
    ds = simulate_dataset(sc.system, sc.cost, specs, N=_N, noise=0.01, seed=3)
    W_true = np.block([[sc.cost.S, _N], [_N.T, sc.cost.R]])
    for mode in ("auto", "residual"):  # residual: the cone program of the weighted residuals, as asked
        r = quiet_fit(ds, "sdp", sc.system, cross=True, mode=mode)
        if mode == "residual":
            assert r.diagnostics["mode"] == "residual"
        W = np.block([[r.S, r.N], [r.N.T, r.R]])
        assert np.linalg.eigvalsh(W).min() >= -1e-6 * np.linalg.norm(W)
        # 1 % noise on the samples: the cost within a few times that (0.8-0.9 % measured over three draws)
        assert np.linalg.norm(W - W_true) <= 0.05 * np.linalg.norm(W_true)
