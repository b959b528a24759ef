"""The certificate as a test at a stated level (DESIGN §8): its false alarms, its seed-independence, its precision.

Data come from comparisons/generators.py (the false-alarm sweep's generators: ioc's simulator and
scipy's solve_ivp, white, proportional and heavy-tailed noise), not from the scenario the
methods were developed on. Rates are bounded with binomial margins: at a true rate of 2 % the
chance of 3 or more false alarms in 12 fits is 0.2 %.
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402


def _fit(method, generator, kind, level, data_seed, design="own", plant="f16", **kw):
    ds, system, p = gen.well_specified(generator, plant, design, kind, level, data_seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ioc.IOCWarning)
        r = ioc.fit(ds, method, system=system if method == "sdp" else None, **kw)
    return r, p


@pytest.mark.parametrize("generator,kind,design", [("ioc-sim", "white", "own"), ("scipy-ivp", "proportional", "own"),
                                                   ("ioc-sim", "student-t", "three-short")])
def test_false_alarms_on_well_specified_data_stay_near_the_level(generator, kind, design):
    failed = [s for s in range(12) if not _fit("oneshot", generator, kind, 0.01, s, design)[0].certificate.passed]
    assert len(failed) <= 2, failed


def test_sdp_false_alarms_on_white_noise():
    failed = [s for s in range(8) if not _fit("sdp", "ioc-sim", "white", 0.01, s)[0].certificate.passed]
    assert len(failed) <= 1, failed


@pytest.mark.parametrize("kind", ["white", "proportional"])
def test_verdict_and_tolerances_do_not_move_with_the_seed(kind):
    for data_seed in range(3):
        runs = [_fit("oneshot", "ioc-sim", kind, 0.01, data_seed, seed=s)[0] for s in range(4)]
        c0 = runs[0].certificate
        for r in runs[1:]:
            assert r.certificate.passed == c0.passed
            if np.allclose(r.S, runs[0].S, rtol=1e-12, atol=0):  # the same answer: nearly the same test
                # the seed draws only the antithetic pair behind the errors-in-variables allowance, whose
                # random part cancels to first order: the tolerances move by a few per cent (measured up to 6 %
                # under proportional noise), where one draw moved them 2.4-9x
                assert r.certificate.gain_tolerance == pytest.approx(c0.gain_tolerance, rel=0.15)
                assert r.certificate.residual_tolerance == pytest.approx(c0.residual_tolerance, rel=0.15)


def test_stated_precision_tracks_the_real_error():
    ratios = []
    for s in range(12):
        r, p = _fit("oneshot", "ioc-sim", "white", 0.01, s)
        err = np.linalg.norm(r.S - p.cost.S) / np.linalg.norm(p.cost.S)
        ratios.append(r.certificate.precision["S"] / err)
    # a standard error against one draw's error: their ratio scatters, its median is near one
    assert 0.4 < np.median(ratios) < 2.5, np.round(ratios, 2)


def test_level_orders_the_tolerances_and_reaches_the_json():
    strict = _fit("oneshot", "ioc-sim", "white", 0.01, 0, certificate_level=0.001)[0]
    loose = _fit("oneshot", "ioc-sim", "white", 0.01, 0, certificate_level=0.2)[0]
    assert strict.certificate.gain_tolerance > loose.certificate.gain_tolerance
    assert strict.to_dict()["certificate"]["level"] == 0.001 and loose.certificate.level == 0.2
    assert all(0 <= p <= 1 for p in loose.certificate.p_values.values())


@pytest.mark.parametrize("bad", [0, 0.5, -0.1, "0.01", True, float("nan")])
def test_bad_level_is_an_input_error(bad):
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    with pytest.raises(ioc.InputError, match="certificate_level"):
        ioc.fit(ds, "oneshot", certificate_level=bad)


def test_noise_free_data_keep_rounding_tolerances():
    r, _ = _fit("oneshot", "ioc-sim", "white", 0.0, 0)
    c = r.certificate
    assert c.passed and c.gain_tolerance < 1e-5


def test_specification_tests_are_calibrated_where_a_few_groups_carry_the_excitation():
    # two-mass's own design: a decaying expert trajectory whose start holds most of the excitation of the
    # utility's extra regressors; a sandwich without the groups' leverage put 7 of these 12 p-values below 0.05
    fits = [_fit("utility-ls", "ioc-sim", "white", 1e-3, s, plant="two-mass")[0] for s in range(12)]
    p = [r.certificate.checks["utility-fit"]["p_value"] for r in fits]
    assert sum(v < 0.05 for v in p) <= 3, sorted(p)
    assert min(p) > 0.0025 / 4, sorted(p)


@pytest.mark.parametrize("sizes,groups,dims", [
    # one group of high leverage (its rows scaled 8x)
    ((5, 11, 4, 9, 7, 6, 10, 8, 4, 5), [[0, 1], [2], [3, 4, 5], [6], [7, 8, 9]], (2, 3, 2)),
    # groups of one short block (fewer rows than regressors: the leverage from W W') beside long ones (from W'W)
    ((3, 2, 9, 12, 4, 10, 11, 3), [[0], [1], [2, 3], [4], [5, 6, 7]], (3, 3, 1)),
])
def test_regression_influences_are_the_hc2_cluster_influences_of_the_rows(rng, sizes, groups, dims):
    # the factor-space formula against Bell and McCaffrey's on the raw rows (a different computation)
    from scipy.linalg import sqrtm

    from ioc.assess.jackknife import regression_influences
    from ioc.core.qr import qr_factor
    from ioc.statistics.blocks import BlockFactors

    base, extra, targets = dims
    sizes = np.array(sizes)
    X = rng.standard_normal((sizes.sum(), base + extra)) * np.geomspace(1, 30, base + extra)
    if len(groups[0]) > 1:
        X[:sizes[0]] *= 8.0
    Y = X @ rng.standard_normal((base + extra, targets)) + rng.standard_normal((X.shape[0], targets))
    rows = np.hstack([X, Y])
    edges = np.r_[0, np.cumsum(sizes)]
    blocks = [qr_factor(rows[a:b], rows.shape[1]) for a, b in zip(edges[:-1], edges[1:])]
    factor = BlockFactors(blocks, qr_factor(rows, rows.shape[1]), sizes)
    got = regression_influences(factor, groups, base, extra, targets)
    G = np.linalg.inv(X.T @ X)
    b = G @ X.T @ Y
    for g, idx in enumerate(groups):
        sel = np.concatenate([np.arange(edges[i], edges[i + 1]) for i in idx])
        Xg, eg = X[sel], Y[sel] - X[sel] @ b
        H = Xg @ G @ Xg.T
        want = G @ Xg.T @ np.real(sqrtm(np.linalg.inv(np.eye(sel.size) - H))) @ eg
        np.testing.assert_allclose(got[g], want[base:].ravel(order="F"), rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("generator,kind", [("digital", "student-t")])
def test_hippocampal_verdict_does_not_move_with_the_seed(generator, kind):
    # its start's verification once used one re-noised draw, and refused some seeds of these datasets (exit 4)
    verdicts = []
    for s in range(4):
        try:
            verdicts.append(_fit("hippocampal", generator, kind, 0.01, 1, seed=s)[0].certificate.passed)
        except ioc.IOCError as e:
            verdicts.append(type(e).__name__)
    assert len(set(verdicts)) == 1, verdicts


def test_oneshot_sandwich_holds_the_spread_of_ar1_noise():
    # one clean discrete-time design, AR(1) noise (phi = 0.9) at 1 % redrawn: the stated standard errors
    # against the spread of the answers over the draws. CR1 stated about 0.55 of it: the errors of the
    # blocks that carry the excitation grow with it (errors in the variables), which CR3 allows for
    p = gen.plant("random", 0)
    trajs, dt = gen.clean_data("digital", p, "own", 0)
    iu, ju = np.triu_indices(p.n), np.triu_indices(p.m)
    est, std = [], []
    for s in range(10):
        ds = gen.to_dataset(gen.add_noise(trajs, "ar1", 0.01, np.random.default_rng(500 + s)), dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ioc.IOCWarning)
            r = ioc.fit(ds, "oneshot", uncertainty="linearized", certify=False)
        est.append(np.r_[r.S[iu], r.R[ju]])
        std.append(np.r_[r.uncertainty["S_std"][iu], r.uncertainty["R_std"][ju]])
    ratio = np.median(std, axis=0) / np.std(est, axis=0, ddof=1)
    assert 0.75 <= np.median(ratio) <= 1.6, np.round(ratio, 2)


@pytest.mark.parametrize("generator", ["pc-foh-fine", "scipy-foh"])
def test_hippocampal_answers_where_oneshot_does_when_its_policy_iteration_has_no_fixed_point(generator):
    # two-mass plant, 1 % noise proportional to the signal: on some records the data's policy iteration at the
    # start cost cycles (its evaluation is an errors-in-variables regression); the cost is still the data's least
    # squares, as oneshot's, and its certificate judges it (issue "Calibrated trust", item 4)
    for seed in (1, 2):
        one, p = _fit("oneshot", generator, "proportional", 0.01, seed, plant="two-mass")
        if not one.certificate.passed:
            continue
        hip, _ = _fit("hippocampal", generator, "proportional", 0.01, seed, plant="two-mass")
        err = [np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S) for r in (one, hip)]
        assert err[1] <= 1.5 * err[0], (seed, err)


def _white_draws(method, draws, **kw):
    """``(errors of S, fits)`` of ``method`` on one clean design (two-mass, three short trajectories) redrawn."""
    p = gen.plant("two-mass", 0)
    trajs, dt = gen.clean_data("ioc-sim", p, "three-short", 0)
    err, fits = [], []
    for s in range(draws):
        ds = gen.to_dataset(gen.add_noise(trajs, "white", 0.01, np.random.default_rng(1000 + s)), dt)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ioc.IOCWarning)
            r = ioc.fit(ds, method, **kw)
        err.append(np.linalg.norm(r.S - p.cost.S) / np.linalg.norm(p.cost.S))
        fits.append(r)
    return np.array(err), fits


def test_least_squares_precision_states_the_rms_error_of_white_noise():
    # the precision is a standard error: the root mean square of the relative error over noise draws.
    # Raised to the intervals' CR3 sandwich it stated 1.3 times it here (the deletion jackknife
    # overstates a least squares' variance by 1/(1 - h) per block)
    err, fits = _white_draws("oneshot", 10)
    ratio = np.median([r.certificate.precision["S"] for r in fits]) / np.sqrt(np.mean(err ** 2))
    assert 0.75 <= ratio <= 1.2, ratio


@pytest.mark.parametrize("method", ["oneshot", "utility-ls"])
def test_least_squares_precision_holds_its_bias_and_stays_inside_the_intervals_spread(method):
    # the precision: the CR2 sandwich's spread with the certificate's bias part in quadrature; the
    # intervals' standard errors hold the same bias, entry by entry, beside their own sandwich
    _, (r,) = _white_draws(method, 1, uncertainty="linearized")
    prec, bias = r.certificate.precision["S"], r.certificate.precision_bias["S"]
    assert 0.0 < bias < prec, (bias, prec)
    S_std, S_bias = np.asarray(r.uncertainty["S_std"]), np.asarray(r.uncertainty["S_bias"])
    assert np.all(S_bias >= 0) and np.any(S_bias > 0) and np.all(S_std > S_bias), (S_std, S_bias)
