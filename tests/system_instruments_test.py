"""A given discrete-time system confirmed by the probe's instruments (docs/design.md §4.5, *system*).

The one-step least squares of ``x⁺ - x = (A - I) x + B u`` is biased by the state noise (weight
``A ≈ I`` against a parameter of the sample scale); its allowance made a correct file's precision
100-200 % on white-probed digital loops whose cost the data determine to a few per cent. The probe
is independent of the noise, so instruments built from it give a consistent estimate: a correct
file's precision comes down to what the data determine, and a file a few per cent off is flagged
or its precision covers its error.
"""

import control
import numpy as np
import pytest
from conftest import noisy_trajectory
from scipy.signal import dlsim

import ioc
from ioc.assess.instruments import STRONG, closed_loop_response, system_instruments
from ioc.assess.jackknife import influence_covariance, quadratic_test
from ioc.equations.likelihood import system_least_squares
from ioc.methods import get_method
from ioc.methods.problem import prepare

PLANTS = (("f16-nondiagonal", 0.01), ("two-mass-mimo", 0.01))


def _plant(name, dt):
    sc = ioc.get_scenario(name)
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    n, m = B.shape
    plant = control.c2d(control.ss(A, B, np.eye(n), np.zeros((n, m))), dt)
    K, _, _ = control.dlqr(plant.A, plant.B, S, R)
    return np.asarray(plant.A), np.asarray(plant.B), S, R, np.asarray(K)


def _loop(name, dt, seed, generator, level=0.01, count=2, k=600):
    """A digital LQR expert on the zero-order-hold plant, probed, 1 % white noise on states, inputs and utility.

    ``generator``: "python-control" (a white probe, the closed loop by ``forced_response``) or "own" (a
    sum of sines, the loop by scipy's ``dlsim``).
    """
    Ad, Bd, S, R, K = _plant(name, dt)
    n, m = Bd.shape
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    trajs, levels = [], {"x": [], "u": [], "xi": []}
    for _ in range(count):
        x0 = rng.standard_normal(n)
        if generator == "python-control":
            V = rng.standard_normal((k, m))
            loop = control.ss(Ad - Bd @ K, Bd, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]),
                              dt)
            out = control.forced_response(loop, t, V.T, X0=x0).outputs.T
            X, U = out[:, :n], out[:, n:]
        else:
            w = rng.uniform(0.5, 8.0, (4, m))
            V = np.sin(t[:, None, None] * w + rng.uniform(0, 2 * np.pi, (4, m))).sum(axis=1)
            _, X, _ = dlsim((Ad - Bd @ K, Bd, np.eye(n), np.zeros((n, m)), dt), V, t, x0)
            U = -X @ K.T + V
        xi = np.einsum("ki,ij,kj->k", X, S, X) + np.einsum("ki,ij,kj->k", U, R, U)
        noisy, (sx, su, sxi) = noisy_trajectory(t, X, U, V, xi, level, rng)
        trajs.append(noisy)
        levels["x"].append(sx)
        levels["u"].append(su)
        levels["xi"].append(sxi)
    noise = {key: np.array(v) for key, v in levels.items()}
    return ioc.Dataset(trajs, dt=dt), ioc.LinearSystem(Ad, Bd, dt), S, R, noise


def _wrong(system, off, seed):
    """The system with ``A - I`` and ``B`` entrywise ``off`` (relative) wrong, signs at random."""
    n = system.A.shape[0]
    rng = np.random.default_rng(1000 + seed)
    Ad = (system.A - np.eye(n)) * (1 + off * rng.choice([-1.0, 1.0], system.A.shape)) + np.eye(n)
    Bd = system.B * (1 + off * rng.choice([-1.0, 1.0], system.B.shape))
    return ioc.LinearSystem(Ad, Bd, system.dt)


def test_closed_loop_response_is_the_recursion():
    rng = np.random.default_rng(3)
    for n, m in ((2, 1), (4, 2), (6, 3)):
        F = rng.standard_normal((n, n))
        F *= 0.95 / np.max(np.abs(np.linalg.eigvals(F)))  # complex modes, stable
        G, W, x0 = rng.standard_normal((n, m)), rng.standard_normal((80, m)), rng.standard_normal(n)
        X = np.zeros((80, n))
        X[0] = x0
        for k in range(79):
            X[k + 1] = F @ X[k] + G @ W[k]
        np.testing.assert_allclose(closed_loop_response(F, G, W, x0), X, atol=1e-12 * np.abs(X).max())


@pytest.mark.parametrize("generator", ["python-control", "own"])
def test_instruments_are_consistent_where_the_one_step_least_squares_is_biased(generator):
    """At 1 % noise the one-step least squares is off by its bias; the instruments' estimate is within its
    own spread of the truth, several times closer, for any gain they are built with."""
    for name, dt in PLANTS:
        for seed in (0, 1):
            data, system, *_ = _loop(name, dt, seed, generator)
            n = system.A.shape[0]
            truth = np.vstack([(system.A - np.eye(n)).T, system.B.T])
            problem, _ = prepare(data, get_method("sdp"), {}, system, rescale=False)
            st = problem.statistics()
            iv = system_instruments(data, system, problem.gain())
            assert iv is not None
            ls_err = np.linalg.norm(system_least_squares(st.linear, n, st.m) - truth)
            iv_err = np.linalg.norm(iv.theta - truth)
            spread = np.sqrt(np.sum(np.var(iv.influences, axis=0) * len(iv.influences)))
            assert iv_err < 4 * spread, (name, seed, iv_err, spread)
            if st.window == 1:
                assert iv_err < ls_err / 2, (name, seed, iv_err, ls_err)
            # the instruments from a gain 20 % off are as valid (only their strength changes)
            iv2 = system_instruments(data, system, 0.8 * problem.gain())
            assert np.linalg.norm(iv2.theta - truth) < 4 * spread


@pytest.mark.parametrize("name, dt", PLANTS)
@pytest.mark.parametrize("generator", ["python-control", "own"])
def test_a_correct_system_gives_a_precision_near_the_bound(generator, name, dt):
    """A correct file on probed digital data: certified, its precision within a few times the Cramér–Rao bound
    with the system estimated jointly, and its error within the precision's reach."""
    for seed in (0, 1):
        data, system, S, R, noise = _loop(name, dt, seed, generator)
        r = ioc.fit(data, "sdp", system, seed=seed)
        assert r.success, (name, seed, r.message)
        bound = ioc.crlb(data, None, (S, R), noise=noise)
        crb = np.linalg.norm(bound["S_std"]) / np.linalg.norm(S)
        prec = r.certificate.precision["S"]
        err = np.linalg.norm(r.S - S) / np.linalg.norm(S)
        assert prec < 5 * crb, (name, seed, prec, crb)
        assert err < 3 * prec, (name, seed, err, prec)


@pytest.mark.parametrize("name, dt", PLANTS)
@pytest.mark.parametrize("generator", ["python-control", "own"])
def test_a_system_a_few_percent_off_is_flagged_or_covered(generator, name, dt):
    """``A - I`` and ``B`` entrywise 3 % off: the certificate fails, or the stated precision covers the error."""
    for seed in (0, 1):
        data, system, S, *_ = _loop(name, dt, seed, generator)
        r = ioc.fit(data, "sdp", _wrong(system, 0.03, seed), seed=seed)
        err = np.linalg.norm(r.S - S) / np.linalg.norm(S)
        assert not r.success or err <= 3 * r.certificate.precision["S"], (name, seed, err, r.certificate.precision)


def _white_loop(name, dt, seed, probe, x0, kind, level=0.01, count=3, k=600):
    """The ``dlqr`` expert under a white probe of RMS ``probe``, started at ``x0`` times a standard normal state.

    ``kind``: "proportional" (each sample ``level`` times its own size) or "white" (``level`` times each channel's
    RMS). Returns the dataset, the true system and the true gain.
    """
    Ad, Bd, _, _, K = _plant(name, dt)
    n, m = Bd.shape
    rng = np.random.default_rng(seed)
    t = np.arange(k) * dt
    loop = control.ss(Ad - Bd @ K, Bd, np.vstack([np.eye(n), -K]), np.vstack([np.zeros((n, m)), np.eye(m)]), dt)
    trajs = []
    for _ in range(count):
        V = probe * rng.standard_normal((k, m))
        out = control.forced_response(loop, t, V.T, X0=x0 * rng.standard_normal(n)).outputs.T
        Y = out + level * rng.standard_normal(out.shape) * (out if kind == "proportional" else
                                                            np.sqrt(np.mean(out ** 2, axis=0)))
        trajs.append(ioc.Trajectory(t, Y[:, :n], Y[:, n:], V=V))
    return ioc.Dataset(trajs, dt=dt), ioc.LinearSystem(Ad, Bd, dt), K


def test_a_transient_heavy_loop_keeps_its_spread():
    """Each trajectory's transient from its initial state holds most of the instruments' strength in its first
    group, and under proportional noise most of the noise too: the estimate fits that group's residual away. The
    check's spread still covers the estimate's scatter over noise redraws, and the true system is rejected no
    more often than the level."""
    level, redraws = 0.05, 12
    figures, spreads, rejected = [], [], 0
    for seed in range(redraws):
        data, system, K = _white_loop("f16-nondiagonal", 0.01, seed, probe=1.0, x0=1.0, kind="proportional")
        iv = system_instruments(data, system, K)
        assert iv is not None and iv.leverage > 0.5  # the premise: one group carries most of the strength
        cov, df = influence_covariance(iv.influences, iv.strata)
        rejected += not quadratic_test(iv.figure, cov, df, level, iv.metric).passed
        figures.append(iv.figure)
        spreads.append(np.trace(cov @ iv.metric))
    scatter = np.trace(np.cov(np.array(figures).T) @ iv.metric)
    # the jackknife is conservative (Efron-Stein); a factor 2 for the redraws' own sampling error
    assert scatter < 2 * np.mean(spreads), (scatter, np.mean(spreads))
    assert rejected <= 2, rejected  # P(3 or more of 12 | 5 %) = 2 %


def test_weak_instruments_are_recognised():
    """A probe buried under the transient's noise leaves the first stage weak: the instruments are (nearly always)
    not used, the check falls back to the least squares; a probe that drives the loop is strong."""
    fallbacks = 0
    for seed in range(6):
        data, system, K = _white_loop("f16-nondiagonal", 0.01, seed, probe=1e-5, x0=1.0, kind="white")
        weak = system_instruments(data, system, K, strong=0.0)
        fallbacks += system_instruments(data, system, K) is None
        assert (weak is None or weak.strength < STRONG) == (system_instruments(data, system, K) is None)
        data, system, K = _white_loop("f16-nondiagonal", 0.01, seed, probe=1.0, x0=0.0, kind="white")
        strong = system_instruments(data, system, K)
        assert strong is not None and strong.strength > STRONG, None if strong is None else strong.strength
    # a weak first stage's F is itself noisy (few groups estimate its spread): one draw in ten or so reads strong
    assert fallbacks >= 4, fallbacks
