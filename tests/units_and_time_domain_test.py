"""Data in extreme units, and a discrete-time system given to continuous-time samples (docs/design.md §6).

The data come from python-control (``lqr`` for the expert, ``forced_response`` for the loop under a
probe of sines), not from ioc's simulator. With ``x → a x``, ``u → a u`` and ``ξ → b ξ`` the expert's
gain is unchanged and its cost becomes ``(b / a²) (S, R)``: that is the truth each scaled fit must return.
"""

import control
import numpy as np
import pytest

import ioc


@pytest.fixture(scope="module")
def loop():
    """F-16 expert samples from python-control: (A, B, S, R, trajectories as (t, X, U, V, ξ))."""
    sc = ioc.get_scenario("f16-nondiagonal")
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    K, _, _ = control.lqr(A, B, S, R)
    closed = control.ss(A - B @ K, B, np.vstack([np.eye(3), -K]), np.vstack([np.zeros((3, 1)), np.eye(1)]))
    t = np.arange(0.0, 10.0, 0.005)
    rng = np.random.default_rng(7)
    runs = []
    for _ in range(3):
        freqs, phases = rng.uniform(0.3, 4.0, 4), rng.uniform(0, 2 * np.pi, 4)
        V = np.sin(np.outer(t, freqs) + phases).sum(axis=1, keepdims=True)
        out = control.forced_response(closed, t, V.T, X0=rng.normal(size=3)).outputs.T
        X, U = out[:, :3], out[:, 3:]
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        runs.append((t, X, U, V, xi))
    return A, B, S, R, K, runs


@pytest.mark.parametrize("a, b", [(1e200, 1e200), (1e-200, 1e-200), (1e150, 1.0), (1e100, 1e-100)])
@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_extreme_units_give_the_scaled_cost(loop, a, b, method):
    A, B, S, R, K, runs = loop
    data = ioc.Dataset([ioc.Trajectory(t, a * X, a * U, V=a * V, xi=b * xi) for t, X, U, V, xi in runs])
    r = ioc.fit(data, method, (A, B) if method == "sdp" else None)
    factor = b / a / a
    assert r.success
    np.testing.assert_allclose(r.S / factor, S, rtol=1e-6)
    np.testing.assert_allclose(r.R / factor, R, rtol=1e-6)
    np.testing.assert_allclose(control.lqr(A, B, r.S / factor, r.R / factor)[0], K, rtol=1e-6)


def test_a_continuous_system_marked_discrete_is_named(loop):
    A, B, S, R, K, runs = loop
    data = ioc.Dataset([ioc.Trajectory(*run) for run in runs])
    with pytest.raises(ioc.InputError) as info:
        ioc.fit(data, "sdp", ioc.LinearSystem(A, B, 0.005))
    assert "continuous-time" in str(info.value) and "dt=0.005" in str(info.value)


@pytest.mark.parametrize("dt", [0.02, 0.1])
def test_digital_samples_without_dt_take_the_discrete_system(loop, dt):
    """The legitimate reading: samples of a digital expert, given with its discrete (A, B) and no dt."""
    A, B, S, R, _, _ = loop
    plant = control.c2d(control.ss(A, B, np.eye(3), 0), dt)
    Kd, _, _ = control.dlqr(plant.A, plant.B, S, R)
    loop_d = control.ss(plant.A - plant.B @ Kd, plant.B, np.vstack([np.eye(3), -Kd]),
                        np.vstack([np.zeros((3, 1)), np.eye(1)]), dt)
    rng = np.random.default_rng(11)
    trajs = []
    for _ in range(3):
        t = np.arange(300) * dt
        V = rng.normal(size=(300, 1))
        out = control.forced_response(loop_d, t, V.T, X0=rng.normal(size=3)).outputs.T
        X, U = out[:, :3], out[:, 3:]
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(ioc.Trajectory(t, X, U, V=V, xi=xi))
    r = ioc.fit(ioc.Dataset(trajs), "sdp", ioc.LinearSystem(plant.A, plant.B, dt))
    assert r.success and r.dt == dt
    np.testing.assert_allclose(r.S, S, rtol=1e-6)
