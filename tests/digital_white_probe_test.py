"""A digital expert probed by white noise: its states are rough, not noisy (docs/design.md §4.5).

The design of discrete-time identification: ``control.dlqr`` on the zero-order-hold plant, the loop
driven by a white Gaussian probe, simulated by python-control's ``forced_response``. The states are
then an AR process and read as coloured noise to the divided differences; the one-step regression
``x⁺ = A x + B u`` leaves nothing of them, and caps that reading (``noise.COLOURED_BOUND``).
"""

import control
import numpy as np
import pytest

import ioc
from ioc.statistics.noise import estimate_noise, model_bounds


def _digital_white(name, dt, seed, level=0.0, phi=0.0, count=3, k=300, proportional=False):
    sc = ioc.get_scenario(name)
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    n, m = B.shape
    plant = control.c2d(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt)
    K, _, _ = control.dlqr(plant.A, plant.B, S, R)
    loop = control.ss(plant.A - plant.B @ K, plant.B, np.vstack([np.eye(n), -K]),
                      np.vstack([np.zeros((n, m)), np.eye(m)]), dt)
    rng = np.random.default_rng(seed)
    trajs, truth = [], []
    for _ in range(count):
        t = np.arange(k) * dt
        V = rng.standard_normal((k, m))
        out = control.forced_response(loop, t, V.T, X0=rng.standard_normal(n)).outputs.T
        X, U = out[:, :n], out[:, n:]
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        sx = level * np.sqrt(np.mean(X ** 2, axis=0))
        e = rng.standard_normal(X.shape)
        for j in range(1, k):  # AR(1) of stationary variance one (white at phi = 0)
            e[j] = phi * e[j - 1] + np.sqrt(1 - phi ** 2) * e[j]
        if proportional:  # a sensor's error proportional to its reading: of RMS sx, largest where the state is
            e = e * X / np.sqrt(np.mean(X ** 2, axis=0))
        trajs.append(ioc.Trajectory(t, X + e * sx, U, V=V, xi=xi))
        truth.append(sx)
    return ioc.Dataset(trajs, dt=dt), ioc.LinearSystem(plant.A, plant.B, dt), S, K, np.array(truth)


@pytest.mark.parametrize("name, dt", [("f16-nondiagonal", 0.02), ("f16-nondiagonal", 0.1), ("two-mass-mimo", 0.05)])
@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_noise_free_white_probed_digital_expert_certifies(name, dt, method):
    for seed in (1, 2):
        data, system, S, K, _ = _digital_white(name, dt, seed)
        r = ioc.fit(data, method, system if method == "sdp" else None)
        assert r.success, r.message
        np.testing.assert_allclose(r.S, S, rtol=1e-6, atol=1e-9 * np.abs(S).max())
        Kr, _, _ = control.dlqr(system.A, system.B, r.S, r.R)
        np.testing.assert_allclose(Kr, K, rtol=1e-6, atol=1e-9)


def test_white_state_noise_of_a_white_probed_loop_is_read_at_its_level():
    """White state noise at 1 % on three plants' loops: read within ±30 % (it was up to 100× high)."""
    for name, dt in (("f16-nondiagonal", 0.05), ("f16-nondiagonal", 0.01), ("two-mass-mimo", 0.05)):
        ratios = []
        for seed in range(3):
            data, *_, truth = _digital_white(name, dt, seed, level=0.01, count=3, k=400)
            ratios.append(estimate_noise(data).x / truth)
        ratios = np.concatenate(ratios).ravel()
        assert np.mean(np.abs(ratios - 1) < 0.3) >= 0.9, (name, ratios)


def test_proportional_state_noise_of_a_white_probed_loop_is_read_at_its_level():
    """State noise proportional to the reading (1 % RMS) is white too, its level varying along the record: the
    residuals' lag-1 test reads it against the products' own spread, so no state is read at more than twice its
    level (it was up to 14× high: a constant level's spread, 1.6-4 times too narrow, took it for coloured, and
    nothing capped the divided differences' reading of the probe-driven state). The level itself, read from
    400 samples whose noise sits where the state is large, scatters more than white noise's."""
    for name, dt in (("f16-nondiagonal", 0.05), ("f16-nondiagonal", 0.01), ("two-mass-mimo", 0.05)):
        ratios = []
        for seed in range(3):
            data, *_, truth = _digital_white(name, dt, seed, level=0.01, count=3, k=400, proportional=True)
            ratios.append(estimate_noise(data).x / truth)
        ratios = np.concatenate(ratios).ravel()
        assert np.all(ratios < 2.0) and abs(np.median(ratios) - 1) < 0.2, (name, ratios)


def test_coloured_state_noise_is_not_read_as_white():
    """AR(1) state noise at φ = 0.9 is never taken for white by the residuals' lag-1 test, so its level is
    not capped at a white reading (which would be about √(1 - φ) of it)."""
    for name, dt in (("f16-nondiagonal", 0.05), ("two-mass-mimo", 0.05)):
        for seed in range(3):
            data, system, *_ = _digital_white(name, dt, seed, level=0.01, phi=0.9, count=3, k=400)
            _, _, _, white = model_bounds(data)
            assert np.all(np.isinf(white)), (name, seed, white)


def _measured_feedback(dt, seed, probe, level=0.01, k=400, count=3):
    """A digital expert that feeds back its measured states, ``u = -K (x + e) + v``: the recorded
    ``x + e`` and ``u`` satisfy the policy exactly, the dynamics only up to the noise."""
    sc = ioc.get_scenario("f16-nondiagonal")
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    n, m = B.shape
    plant = control.c2d(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt)
    K, _, _ = control.dlqr(plant.A, plant.B, S, R)
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    trajs = []
    for _ in range(count):
        if probe == "white":
            V = rng.standard_normal((k, m))
        else:
            V = np.sin(t[:, None] * rng.uniform(0.3, 3.0, 4) + rng.uniform(0, 2 * np.pi, 4)).sum(axis=1, keepdims=True)
        x, Xt = rng.standard_normal(n), np.zeros((k, n))
        for j in range(k):  # the noise-free loop, for the noise's scale
            Xt[j] = x
            x = plant.A @ x + plant.B @ (-K @ x + V[j])
        E = level * np.sqrt(np.mean(Xt ** 2, axis=0)) * rng.standard_normal((k, n))
        X, U, x = np.zeros((k, n)), np.zeros((k, m)), Xt[0].copy()
        for j in range(k):
            X[j] = x + E[j]
            U[j] = -K @ X[j] + V[j]
            x = plant.A @ x + plant.B @ U[j]
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(ioc.Trajectory(t, X, U, V=V, xi=xi))
    return ioc.Dataset(trajs, dt=dt), ioc.LinearSystem(plant.A, plant.B, dt), S


@pytest.mark.parametrize("probe", ["white", "sines"])
@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_an_expert_feeding_back_measured_states_is_not_flagged(probe, method):
    """Its state noise is invisible to the policy and utility relations; the noise estimate must still see it."""
    for seed in (0, 1):
        data, system, S = _measured_feedback(0.05, seed, probe)
        r = ioc.fit(data, method, system if method == "sdp" else None, seed=seed)
        assert r.success and all(c.get("passed", True) for c in r.certificate.checks.values()), r.message
        assert np.linalg.norm(r.S - S) / np.linalg.norm(S) < 3 * max(r.certificate.precision["S"], 0.01)
