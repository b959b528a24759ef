"""A probe's sines are no noise: the strided differences of a periodic signal level off too (issue 28, item 1).

A signal's divided differences grow as ``stride^d`` and level off where the stride nears half its period; the
noise estimate took such a levelled reading for coloured noise (sines at 0.2-5 Hz sampled at 100 Hz read at a
quarter of the states' RMS, noise-free) and every method then refused exactly identifiable data. The data here
are made by scipy's integrator, not by ioc's simulator.
"""

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ioc
from ioc.statistics.noise import estimate_noise


def _sine_probed(seed, dt=0.01, duration=15.0, n=3):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)  # stable
    B = rng.standard_normal((n, 1))
    L = rng.standard_normal((n, n))
    S, R = L @ L.T + 0.1 * np.eye(n), np.array([[rng.uniform(0.5, 2.0)]])
    K = np.asarray(control.lqr(A, B, S, R)[0])
    f = rng.uniform(0.2, 5.0, 6) * 2 * np.pi
    ph, a = rng.uniform(0, 2 * np.pi, 6), rng.uniform(0.3, 1.0, 6)

    def v(t):
        return (a * np.sin(np.multiply.outer(t, f) + ph)).sum(-1)

    t = np.arange(0.0, duration + dt / 2, dt)
    trajs = []
    for j in range(2):
        sol = solve_ivp(lambda tt, x: (A - B @ K) @ x + B[:, 0] * v(tt), (0, duration), rng.standard_normal(n),
                        method="LSODA", t_eval=t, rtol=1e-10, atol=1e-12)
        X = sol.y.T
        V = v(t)[:, None]
        U = -X @ K.T + V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        trajs.append(ioc.Trajectory(t, X, U, V, xi, name=f"t{j}"))
    return ioc.Dataset(tuple(trajs)), S, R


@pytest.mark.parametrize("seed", [1037050048, 3, 11])
def test_a_noise_free_sine_probed_record_reads_no_noise_and_is_fitted(seed):
    ds, S, R = _sine_probed(seed)
    est = estimate_noise(ds)
    rms = np.array([np.sqrt(np.mean(tr.X ** 2, axis=0)) for tr in ds])
    assert np.all(est.x <= 1e-4 * rms)  # integration error, not a quarter of the signal
    r = ioc.fit(ds, "utility-ls")
    assert r.success and np.linalg.norm(r.S - S) <= 1e-6 * np.linalg.norm(S)


def test_white_noise_on_a_sine_probed_record_is_read_at_its_level():
    ds, _, _ = _sine_probed(3)
    rng = np.random.default_rng(0)
    noisy = []
    levels = []
    for tr in ds:
        sd = 0.01 * np.sqrt(np.mean(tr.X ** 2, axis=0))
        levels.append(sd)
        noisy.append(ioc.Trajectory(tr.t, tr.X + sd * rng.standard_normal(tr.X.shape), tr.U, tr.V, tr.xi))
    est = estimate_noise(ioc.Dataset(tuple(noisy)))
    assert np.all(np.abs(est.x / np.array(levels) - 1) < 0.3)
