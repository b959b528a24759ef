"""Experts around an operating point and costs with a cross term (issue 33, DESIGN §8).

The oracles are python-control's ``lqr(A, B, Q, R, N)`` / ``dlqr`` for the cross term and the
closed loop shifted by the operating point; one dataset is simulated independently with
``control.forced_response``.
"""

import warnings

import control
import numpy as np
import pytest

import ioc
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset, zero_order_hold

_PROBE = SinusoidProbe(frequencies=(0.7, 1.9, 4.3, 8.9), amplitudes=(1.0, 0.8, 0.5, 0.3), seed=1)
_SPECS = (TrajectorySpec((1.0, -0.5, 0.8), 6.0, 0.01, name="expert"),
          TrajectorySpec((-0.4, 0.6, -0.3), 6.0, 0.01, _PROBE, name="exploratory"))
_N = np.array([[0.5], [-0.3], [0.4]])


def _plant(digital):
    system = get_scenario("f16-nondiagonal").system
    return zero_order_hold(system, 0.05) if digital else system


def _specs(digital):
    if not digital:
        return _SPECS
    return tuple(TrajectorySpec(s.x0, 6.0, 0.05, s.probe, s.name) for s in _SPECS)


def _cost():
    return get_scenario("f16-nondiagonal").cost


def _quiet_fit(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(*args, **kwargs)


def _oracle(system, S, R, N):
    """python-control's gain of the cost with the cross term."""
    if system.dt is None:
        return control.lqr(system.A, system.B, S, R, N)[0]
    return control.dlqr(system.A, system.B, S, R, N)[0]


# --- the forward oracle ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("digital", [False, True])
def test_lqr_takes_a_cross_weight_as_python_control_does(digital):
    system, cost = _plant(digital), _cost()
    K, P = ioc.lqr(system, cost.S, cost.R, N=_N)
    assert np.allclose(K, _oracle(system, cost.S, cost.R, _N), rtol=1e-10, atol=1e-12)
    A, B = system.A, system.B
    if not digital:  # K = R⁻¹(B'P + N')
        assert np.allclose(cost.R @ K, B.T @ P + _N.T, atol=1e-10)
    else:
        assert np.allclose((cost.R + B.T @ P @ B) @ K, B.T @ P @ A + _N.T, atol=1e-10)


# --- cross terms ----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=[False, True], ids=["continuous", "digital"])
def cross_data(request):
    digital = request.param
    system = _plant(digital)
    return system, simulate_dataset(system, _cost(), _specs(digital), N=_N)


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])
def test_a_cross_term_expert_is_recovered_with_cross(cross_data, method):
    system, ds = cross_data
    cost = _cost()
    r = _quiet_fit(ds, method, cross=True)
    assert r.status == "certified"
    scale = np.linalg.norm(np.block([[cost.S, _N], [_N.T, cost.R]]))
    for got, want in ((r.S, cost.S), (r.R, cost.R), (r.N, _N)):
        assert np.linalg.norm(got - want) <= 1e-8 * scale
    assert ioc.gain_error(r.K, _oracle(system, cost.S, cost.R, _N)) <= 1e-8
    W = np.block([[r.S, r.N], [r.N.T, r.R]])
    assert np.linalg.eigvalsh(W).min() >= -1e-10 * np.linalg.norm(W)
    d = r.to_dict()
    assert np.allclose(d["N"], r.N) and d["x_ref"] is None and d["u_ref"] is None


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])
def test_without_cross_the_fit_is_flagged_and_says_a_cross_term_explains_it(cross_data, method):
    _, ds = cross_data
    r = _quiet_fit(ds, method)
    assert r.status == "not-certified" and r.N is None and r.to_dict()["N"] is None
    assert any("cross" in w and "certificate" in w for w in r.warnings)


def test_a_plain_expert_gives_no_cross_hint_and_a_near_zero_N():
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS)
    r = _quiet_fit(ds, "utility-ls", cross=True)
    assert r.status == "certified"
    assert np.linalg.norm(r.N) <= 1e-8 * np.linalg.norm(sc.cost.S)
    plain = _quiet_fit(ds, "utility-ls")
    assert not any("cross=True" in w for w in plain.warnings)


def test_the_least_norm_member_gives_the_expert_gain_and_no_larger_N():
    """Without utility the family is open; ``cross='minimal'`` returns the member of least ||N||."""
    sc = get_scenario("f16-nondiagonal")
    ds = simulate_dataset(sc.system, sc.cost, _SPECS, utility="none", N=_N)
    r = _quiet_fit(ds, "oneshot", cross="minimal")
    K_true = _oracle(sc.system, sc.cost.S, sc.cost.R, _N)
    assert ioc.gain_error(ioc.lqr(sc.system, r.S, r.R, N=r.N)[0], K_true) <= 1e-6
    assert np.isclose(np.trace(r.R), 1.0)
    # the truth, scaled to trace(R) = 1, is a member: the least-norm one is no larger
    assert np.linalg.norm(r.N) <= np.linalg.norm(_N) / np.trace(sc.cost.R) * (1 + 1e-6)
    with pytest.raises(ioc.NotIdentifiableError, match="cross"):
        _quiet_fit(ds, "oneshot", cross=True)


def test_forced_response_cross_expert_is_recovered():
    """Data simulated apart from ioc: python-control's closed loop under a probe, its own lqr gain."""
    sc = get_scenario("f16-nondiagonal")
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    K = control.lqr(A, B, S, R, _N)[0]
    t = np.linspace(0.0, 6.0, 601)
    parts = []
    for x0, probe in (((1.0, -0.5, 0.8), None), ((-0.4, 0.6, -0.3), _PROBE)):
        v = np.zeros((1, t.size)) if probe is None else np.asarray(probe(t, 1)).reshape(1, -1)
        resp = control.forced_response(control.ss(A - B @ K, B, np.eye(3), 0), t, v, X0=x0)
        X = resp.states.T
        U = -X @ K.T + v.T
        xi = np.einsum("ki,ij,kj->k", X, S, X) + 2 * np.einsum("ki,ij,kj->k", X, _N, U) + R[0, 0] * U[:, 0] ** 2
        parts.append(ioc.Trajectory(t, X, U, None if probe is None else v.T, xi))
    r = _quiet_fit(ioc.Dataset(parts), "utility-ls", cross=True)
    assert np.linalg.norm(r.N - _N) <= 1e-6 * np.linalg.norm(_N)
    assert np.linalg.norm(r.S - S) <= 1e-6 * np.linalg.norm(S)


def test_methods_without_cross_terms_refuse_the_option_by_name(cross_data):
    system, ds = cross_data
    with pytest.raises(ioc.InputError, match="cross.*sdp|sdp.*cross"):
        ioc.fit(ds, "sdp", system, cross=True)
