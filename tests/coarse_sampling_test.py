"""Noise-free data sampled coarsely (10-20 samples/s, a few seconds) are answered, or refused with the cause named.

Issue 28 (items 1, 5): the divided differences read a coarsely sampled signal as state noise, and the
default window of ten samples left a short record fewer windows than unknowns. Data here come from
python-control (``forced_response``, ``c2d``/``dlqr``) and scipy (``solve_ivp``), not ioc's simulator.
"""

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ioc
from ioc.statistics.noise import estimate_noise


def _plant(rng, n, m):
    """A random plant and a random diagonal-dominant cost (S ≻ 0, R ≻ 0)."""
    A = rng.normal(size=(n, n)) / np.sqrt(n)
    B = rng.normal(size=(n, m))
    G = rng.normal(size=(n, n))
    S = G @ G.T / n + 0.5 * np.eye(n)
    H = rng.normal(size=(m, m))
    R = H @ H.T / m + 0.5 * np.eye(m)
    return A, B, S, R


def _expert(seed, n, m):
    """``(rng, A, B, S, R, K)``: a random plant, its cost and python-control's LQR gain."""
    rng = np.random.default_rng(seed)
    A, B, S, R = _plant(rng, n, m)
    return rng, A, B, S, R, np.asarray(control.lqr(A, B, S, R)[0])


def _sines(rng, m, top=1.5, count=4):
    """A smooth probe: ``count`` sines below ``top`` Hz per input (well under the Nyquist frequency at 10 samples/s)."""
    f = rng.uniform(0.2, top, size=(count, m)) * 2 * np.pi
    ph = rng.uniform(0, 2 * np.pi, size=(count, m))
    return lambda t: np.sin(np.asarray(t, float)[..., None, None] * f + ph).sum(-2)


def _ivp_data(rng, A, B, S, R, K, dt, T, ntraj):
    """Closed-loop samples ``u = -K x + v`` integrated by scipy's DOP853, the utility exact at each sample."""
    n, m = B.shape
    t = np.arange(0.0, T + dt / 2, dt)
    trajs = []
    for j in range(ntraj):
        v = _sines(rng, m)
        sol = solve_ivp(lambda tt, x, v=v: (A - B @ K) @ x + B @ v(tt), (0.0, t[-1]), rng.normal(size=n), t_eval=t,
                        method="DOP853", rtol=1e-12, atol=1e-12)
        X = sol.y.T
        V = v(t).reshape(-1, m)
        U = -X @ K.T + V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(ioc.Trajectory(t, X, U, V, xi, name=f"t{j}"))
    return ioc.Dataset(trajs)


def _forced_data(rng, A, B, S, R, K, dt, T, ntraj):
    """The same from python-control's ``forced_response`` of the closed loop (the probe as its input)."""
    n, m = B.shape
    t = np.arange(0.0, T + dt / 2, dt)
    loop = control.ss(A - B @ K, B, np.eye(n), 0)
    trajs = []
    for j in range(ntraj):
        V = _sines(rng, m)(t).reshape(-1, m)
        X = np.asarray(control.forced_response(loop, t, V.T, X0=rng.normal(size=n)).states).T
        U = -X @ K.T + V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(ioc.Trajectory(t, X, U, V, xi, name=f"t{j}"))
    return ioc.Dataset(trajs)


@pytest.mark.parametrize("seed", range(3))
def test_real_state_noise_at_coarse_sampling_is_not_capped_away(seed):
    # real state noise at 10 samples/s is read at its level or above, not below it
    rng, A, B, S, R, K = _expert(200 + seed, 4, 2)
    clean = _ivp_data(rng, A, B, S, R, K, 0.1, 30.0, 2)
    level = 0.01
    noisy = ioc.Dataset([ioc.Trajectory(tr.t, tr.X + level * rng.normal(size=tr.X.shape) * tr.X.std(axis=0),
                                        tr.U, tr.V, tr.xi, name=tr.name) for tr in clean])
    floor = estimate_noise(noisy).relative(noisy)["x"]
    truth = level * np.median([np.median(tr.X.std(axis=0) / np.sqrt(np.mean(tr.X ** 2, axis=0))) for tr in clean])
    assert floor > 0.5 * truth


@pytest.mark.parametrize("seed", range(3))
def test_utility_ls_answers_coarse_noise_free_data_and_its_cost_reproduces_the_gain(seed):
    rng, A, B, S, R, K = _expert(300 + seed, 5, 3)
    data = _ivp_data(rng, A, B, S, R, K, 0.1, 4.0, 2)
    res = ioc.fit(data, "utility-ls", (A, B))
    assert res.success
    K_ans = np.asarray(control.lqr(A, B, res.S, res.R)[0])
    assert np.linalg.norm(K_ans - K) < 1e-6 * np.linalg.norm(K)


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("method", ["oneshot", "hippocampal"])
def test_a_short_discrete_time_record_is_answered(seed, method):
    # 80 steps of one probed trajectory: ten-step windows gave 8 rows for the 28 unknowns (n = 6, m = 1)
    rng = np.random.default_rng(400 + seed)
    A, B, S, R = _plant(rng, 6, 1)
    dt = 0.05
    sysd = control.c2d(control.ss(A, B, np.eye(6), 0), dt, method="zoh")
    Ad, Bd = np.asarray(sysd.A), np.asarray(sysd.B)
    K = np.asarray(control.dlqr(Ad, Bd, S, R)[0])
    k = 81
    V = _sines(rng, 1, top=4.0, count=8)(np.arange(k) * dt).reshape(k, 1)
    X, U = np.empty((k, 6)), np.empty((k, 1))
    x = rng.normal(size=6)
    for i in range(k):  # the discrete loop is the system: no integration error to speak of
        X[i], U[i] = x, -K @ x + V[i]
        x = Ad @ x + Bd @ U[i]
    xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
    data = ioc.Dataset([ioc.Trajectory(np.arange(k) * dt, X, U, V, xi)], dt=dt)
    res = ioc.fit(data, method, (Ad, Bd, dt))
    assert res.success
    assert ioc.identifiability_report(data).regressors["policy-iteration"].ok  # the report reads them as the fit
    K_ans = np.asarray(control.dlqr(Ad, Bd, res.S, res.R)[0])
    assert np.linalg.norm(K_ans - K) < 1e-6 * np.linalg.norm(K)


def test_a_record_too_short_for_its_unknowns_is_refused_as_short():
    # 2 s at 10 samples/s: even two-interval windows leave 10 rows for the 27 unknowns of n = 6, m = 1
    rng, A, B, S, R, K = _expert(7, 6, 1)
    data = _forced_data(rng, A, B, S, R, K, 0.1, 2.0, 1)
    with pytest.raises(ioc.NotPersistentlyExcitingError) as info:
        ioc.fit(data, "oneshot")
    assert info.value.rank < info.value.needed
    assert "sample faster" in str(info.value)
