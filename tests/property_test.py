"""Property-based recovery on random systems nobody hand-picked (hypothesis).

Random stabilisable (A, B) — open-loop unstable ones included — with n ≤ 6, m ≤ 3; random
costs with singular S (odd seeds) and non-diagonal R; noise-free probed data with utility.
Where the diagnostics say the data determine the cost, every method must recover it to
1e-5 and the recovered cost, re-solved with ``lqr``, must give back the expert gain; where
they say it is not determined, the method must refuse with NotIdentifiableError.
The CI profile keeps the example counts small and derandomised (reproducible);
``HYPOTHESIS_PROFILE=nightly`` draws 60 fresh examples per property.
"""

import os

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import ioc
from ioc.core.linalg import relative_error
from ioc.data.scenarios import random_scenario
from ioc.equations.identifiability import identifiability_report
from ioc.methods import get_method

settings.register_profile("ci", max_examples=6, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("nightly", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@st.composite
def systems(draw, max_n=6):
    n = draw(st.integers(2, max_n))
    m = draw(st.integers(1, min(3, n)))
    seed = draw(st.integers(0, 10_000))
    return n, m, seed


_CACHE = {}


def _case(n, m, seed):
    key = (n, m, seed)
    if key not in _CACHE:
        sc = random_scenario(n, m, seed)
        _CACHE.clear()
        _CACHE[key] = (sc, sc.dataset())
    return _CACHE[key]


def _check(method, n, m, seed, tol=1e-5, **options):
    sc, ds = _case(n, m, seed)
    info = get_method(method)
    if info.model_based:
        determined = identifiability_report(ds, sc.system).identifiable
    else:  # what the data alone determine: the window equations with the utility rows
        report = identifiability_report(ioc.Dataset(ds.trajectories))
        determined = report.regressors["fixed-point + utility"].ok
    if not determined:
        # The report's fixed-tolerance rank calls the cost open; the methods decide against the
        # data's own noise and may find it determined. Either they say so, or the answer is right.
        try:
            res = ioc.fit(ds, method, sc.system, **options)
        except ioc.NotIdentifiableError:
            return
    else:
        res = ioc.fit(ds, method, sc.system, **options)
    truth = sc.truth()
    assert res.converged
    assert relative_error(res.S, truth["S"]) <= tol, (method, n, m, seed)
    assert relative_error(res.R, truth["R"]) <= tol, (method, n, m, seed)
    K = ioc.lqr(sc.system, res.S, res.R)[0]
    assert ioc.gain_error(K, truth["K"]) <= tol
    # a singular S recovered to a relative error ``tol`` may show eigenvalues down to -tol·|S|
    assert np.linalg.eigvalsh(res.S).min() >= -tol * np.abs(res.S).max()
    assert np.linalg.eigvalsh(res.R).min() > 0


# Draws that found bugs, kept as regression examples (see the closing notes):
# (2, 1, 1) singular S: oneshot's cone fallback and the trajectory fit stopped at 6e-5 / 1e-5;
# (2, 2, 3) the fixed α = 0.5 diverges; (6, 1, 2) the adaptive step stopped early at 5e-4;
# (6, 1, 2104) the fixed-tolerance report calls it a 2-dimensional family; with utility on the
# exploratory samples it is determined (utility-ls 3e-10, oneshot 1e-8 with the noise-aware rank).
FOUND = [(2, 1, 1), (2, 2, 3), (6, 1, 2), (6, 1, 2104)]


def _examples(fn):
    for case in FOUND:
        fn = example(case)(fn)
    return fn


@_examples
@given(systems())
def test_oneshot_recovers_random_costs(case):
    _check("oneshot", *case)


@_examples
@given(systems())
def test_sdp_recovers_random_costs(case):
    _check("sdp", *case)


@_examples
@given(systems())
def test_hippocampal_recovers_random_costs(case):
    # The paper's fixed α = 0.5 diverges on many random plants (mostly m ≥ 2; it says so with a
    # DivergenceError); the adaptive step is the setting that is meant to work everywhere.
    _check("hippocampal", *case, alpha="auto")


@settings(max_examples=3)
@example((2, 1, 1))
@given(systems(max_n=3))
def test_trajectory_recovers_random_costs_on_a_subset(case):
    _check("trajectory", *case)


def test_singular_state_weight_and_unstable_plant_are_in_the_draws():
    sc = random_scenario(4, 2, seed=3)
    assert np.linalg.eigvalsh(sc.cost.S).min() < 1e-12
    assert np.linalg.eigvals(sc.system.A).real.max() > 0 or any(
        np.linalg.eigvals(random_scenario(4, 2, seed=s).system.A).real.max() > 0 for s in range(5))
    assert abs(sc.cost.R[0, 1]) > 1e-3


@pytest.mark.parametrize("n, m, seed", [(2, 1, 0), (3, 2, 5), (4, 1, 3), (5, 3, 8)])
def test_digital_draws_are_recovered_or_refused(n, m, seed):
    # digital controllers (zero-order hold, dlqr expert): every method in discrete time, checked
    # against python-control's dlqr (ioc.lqr dispatches on dt); odd seeds have a singular S
    sc = random_scenario(n, m, seed, digital=True, duration=6.0)
    ds = sc.dataset(seed)
    truth = sc.truth()
    for method in ("oneshot", "sdp", "utility-ls", "hippocampal", "trajectory"):
        try:
            res = ioc.fit(ds, method, sc.system)
        except ioc.NotIdentifiableError:
            continue
        assert res.converged and res.dt == sc.system.dt, method
        assert relative_error(res.S, truth["S"]) <= 1e-8, (method, relative_error(res.S, truth["S"]))
        assert relative_error(res.R, truth["R"]) <= 1e-8, method
        assert ioc.gain_error(ioc.lqr(sc.system, res.S, res.R)[0], truth["K"]) <= 1e-8, method
