"""The 95 % intervals over seeded redraws of one fixed design (issue "Calibrated trust", item 3).

A design is kept (its noise-free trajectories) and only the noise is drawn again, so the spread of
the estimates over the draws is the sampling error the stated standard errors estimate.
"""

import sys
import warnings
from pathlib import Path

import numpy as np

import ioc
from ioc.assess.jackknife import GROUPS, grouped_statistics
from ioc.statistics.blocks import compute_statistics

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402


def _redraws(method, kind, draws, plant="f16", generator="ioc-sim", design="three-short"):
    """``(estimates, stated std, covered)`` of the distinct S and R entries, one row per noise draw."""
    p = gen.plant(plant, 0)
    trajs, dt = gen.clean_data(generator, p, design, 0)
    iu, ju = np.triu_indices(p.n), np.triu_indices(p.m)
    truth = np.r_[p.S[iu], p.R[ju]]
    est, std, covered = [], [], []
    for s in range(draws):
        ds = gen.to_dataset(gen.add_noise(trajs, kind, 0.01, np.random.default_rng(7000 + s)), dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ioc.IOCWarning)
            r = ioc.fit(ds, method, uncertainty="auto", seed=s)
        u = r.uncertainty

        def flat(key, u=u):
            return np.r_[np.asarray(u[f"S_{key}"])[iu], np.asarray(u[f"R_{key}"])[ju]]

        est.append(np.r_[r.S[iu], r.R[ju]])
        std.append(flat("std"))
        covered.append((flat("lower") <= truth) & (truth <= flat("upper")))
    return np.array(est), np.array(std), np.array(covered)


def test_least_squares_intervals_hold_the_spread_of_white_noise_redraws():
    # F-16, three short trajectories, white noise at 1 %, 16 draws: the stated standard errors against the
    # draws' spread, and the coverage within a binomial band (112 entries: 0.95 ± 2.6 sd). The CR3 sandwich
    # over single blocks stated 1.35 times the spread here (the deletion jackknife overstates a least
    # squares' variance by 1/(1 - h) per block)
    est, std, covered = _redraws("utility-ls", "white", 16)
    ratio = np.sqrt(np.mean(std ** 2, axis=0)) / np.std(est, axis=0, ddof=1)
    assert 0.8 <= np.median(ratio) <= 1.25, np.round(ratio, 2)
    band = 2.6 * np.sqrt(0.95 * 0.05 / covered.size)
    assert 0.95 - band <= covered.mean() <= 1.0, covered.mean()


def test_grouped_statistics_keep_the_fit_and_merge_contiguous_blocks():
    ds = ioc.get_scenario("f16-nondiagonal").dataset(seed=1, noise=0.01)
    st = compute_statistics(ds)
    g = grouped_statistics(st)
    assert g.blocks <= GROUPS + len(np.unique(st.block_trajectory)) and g.blocks < st.blocks
    for kind in ("windows", "utility", "gain"):
        a, b = getattr(st, kind), getattr(g, kind)
        np.testing.assert_array_equal(a.total, b.total)  # the totals, so any fit, are the same
        assert b.rows.sum() == a.rows.sum()
        # each group's factor holds its blocks' rows: the same Gram matrix
        gram = sum(B.T @ B for B in a.blocks)
        np.testing.assert_allclose(sum(B.T @ B for B in b.blocks), gram, rtol=1e-10, atol=1e-10 * np.abs(gram).max())
    # groups never straddle two trajectories
    assert set(np.unique(g.block_trajectory)) == set(np.unique(st.block_trajectory))


def test_sdp_intervals_hold_the_errors_in_variables_bias_under_heavy_tailed_noise():
    # F-16, one long trajectory, Student t₃ noise at 5 %: sdp's R is biased by the noise in its regressors by
    # about twice the block jackknife's spread, which the replicates (centred on the biased answer) do not see.
    # With the certificate's bias in quadrature the errors are standard-sized: over k independent fits the mean
    # of z² stays below the 99.9 % point of χ²_k / k and R's 95 % interval misses at most where a binomial
    # (k, 0.05) count exceeds its 99.9 % point. The jackknife alone gave mean z² 6.4 over these 4 fits (R's z
    # -3.7 to -1.4, all below: the bias is downwards).
    from scipy.stats import binom, chi2

    z, covered = [], []
    for seed in range(5):
        ds, system, p = gen.well_specified("ioc-sim", "f16", "long", "student-t", 0.05, seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ioc.IOCWarning)
            r = ioc.fit(ds, "sdp", system=system, uncertainty="linearized")
        u = r.uncertainty
        if u is None:  # the residual mode's constrained answer is not linearised (auto takes the bootstrap there)
            continue
        z.append((r.R - p.R)[0, 0] / u["R_std"][0, 0])
        covered.append(u["R_lower"][0, 0] <= p.R[0, 0] <= u["R_upper"][0, 0])
    k = len(z)
    assert k >= 3, k
    assert np.mean(np.square(z)) <= chi2.ppf(0.999, k) / k, np.round(z, 2)
    assert k - sum(covered) <= binom.ppf(0.999, k, 0.05), covered


def test_without_bias_takes_the_bias_part_out_of_the_std_at_the_same_quantile():
    # a record as run_one writes it: std = sqrt(spread² + bias²), intervals estimate ± q·std with q Student's t
    # at each entry's dof (the normal quantile where it has none); without the bias part, the spread at that q
    import coverage_redraws as cr
    from scipy.stats import norm, t

    rng = np.random.default_rng(3)
    est, spread, bias = rng.normal(size=7), rng.uniform(0.1, 1.0, 7), rng.uniform(0.0, 1.0, 7)
    dof = [float(d) for d in rng.uniform(2.0, 15.0, 6)] + [None]
    q = np.array([norm.ppf(0.975) if d is None else t.ppf(0.975, d) for d in dof])
    std = np.hypot(spread, bias)
    rec = {"estimate": est.tolist(), "std": std.tolist(), "bias": bias.tolist(), "dof": dof,
           "lower": (est - q * std).tolist(), "upper": (est + q * std).tolist()}
    out = cr.without_bias(rec)
    np.testing.assert_allclose(out["std"], spread, rtol=1e-12)
    np.testing.assert_allclose(out["lower"], est - q * spread, rtol=1e-10)
    np.testing.assert_allclose(out["upper"], est + q * spread, rtol=1e-10)
    assert out["bias"] is None and rec["std"] == std.tolist()  # a copy: the record itself is kept
    assert cr.without_bias({"refused": "x"}) == {"refused": "x"}


def test_hippocampal_intervals_hold_the_certificates_bias_beside_their_jackknife():
    # hippocampal's block jackknife, like sdp's, is centred on the answer and cannot see its errors-in-variables
    # bias; its standard errors hold the certificate's bias estimate in quadrature, the jackknife part unchanged
    # (a fit without the certificate has no bias estimate: its standard errors are the jackknife's alone)
    ds = ioc.get_scenario("f16-nondiagonal").dataset(seed=1, noise=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ioc.IOCWarning)
        r = ioc.fit(ds, "hippocampal", uncertainty="linearized")
        bare = ioc.fit(ds, "hippocampal", uncertainty="linearized", certify=False)
    u, b = r.uncertainty, bare.uncertainty
    assert b["S_bias"] is None and b["R_bias"] is None
    for name in "SR":
        std, bias = np.asarray(u[f"{name}_std"]), np.asarray(u[f"{name}_bias"])
        assert np.all(bias >= 0) and np.all(std >= bias)
        np.testing.assert_allclose(np.square(std) - np.square(bias), np.square(b[f"{name}_std"]), rtol=1e-8)
    assert np.any(np.asarray(u["S_bias"]) > 0)
