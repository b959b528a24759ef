"""comparisons/weak_refusals.py's Cramér–Rao bound under the data's own noise model."""

import sys
import warnings
from pathlib import Path

import numpy as np

import ioc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402
import weak_refusals as wr  # noqa: E402

CASE = {"gen": "ioc-sim", "plant": "random", "design": "three-short", "level": 0.01, "seed": 4}


def test_under_white_noise_the_own_noise_bound_is_ioc_crlb():
    case = dict(CASE, kind="white")
    ds, system, p = gen.well_specified(case["gen"], case["plant"], case["design"], "white", 0.01, case["seed"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        # model-free at the true A and B (the data carrying them), and given them
        free = ioc.crlb(ds.with_system(system), cost=(p.S, p.R), noise=0.01, hold=gen.HOLD[case["gen"]])
        given = ioc.crlb(ds, system, cost=(p.S, p.R), noise=0.01, hold=gen.HOLD[case["gen"]])
    for bound, known in ((free, False), (given, True)):
        expected = np.linalg.norm(bound["S_std"]) / np.linalg.norm(p.S)
        assert np.isclose(wr.noise_bound(case, given=known), expected, rtol=1e-6)


def test_correlated_noise_carries_less_information_than_white_noise_of_its_level():
    # an AR(1) spectrum is at most (1 + φ) / (1 - φ) times white noise's (at zero frequency): the bound grows, by at
    # most the square root
    case = dict(CASE, kind="ar1")
    own, white = wr.noise_bound(case, given=False, model="own"), wr.noise_bound(case, given=False, model="white")
    assert 1.0 < own / white <= np.sqrt((1 + gen.AR_PHI) / (1 - gen.AR_PHI)) * 1.01


def test_heavy_tailed_noise_of_a_level_carries_more_information_than_gaussian_noise():
    # Student t at ν dof, per unit variance, has (ν + 1) ν / ((ν + 3)(ν − 2)) times a Gaussian's information about a
    # location (2 at ν = 3): the same design's bound is the Gaussian one over its square root
    case = dict(CASE, kind="student-t")
    own, white = wr.noise_bound(case, given=True, model="own"), wr.noise_bound(case, given=True, model="white")
    nu = gen.T_DOF
    assert np.isclose(own / white, np.sqrt((nu + 3) * (nu - 2) / ((nu + 1) * nu)), rtol=1e-9)
