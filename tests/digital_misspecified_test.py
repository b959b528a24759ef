"""A digital expert that is not optimal, given its true discrete-time system: flagged, or its precision covers it.

A gain 30 % off an LQR gain is optimal for another cost, so the implied gain meets it; only the utility can
tell the two costs apart. The utility figure ``cθ - θ_free`` contrasts the answer with the utility rows' own
least squares, and its deleted-group spread moves with the answer: where the expert is misspecified sdp's
answer moved across groups 50-140 times the free regression's spread, and the test passed answers 46-130 %
off at a stated 5-9 %. Tested against the free regression's own spread too (a Hausman contrast,
docs/design.md §4.5), such an expert is flagged, and a correct digital expert is still certified.
"""

import control
import numpy as np
import pytest
from conftest import noisy_trajectory
from scipy.signal import dlsim
from system_instruments_test import _plant

import ioc

#: (scenario, sampling interval, generator): the closed loop by python-control's ``forced_response`` or scipy's
#: ``dlsim``, each with a white probe (the white-probed loops were the ones certified wrong).
CASES = (("f16-nondiagonal", 0.01, "python-control"), ("two-mass-mimo", 0.01, "dlsim"))


def _loop(name, dt, generator, gain, seed, level=0.002, count=2, k=1000):
    """A probed digital expert ``u = -gain·K x + v`` (``K`` the LQR gain of the zero-order-hold plant), noisy."""
    Ad, Bd, S, R, K = _plant(name, dt)
    n, m = Bd.shape
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    Kx = gain * K
    trajs = []
    for _ in range(count):
        x0, V = rng.standard_normal(n), rng.standard_normal((k, m))
        if generator == "python-control":
            loop = control.ss(Ad - Bd @ Kx, Bd, np.eye(n), np.zeros((n, m)), dt)
            X = control.forced_response(loop, t, V.T, X0=x0).states.T
        else:
            _, _, X = dlsim((Ad - Bd @ Kx, Bd, np.eye(n), np.zeros((n, m)), dt), V, t, x0)
        U = -X @ Kx.T + V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(noisy_trajectory(t, X, U, V, xi, level, rng)[0])
    return ioc.Dataset(trajs, dt=dt), ioc.LinearSystem(Ad, Bd, dt), S


def _error(result, S):
    return float(np.linalg.norm(result.S - S) / np.linalg.norm(S))


@pytest.mark.parametrize("name,dt,generator", CASES)
@pytest.mark.parametrize("seed", (2, 3))
def test_a_gain_30_percent_off_is_flagged_or_covered(name, dt, generator, seed):
    ds, system, S = _loop(name, dt, generator, 1.3, seed)
    try:
        r = ioc.fit(ds, "sdp", system)
    except ioc.IOCError:
        return  # refused: no answer, nothing certified
    err, prec = _error(r, S), r.certificate.precision["S"]
    assert not r.success or err <= 3 * prec, (err, prec, r.certificate.checks)


@pytest.mark.parametrize("name,dt,generator", CASES)
def test_a_correct_digital_expert_is_certified(name, dt, generator):
    ds, system, S = _loop(name, dt, generator, 1.0, 2)
    r = ioc.fit(ds, "sdp", system)
    assert r.success, r.warnings
    assert _error(r, S) <= 3 * r.certificate.precision["S"]


@pytest.mark.parametrize("seed", (0, 1))
def test_a_noise_free_sine_probed_expert_30_percent_off_is_flagged_or_covered(seed):
    # comparisons/digital_misspecified.py's own recursion, a sine probe and no noise: there the given true system
    # equals the data's own estimate to rounding, which must not turn the utility's free-spread test off
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
    import digital_misspecified as dm

    ds, system, p = dm.dataset("random", seed, "sines", "nonoptimal", 0.0)
    try:
        r = ioc.fit(ds, "sdp", system)
    except ioc.IOCError:
        return  # refused: no answer, nothing certified
    err, prec = _error(r, p.S), r.certificate.precision["S"]
    assert not r.success or err <= 3 * prec, (err, prec)
