"""Hippocampal's certificate flags misspecified experts as oneshot's does (issue 28, items 3-5).

The system, linear-policy and utility-fit figures read the data alone, not the answer: every method fitting
the same data must get the same figure, tolerance and verdict (docs/design.md §4.5). Hippocampal's noisy
verification residual once entered their floor (at 1 % noise 10-30 on a figure of 0.4), and its projected
start's ``converged=False`` was all that flagged these experts.
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc
from ioc.data.scenarios import random_scenario
from ioc.data.simulate import simulate_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))

import generators as gen  # noqa: E402

DATA_ONLY = ("system", "linear-policy", "utility-fit")


def _fit(ds, method, system):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(ds, method, system=system)


@pytest.mark.parametrize("plant, seed", [("f16", 0), ("two-mass", 0), ("random", 3)])
def test_a_saturated_expert_is_flagged_by_hippocampal_with_oneshots_data_checks(plant, seed):
    """Saturated experts at 1 % noise: hippocampal's data-only checks equal oneshot's (value and tolerance), and
    its certificate fails at every fit seed tried (0-3; before: on f16 the linear-policy figure at 0.05 of its
    tolerance, oneshot's at 1.08)."""
    ds, system, _ = gen.misspecified_data("saturated", plant, 0.01, seed)
    hipp, one = _fit(ds, "hippocampal", system), _fit(ds, "oneshot", system)
    for name in DATA_ONLY:
        h, o = hipp.certificate.checks[name], one.certificate.checks[name]
        assert h["value"] == pytest.approx(o["value"], rel=1e-9) and h["passed"] == o["passed"]
        assert h["tolerance"] == pytest.approx(o["tolerance"], rel=1e-9)
    assert not hipp.certificate.passed and not hipp.success


def _cross_term_expert(seed, noise=0.01):
    """A random plant's expert whose cost has a cross term 2x'Nu (``N = S^½ W R^½``, ‖W‖ = 0.8: the block cost
    stays positive semidefinite), as comparisons/silent_wrong.py's cross-term pattern."""
    n, m = 2 + seed % 3, 2
    sc = random_scenario(n, m, seed, duration=8.0)
    S, R = sc.cost.S, sc.cost.R
    w, V = np.linalg.eigh(S)
    W = np.random.default_rng(seed).standard_normal((n, m))
    W *= 0.8 / np.linalg.norm(W, 2)
    N = (V * np.sqrt(np.clip(w, 0, None))) @ V.T @ W @ np.linalg.cholesky(R).T
    return simulate_dataset(sc.system, sc.cost, sc.specs, sc.utility, noise=noise, seed=seed, N=N), sc.system


@pytest.mark.parametrize("seed", [1013, 1033])
def test_a_cross_term_expert_fitted_without_it_is_flagged_by_hippocampal(seed):
    """A plain fit of a cross-term expert at 1 %: hippocampal's utility-fit check fails and so its certificate
    (before: random-n4-m2-s1013 certified 52 % off once its start was solved on the cones)."""
    ds, system = _cross_term_expert(seed)
    res = _fit(ds, "hippocampal", system)
    assert not res.certificate.checks["utility-fit"]["passed"]
    assert not res.certificate.passed and not res.success


@pytest.mark.parametrize("fit_seed", [0, 1])
def test_a_non_optimal_expert_is_flagged_by_hippocampal_as_by_oneshot(fit_seed):
    """A 30 %-perturbed gain at 1 % noise: oneshot's gain check fails; hippocampal's answer is oneshot's, so its
    certificate fails too (before: its noisy verification residual times the conditioning put its gain tolerance
    at 18 times oneshot's, and it certified the expert at every seed)."""
    ds, system, _ = gen.misspecified_data("nonoptimal", "random", 0.01, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        one = ioc.fit(ds, "oneshot", seed=fit_seed)
        try:
            hipp = ioc.fit(ds, "hippocampal", seed=fit_seed)
        except ioc.IOCError:  # a refusal flags it too
            return
    assert not one.certificate.passed
    assert not hipp.certificate.passed and not hipp.success


@pytest.mark.parametrize("generator, plant, design, kind", [("ioc-sim", "f16", "own", "white"),
                                                            ("pc-foh-sample", "random", "three-short", "white"),
                                                            ("scipy-zoh", "two-mass", "long", "ar1")])
def test_hippocampal_and_oneshot_at_the_same_answer_get_the_same_gain_tolerance(generator, plant, design, kind):
    """Well-specified noisy data: hippocampal's answer is oneshot's to a few digits, so the gain figure and its
    tolerance are too (the answer's offset from the reference is in the tolerance, not the data's misfit)."""
    ds, _, _ = gen.well_specified(generator, plant, design, kind, 0.01, 0)
    hipp, one = _fit(ds, "hippocampal", None), _fit(ds, "oneshot", None)
    assert np.linalg.norm(hipp.S - one.S) <= 1e-2 * np.linalg.norm(one.S)
    h, o = hipp.certificate, one.certificate
    assert h.gain_error == pytest.approx(o.gain_error, rel=1e-2)
    assert h.gain_tolerance == pytest.approx(o.gain_tolerance, rel=5e-2)
