"""The linear-policy check on well-specified and on saturated experts (issue 28: the check at its share of the level).

The check regresses the expert's input on ``[x, v, x∘x∘x]`` and tests the extra coefficients with the groups'
sandwich (docs/design.md §4.5). Where a few groups carry the excitation (three short decaying trajectories) that
sandwich is short and rests on few dof: the design's working model (``sandwich_working_model``) corrects both.
"""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom

import ioc
from ioc.assess.jackknife import influence_covariance, sandwich_working_model
from ioc.core.qr import qr_factor
from ioc.statistics.blocks import BlockFactors

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))

import generators as gen  # noqa: E402


def _check(ds):
    """``(p, share, passed)`` of the linear-policy check of a oneshot fit (its share: the level over the figures)."""
    c = ioc.fit(ds, "oneshot").certificate
    return c.p_values["linear-policy"], c.level / len(c.p_values), c.checks["linear-policy"]["passed"]


def test_three_short_ar1_trajectories_fail_the_check_no_more_often_than_its_share():
    """Four well-specified F-16 datasets of three 3 s trajectories under AR(1) noise (φ = 0.9, 1 %).

    The count of p-values below the check's share may not exceed the binomial 99 % bound of that count (0 of 4),
    and every check passes (the tolerance is the p-value's threshold, or the gate where that is tighter).
    """
    checks = [_check(gen.well_specified("scipy-ivp", "f16", "three-short", "ar1", 0.01, s)[0]) for s in range(4)]
    share = checks[0][1]
    low = sum(p < share for p, _, _ in checks)
    assert low <= binom.ppf(0.99, len(checks), share), [p for p, _, _ in checks]
    assert all(passed for _, _, passed in checks)


@pytest.mark.parametrize("plant", gen.PLANTS)
def test_a_saturated_expert_still_fails_the_check(plant):
    ds, system, _ = gen.misspecified_data("saturated", plant, 1e-3, 0)
    c = ioc.fit(ds, "oneshot").certificate
    assert not c.checks["linear-policy"]["passed"] and not c.passed


def test_a_linear_non_optimal_expert_passes_the_check():
    """The check is of the policy's form: a linear gain off optimal passes it (the gain figure catches it)."""
    ds, _, _ = gen.misspecified_data("nonoptimal", "f16", 1e-3, 0)
    c = ioc.fit(ds, "oneshot").certificate
    assert c.checks["linear-policy"]["passed"] and not c.passed


def _dense(rows, runs, groups, stratum, base, extra):
    """The working model's mean and dof from the rows × rows matrices (the definition)."""
    p = base + extra
    X = rows[:, :p]
    H = X @ np.linalg.pinv(X.T @ X) @ X.T
    Et = X[:, base:] - X[:, :base] @ np.linalg.lstsq(X[:, :base], X[:, base:], rcond=None)[0]
    M = np.linalg.inv(Et.T @ Et)
    members = [np.concatenate([runs[i] for i in g]) for g in groups]
    B = np.zeros((rows.shape[0],) * 2)
    for a, ra in enumerate(members):
        for b, rb in enumerate(members):
            if stratum[a] == stratum[b]:
                G = int(np.sum(stratum == stratum[a]))
                B[np.ix_(ra, rb)] += G / (G - 1) * ((a == b) - 1 / G) * Et[ra] @ M @ Et[rb].T
    Bt = (np.eye(rows.shape[0]) - H) @ B @ (np.eye(rows.shape[0]) - H)
    return np.trace(Bt), np.trace(Bt @ Bt), (Et, M, H, members)


def test_sandwich_working_model_is_the_mean_and_dof_of_the_groups_sandwich():
    """Against the rows × rows quadratic form, and its mean against white noise drawn many times."""
    rng = np.random.default_rng()
    base, extra, N = 2, 3, 72
    rows = rng.standard_normal((N, base + extra + 1)) * np.geomspace(4.0, 0.1, N)[:, None]  # excitation up front
    runs = np.array_split(np.arange(N), 12)
    blocks = [qr_factor(rows[r], rows.shape[1]) for r in runs]
    factor = BlockFactors(blocks, qr_factor(rows, rows.shape[1]), None)
    groups = [np.arange(i, i + 2) for i in range(0, 12, 2)]
    stratum = np.array([0, 0, 0, 1, 1, 1])
    kappa, nu = sandwich_working_model(factor, groups, stratum, base, extra)
    mean, square, (Et, M, H, members) = _dense(rows, runs, groups, stratum, base, extra)
    assert kappa == pytest.approx(mean / extra, rel=1e-9) and nu == pytest.approx(mean ** 2 / square, rel=1e-9)
    assert kappa < 0.9  # the excitation up front: the plain sandwich is short
    # the sandwich of the plain influences over white-noise targets: its mean is kappa times the truth (extra)
    W = np.linalg.inv(M)
    traces = []
    for _ in range(400):
        e = (np.eye(N) - H) @ rng.standard_normal(N)
        cov, _ = influence_covariance(np.array([M @ Et[r].T @ e[r] for r in members]), stratum)
        traces.append(np.trace(W @ cov))
    assert np.mean(traces) == pytest.approx(kappa * extra, rel=5 * np.std(traces) / np.sqrt(400) / (kappa * extra))
