"""Method mle: errors-in-variables maximum likelihood over the exact closed loop (docs/design.md §3.7)."""

import warnings

import numpy as np
import pytest

import ioc
from ioc.data.simulate import TrajectorySpec

PLANT = ioc.LinearSystem([[0.0, 1.0], [-1.0, -0.3]], [[0.0], [1.0]])
DIGITAL = ioc.LinearSystem(PLANT.A * 0.05 + np.eye(2), PLANT.B * 0.05, 0.05)
COST = ioc.QuadraticCost([[2.0, 0.3], [0.3, 1.0]], [[0.5]])
PROBE = ioc.SinusoidProbe((0.7, 1.9, 4.3), (1.0, 0.7, 0.4), seed=1)


def design(system=PLANT, utility="all", noise=0.0, seed=0, duration=4.0, attach=True):
    dt = system.dt or 0.02
    specs = (TrajectorySpec((1.0, -0.5), duration, dt, name="expert"),
             TrajectorySpec((-0.5, 0.5), duration, dt, PROBE, name="probed"))
    data = ioc.simulate_dataset(system, COST, specs, utility=utility, noise=noise, seed=seed)
    return data if attach else ioc.Dataset(data.trajectories, dt=data.dt)


def rel(X, Y):
    return float(np.linalg.norm(np.asarray(X) - Y) / np.linalg.norm(Y))


@pytest.mark.parametrize("system", [PLANT, DIGITAL], ids=["continuous", "discrete"])
def test_noise_free_recovers_the_cost_and_the_gain(system):
    control = pytest.importorskip("control")
    r = ioc.fit(design(system), "mle")
    assert r.converged and r.success
    assert rel(r.S, COST.S) < 1e-6 and rel(r.R, COST.R) < 1e-6
    K = control.dlqr(system.A, system.B, r.S, r.R)[0] if system.dt else control.lqr(system.A, system.B, r.S, r.R)[0]
    assert np.allclose(r.K, K, rtol=1e-8, atol=1e-10)


def test_noise_free_with_utility_on_the_expert_only():
    r = ioc.fit(design(utility="expert"), "mle")
    assert rel(r.S, COST.S) < 1e-5 and rel(r.R, COST.R) < 1e-5


def test_model_free_noise_free():
    r = ioc.fit(design(attach=False), "mle")  # no system: A and B estimated with the cost
    assert r.diagnostics["model"].startswith("model-free")
    assert rel(r.S, COST.S) < 1e-5 and rel(r.R, COST.R) < 1e-5
    assert np.allclose(r.diagnostics["A"], PLANT.A, atol=1e-5)


def test_through_fit_with_certificate_and_fisher_uncertainty():
    data = design(noise=0.01, seed=4)
    r = ioc.fit(data, "mle", uncertainty="auto")
    assert r.certificate is not None and r.certificate.passed
    assert r.diagnostics["certificate"]["checks"]["likelihood-fit"]["passed"]
    u = r.uncertainty
    assert u["method"] == "fisher"
    S_std = np.asarray(u["S_std"])
    assert np.isfinite(S_std).all() and (S_std > 0).all()
    assert (np.asarray(u["S_lower"]) < r.S).all() and (r.S < np.asarray(u["S_upper"])).all()
    # the observed information at the estimate is the bound at the estimated cost and noise
    bound = ioc.crlb(data, PLANT, r)
    assert 0.7 < np.linalg.norm(S_std) / np.linalg.norm(bound["S_std"]) < 1.4


def test_is_more_accurate_than_the_convex_start_on_average():
    # the efficiency claim in miniature (comparisons/efficiency.py measures it against the bound)
    err = {"mle": [], "sdp": []}
    for seed in range(4):
        data = design(noise=0.01, seed=10 + seed)
        for method in err:
            r = ioc.fit(data, method, certify=False)
            err[method].append(rel(r.R, COST.R) ** 2 + rel(r.S, COST.S) ** 2)
    assert np.mean(err["mle"]) < np.mean(err["sdp"])


def test_wrong_system_fails_the_likelihood_fit():
    A = PLANT.A.copy()
    A[1, 0] *= 1.2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(design(noise=0.01, seed=5), "mle", (A, PLANT.B))
    check = r.diagnostics["certificate"]["checks"]["likelihood-fit"]
    assert not check["passed"] and check["value"] > check["tolerance"]
    assert not r.success


def test_a_family_of_costs_is_refused():
    data = ioc.Dataset(design(utility="none").trajectories[:1], PLANT)  # one pure expert, no utility
    with pytest.raises(ioc.NotIdentifiableError):
        ioc.fit(data, "mle", warm_start="none")


def test_fisher_uncertainty_is_for_likelihoods_only():
    with pytest.raises(ioc.InputError, match="fisher"):
        ioc.fit(design(), "sdp", uncertainty="fisher")


def test_budget_spent_is_not_converged():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(design(noise=0.01, seed=6), "mle", warm_start="none", max_iter=1, certify=False)
    assert not r.converged and any("max_iter" in w for w in r.warnings)
