"""The certificate: passes on data the methods' assumptions hold for, fails (and says why) otherwise."""

import numpy as np
import pytest

import ioc
from ioc.data.dataset import Dataset
from ioc.data.model import LinearSystem, Trajectory
from ioc.data.scenarios import random_scenario
from ioc.data.simulate import simulate_trajectory

CERT_KEYS = {"gain_error", "gain_tolerance", "residual", "residual_tolerance", "passed"}


@pytest.fixture(scope="module")
def f16():
    sc = ioc.get_scenario("f16-nondiagonal")
    return sc, sc.dataset()


@pytest.mark.parametrize("method", ["oneshot", "sdp", "utility-ls"])
def test_clean_identifiable_data_pass(f16, method):
    sc, ds = f16
    r = ioc.fit(ds, method)
    d = r.to_dict()["certificate"]
    assert set(d) == CERT_KEYS and d["passed"] and r.converged and not r.warnings
    assert d["gain_error"] <= d["gain_tolerance"] and d["residual"] <= d["residual_tolerance"]
    # the tolerances are what rounding and quadrature explain on clean data: far below any real error
    assert d["gain_tolerance"] < 1e-6 and d["residual_tolerance"] < 1e-5


@pytest.mark.parametrize("method", ["oneshot", "sdp"])
def test_noisy_identifiable_data_pass_with_wider_tolerances(f16, method):
    sc, _ = f16
    r = ioc.fit(sc.dataset(seed=3, noise=0.01), method)
    assert r.certificate.passed and r.converged
    assert r.certificate.gain_tolerance > 1e-4  # measured from the noise, not a constant


def _experts(sc, gain):
    return Dataset([simulate_trajectory(sc.system, sc.cost, s.x0, np.arange(0, s.duration + s.dt / 2, s.dt), s.probe,
                                        name=s.name, gain=gain) for s in sc.specs], sc.system)


@pytest.mark.parametrize("method", ["oneshot", "sdp", "utility-ls"])
def test_non_optimal_expert_is_flagged(f16, method):
    sc, _ = f16
    K = sc.truth()["K"]
    ds = _experts(sc, K * np.array([[1.4, 0.7, 1.2]]))
    r = ioc.fit(ds, method)
    assert not r.converged and not r.certificate.passed
    assert any(w.startswith("certificate failed: the gain the returned cost implies") for w in r.warnings)
    assert r.certificate.gain_error > 10 * r.certificate.gain_tolerance


def test_wrong_system_file_is_named(f16):
    sc, ds = f16
    wrong = LinearSystem(sc.system.A * 1.5, sc.system.B)
    r = ioc.fit(Dataset(list(ds), None), "sdp", system=wrong)
    assert not r.converged
    assert any(w.startswith("the system does not match the data") for w in r.warnings)
    assert not r.certificate.checks["system"]["passed"]


def test_saturated_digital_expert_is_named():
    sc = ioc.get_scenario("dc-servo-200hz")
    K = sc.truth()["K"]
    A, B = sc.system.A, sc.system.B
    trajs = []
    for spec in sc.specs:
        t = np.arange(0, spec.duration + spec.dt / 2, spec.dt)
        V = spec.probe(t, 1) if spec.probe is not None else np.zeros((t.size, 1))
        umax = 0.3 * np.abs(K @ np.asarray(spec.x0)).max()
        X, U = np.zeros((t.size, 3)), np.zeros((t.size, 1))
        X[0] = spec.x0
        for k in range(t.size):
            U[k] = np.clip(-K @ X[k], -umax, umax) + V[k]
            if k + 1 < t.size:
                X[k + 1] = A @ X[k] + B @ U[k]
        trajs.append(Trajectory(t, X, U, V if spec.probe is not None else None, sc.cost.stage_cost(X, U), spec.name))
    r = ioc.fit(Dataset(trajs, sc.system), "oneshot")
    assert not r.converged
    assert any(w.startswith("the expert's input is not a linear function of the state") for w in r.warnings)


def test_implied_gain_without_a_system_uses_the_identified_model(f16):
    sc, ds = f16
    from ioc.assess.certificate import identified_system
    from ioc.statistics.blocks import compute_statistics

    est = identified_system(compute_statistics(ds, 10))
    assert np.linalg.norm(est.A - sc.system.A) / np.linalg.norm(sc.system.A) < 1e-6
    assert np.linalg.norm(est.B - sc.system.B) / np.linalg.norm(sc.system.B) < 1e-6


@pytest.mark.parametrize("seed", range(4))
def test_converged_results_never_contradict_their_certificate(seed):
    # the invariant: a run refuses, or says converged=False, or its implied gain is within tolerance
    sc = random_scenario(2 + seed % 3, 1 + seed % 2, seed, duration=6.0)
    ds = sc.dataset(seed, noise=(0.0, 1e-3)[seed % 2])
    for method in ("oneshot", "sdp", "utility-ls"):
        try:
            r = ioc.fit(ds, method)
        except ioc.IOCError:
            continue
        if r.converged:
            c = r.certificate
            assert c.passed and (c.gain_error is None or c.gain_error <= c.gain_tolerance)


def test_refits_see_the_noise_of_the_data_not_of_their_own_statistics():
    """A perturbed or resampled set of statistics inherits the parent's re-noised gain change.

    Recomputed from the child's own statistics it would be zero for the noise-perturbed set (its
    re-noised totals are itself) and a design difference for a resample.
    """
    from ioc.assess.uncertainty import _resample
    from ioc.data.scaling import Scaling
    from ioc.pipeline import Problem

    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset(seed=1, noise=0.01)
    pr = Problem("sdp", ds, sc.system, {"window": None, "gain": None, "gain_estimator": "ls"}, Scaling.identity(3, 1))
    dK = pr.gain_noise()
    assert 1e-4 < np.linalg.norm(dK) / np.linalg.norm(pr.gain()) < 0.1
    st = pr.statistics()
    for child_stats in (st.perturbed("noise"), _resample(st, np.random.default_rng(0))):
        child = pr.with_statistics(child_stats)
        (kind, _, Kp), *_ = child.perturbations()
        assert kind == "noise"
        np.testing.assert_array_equal(Kp - child.gain(), dK)
    # what the child's own statistics would have said: nothing, for the noise-perturbed set
    bare = Problem("sdp", ds, sc.system, pr.options, pr.scaling, None,
                   {("statistics", pr.window): st.perturbed("noise")})
    assert np.linalg.norm(bare.gain_noise()) == 0.0
