"""mle under AR(1) measurement noise: its likelihood whitened along time by the noise estimate's φ (issue 28)."""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc
from ioc.core.linalg import ar1_whiten
from ioc.statistics.noise import estimate_noise

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402


def _fit(ds):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(ds, "mle", seed=0)


def test_whitening_makes_ar1_noise_white_at_its_own_level():
    rng = np.random.default_rng(3)
    phi, k = 0.9, 4000
    e = np.zeros((k, 2))
    w = rng.standard_normal((k, 2))
    e[0] = w[0]
    for i in range(1, k):
        e[i] = phi * e[i - 1] + np.sqrt(1 - phi ** 2) * w[i]
    rows = e.T.ravel()  # two records one after the other, as the likelihood's channels
    first = np.zeros(rows.size, bool)
    first[[0, k]] = True
    white = ar1_whiten(rows, np.full(rows.size, phi), first)
    for rec in np.split(white, 2):
        assert abs(np.std(rec) - 1) < 0.06
        assert abs(np.corrcoef(rec[1:], rec[:-1])[0, 1]) < 0.06
    assert ar1_whiten(rows, np.zeros(rows.size), first) is rows  # white noise: the rows as they are


@pytest.mark.parametrize("generator,plant,design,seed", [
    ("ioc-sim", "f16", "own", 0), ("ioc-sim", "two-mass", "three-short", 1),
    ("scipy-foh", "random", "own", 0)])
def test_ar1_noise_on_a_well_specified_expert_passes_the_likelihood_fit(generator, plant, design, seed):
    # AR(1) at φ = 0.9 leaves residuals 1/√(1-φ) = 3.2 times the noise in their differences unless whitened
    ds, _, p = gen.well_specified(generator, plant, design, "ar1", 0.01, seed)
    r = _fit(ds)
    chk = r.certificate.checks["likelihood-fit"]
    assert chk["passed"], chk["value"] / chk["tolerance"]
    assert np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S) < 0.05


@pytest.mark.parametrize("pattern,plant,seed", [("nonoptimal", "f16", 0), ("delay", "two-mass", 1)])
def test_a_misspecified_expert_is_still_flagged(pattern, plant, seed):
    ds, system, _ = gen.misspecified_data(pattern, plant, 0.01, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            r = ioc.fit(ds, "mle", system=system, seed=0)
        except ioc.IOCError:
            return  # refused: flagged
    assert not r.certificate.passed


@pytest.mark.parametrize("generator,plant,design,kind,seed", [
    ("ioc-sim", "f16", "own", "white", 0), ("scipy-foh", "two-mass", "three-short", "white", 1),
    ("scipy-foh", "f16", "own", "per-channel", 2)])
def test_white_noise_reads_no_colour_and_keeps_the_white_likelihood(generator, plant, design, kind, seed):
    # φ = 0 on every channel: the likelihood, its answer and its test are those of white noise
    ds, _, _ = gen.well_specified(generator, plant, design, kind, 0.01, seed)
    noise = estimate_noise(ds)
    assert not (noise.phi_x.any() or noise.phi_u.any() or noise.phi_xi.any())
    assert "noise_colour" not in _fit(ds).diagnostics
