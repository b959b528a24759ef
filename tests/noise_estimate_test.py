"""The noise estimate (ioc.statistics.noise): the RMS level per channel, white or proportional to the signal."""

from math import comb

import numpy as np
import pytest

from ioc.statistics.noise import LOCAL, LOCAL_ORDER_BIAS, MEDIAN_CHI2_1_LOCAL, channel_noise, median, robust_rms


def _signal(t):
    return np.column_stack([np.sin(1.3 * t) + 0.5 * np.cos(0.4 * t), 2.0 * np.exp(-0.2 * t) * np.sin(2.1 * t)])


@pytest.mark.parametrize("seed", range(4))
def test_white_noise_level_is_unbiased(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(4000) * 0.01
    sigma = np.array([1e-2, 3e-3])
    noise = sigma * rng.standard_normal((t.size, 2))
    est = channel_noise(t, _signal(t) + noise)
    assert np.all(np.abs(est / noise.std(axis=0) - 1) < 0.1)


@pytest.mark.parametrize("seed", range(4))
def test_noise_proportional_to_the_signal_is_measured_at_its_rms(seed):
    # a median over the record sees the typical sample's noise, far below the RMS when the level follows the signal
    rng = np.random.default_rng(seed)
    t = np.arange(4000) * 0.01
    Y = _signal(t)
    noise = 0.01 * Y * rng.standard_normal(Y.shape)
    est = channel_noise(t, Y + noise)
    assert np.all(np.abs(est / noise.std(axis=0) - 1) < 0.25)


def test_robust_rms_of_normal_samples_and_isolated_spikes():
    rng = np.random.default_rng(1)
    e = rng.standard_normal(200_000)
    assert robust_rms(e) == pytest.approx(1.0, rel=0.02)
    spiked = e.copy()
    spiked[rng.choice(e.size, e.size // 200, replace=False)] = 1e3  # isolated outliers move no local median much
    assert robust_rms(spiked) == pytest.approx(1.0, rel=0.05)
    assert robust_rms(e[:50]) > 0  # short records fall back to one median


def test_local_median_constants():
    from scipy import integrate, stats

    r = (LOCAL + 1) // 2
    mean_median, _ = integrate.quad(lambda p: stats.chi2.ppf(p, 1) * stats.beta.pdf(p, r, r), 0, 1, limit=200)
    assert MEDIAN_CHI2_1_LOCAL == pytest.approx(mean_median, rel=1e-4)
    rng = np.random.default_rng(3)
    e = rng.standard_normal(400_000)
    for d, bias in LOCAL_ORDER_BIAS.items():
        w = np.array([(-1.0) ** (d - i) * comb(d, i) for i in range(d + 1)])
        D = np.convolve(e, w / np.linalg.norm(w), "valid")
        assert robust_rms(D) ** 2 == pytest.approx(bias, rel=0.01)


@pytest.mark.parametrize("bits", [10, 14, 16])
def test_a_quantised_channel_is_known_to_its_step_over_root_twelve(bits):
    from ioc.statistics.noise import quantisation_noise

    t = np.arange(3000) * 0.01
    Y = _signal(t)
    step = 2 * np.abs(Y).max(axis=0) / 2 ** bits
    offset = np.array([0.0, 0.37]) * step  # a grid need not pass through zero
    Q = np.round((Y - offset) / step) * step + offset
    assert quantisation_noise(Q) == pytest.approx(step / np.sqrt(12), rel=1e-6)
    assert np.all(quantisation_noise(Y) == 0)  # floating-point samples lie on no grid
    # a record that settles: the divided differences of its flat, quantised tail read no noise at all
    flat = np.round(np.exp(-t)[:, None] / step[0]) * step[0]
    assert quantisation_noise(flat)[0] == pytest.approx(step[0] / np.sqrt(12), rel=1e-6)


def test_a_file_written_with_fixed_decimals_is_quantised_by_its_last_digit():
    from ioc.statistics.noise import quantisation_noise

    t = np.arange(2000) * 0.01
    Y = np.array([[float(f"{v:.4f}") for v in row] for row in _signal(t)])
    assert quantisation_noise(Y) == pytest.approx(1e-4 / np.sqrt(12), rel=1e-3)


def test_quantised_noise_free_data_certify():
    # noise-free data read through a converter: the rounding is all the noise there is, and its level is q/√12
    import warnings

    import ioc

    sc = ioc.get_scenario("dc-servo-200hz")
    ds = sc.dataset(seed=0, noise=0.0)

    def quantised(Y):
        step = 8 * np.nanmax(np.abs(Y), axis=0) / 2 ** 16
        return np.round(Y / step) * step

    qd = ioc.Dataset(tuple(ioc.Trajectory(tr.t, quantised(tr.X), quantised(tr.U), tr.V,
                                          None if tr.xi is None else quantised(tr.xi)) for tr in ds), dt=ds.dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = ioc.fit(qd, method="utility-ls")
    assert r.certificate.passed
    assert np.linalg.norm(r.S - sc.cost.S) / np.linalg.norm(sc.cost.S) < 1e-3


def _ar1(rng, shape, phi):
    """Stationary AR(1) noise per column, unit variance."""
    w = rng.standard_normal(shape)
    e = np.empty(shape)
    e[0] = w[0]
    for k in range(1, shape[0]):
        e[k] = phi * e[k - 1] + np.sqrt(1 - phi ** 2) * w[k]
    return e


@pytest.mark.parametrize("phi", [0.0, 0.5, 0.9])
def test_white_and_coloured_noise_is_read_at_its_level(phi):
    # AR(1) noise at φ = 0.9 is correlated over ~10 samples: its differences at neighbouring samples see a
    # quarter of its level, and the growth of the differences over longer strides has to be read for the rest
    t = np.arange(2000) * 0.01
    Y = np.column_stack([np.sin(0.5 * t) + 0.5 * np.cos(0.2 * t), 2.0 * np.exp(-0.1 * t) * np.sin(0.8 * t)])
    sigma = np.array([1e-2, 3e-3])
    ratios = []
    for seed in range(4):
        noise = sigma * _ar1(np.random.default_rng(seed), (t.size, 2), phi)
        ratios.append(channel_noise(t, Y + noise) / noise.std(axis=0))
    assert np.all(np.abs(np.array(ratios) - 1) < 0.3)
    assert abs(np.median(ratios) - 1) < 0.15  # read at its level, not below it


@pytest.mark.parametrize("seed", range(3))
def test_coloured_state_noise_of_discrete_data_is_not_capped_by_the_one_step_bound(seed):
    # x⁺ − A x − B u leaves white noise's level but only coloured noise's innovation (~0.44 of it at φ = 0.9)
    import ioc
    from ioc.statistics.noise import estimate_noise

    rng = np.random.default_rng(10 + seed)
    A = np.array([[0.999, 0.005], [-0.005, 0.998]])  # a loop slow against the noise's ~10-sample correlation
    B = np.array([[0.0], [0.005]])
    K = np.array([[0.5, 1.0]])
    k = 3000
    V = 0.5 * np.sin(0.006 * np.arange(k))[:, None] + 0.3 * np.sin(0.017 * np.arange(k) + 1)[:, None]
    X, U = np.zeros((k, 2)), np.zeros((k, 1))
    X[0] = [1.0, -0.5]
    for i in range(k):
        U[i] = -K @ X[i] + V[i]
        if i + 1 < k:
            X[i + 1] = A @ X[i] + B @ U[i]
    ex = 0.01 * np.sqrt(np.mean(X ** 2, axis=0)) * _ar1(rng, X.shape, 0.9)
    ds = ioc.Dataset((ioc.Trajectory(np.arange(k) * 0.01, X + ex, U, V),), dt=0.01)
    est = estimate_noise(ds)
    assert np.all(np.abs(est.x[0] / ex.std(axis=0) - 1) < 0.3)


def test_heavy_tailed_noise_is_read_at_its_rms():
    # the certificate's error model needs the noise's variance: a median-based scale reads 0.8 of Student t₃'s RMS,
    # whose few large samples carry much of it. Compared with the distribution's level: t₃'s realised RMS on a
    # few thousand samples can rest on one sample, which no estimate tells from a spike of the signal.
    t = np.arange(3000) * 0.01
    sigma = np.array([1e-2, 3e-3])
    ratios = []
    for seed in range(6):
        noise = sigma * np.random.default_rng(20 + seed).standard_t(3, (t.size, 2)) / np.sqrt(3.0)
        ratios.append(channel_noise(t, _signal(t) + noise) / sigma)
    assert np.all(np.abs(np.array(ratios) - 1) < 0.3)
    assert abs(np.median(ratios) - 1) < 0.08


def test_tail_rms_reads_the_variance_and_clips_isolated_outliers():
    from ioc.statistics.noise import WINSOR, tail_rms

    rng = np.random.default_rng(5)
    e = rng.standard_normal(100_000)
    assert tail_rms(e) == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-3)  # Gaussian noise: its plain RMS
    heavy = rng.standard_t(5, 100_000) / np.sqrt(5 / 3)  # unit variance, a finite fourth moment
    assert tail_rms(heavy) == pytest.approx(1.0, rel=0.05)
    assert robust_rms(heavy) < 0.9 * tail_rms(heavy)
    spiked = e.copy()
    spiked[rng.choice(e.size, e.size // 1000, replace=False)] = 1e3  # each counts as at most WINSOR local deviations
    assert tail_rms(spiked) ** 2 < np.mean(e ** 2) + 1.2 * WINSOR ** 2 / 1000


@pytest.mark.parametrize("k", [1000, 3000])
def test_white_noise_is_not_read_high(k):
    # the longer strides' readings are taken only where they have grown: the largest of equal readings is biased
    t = np.arange(k) * 0.01
    ratios = []
    for seed in range(20):
        noise = np.array([1e-2, 3e-3]) * np.random.default_rng(40 + seed).standard_normal((t.size, 2))
        ratios.append(channel_noise(t, _signal(t) + noise) / noise.std(axis=0))
    assert abs(np.median(ratios) - 1) < 0.012


def test_a_step_of_the_signal_does_not_raise_the_level():
    # a step enters d differences at stride 1 (clipped at WINSOR local deviations each) and, in a record
    # subsampled at stride s, s times as heavily: the strides' readings are the robust ones
    t = np.arange(3000) * 0.01
    ratios = []
    for seed in range(6):
        noise = np.array([1e-2, 3e-3]) * np.random.default_rng(60 + seed).standard_normal((t.size, 2))
        Y = _signal(t) + noise
        Y[1500:] += 1.0  # 100 and 300 times the noise
        ratios.append(channel_noise(t, Y) / channel_noise(t, _signal(t) + noise))
    assert np.median(ratios) < 1.04
    assert np.all(np.array(ratios) < 1.15)  # a stride-16 record's few runs: one local median moved


def test_a_short_record_borrows_the_noise_correlation_of_a_long_one():
    # φ is the sensor's, the same in every recording: a 301-sample record alone reaches only ~0.4 of an AR(1) level
    # at φ = 0.9 before its strides run out; with a 3000-sample record of the same channels, which shares its φ, it
    # is read at its own level
    import ioc
    from ioc.statistics.noise import differences

    ratios = []
    for seed in range(12):
        rng = np.random.default_rng(30 + seed)
        trajectories = []
        for i, k in enumerate((3000, 301)):
            t = np.arange(k) * 0.01
            noise = _ar1(rng, (k, 4), 0.9)
            Y = 10 * np.sin(t[:, None] * [1.0, 1.3, 0.7, 1.1] + rng.uniform(0, 6, 4)) + noise
            trajectories.append(ioc.Trajectory(t, Y[:, :3], Y[:, 3:], name=f"t{i}"))
        sx, su, *_ = differences(ioc.Dataset(tuple(trajectories)))[1]
        ratios.append(np.r_[sx, su] / noise.std(axis=0))
    assert abs(np.median(ratios) - 1) < 0.1
    assert np.mean(np.abs(np.array(ratios) - 1) <= 0.3) >= 0.85


def test_a_signal_at_the_longest_kept_strides_is_not_read_as_longer_correlated_noise():
    # a signal whose differences approach the noise's at the longest strides passes the growth and spread tests; the
    # fit carries its share as a term growing as stride^(2d), instead of a larger φ extrapolated to a higher level
    t = np.arange(3000) * 0.01
    ratios = []
    for seed in range(12):
        noise = _ar1(np.random.default_rng(50 + seed), (t.size, 2), 0.9)
        Y = 3 * np.column_stack([np.sin(4.5 * t + 0.3), np.cos(5.85 * t)]) + noise
        ratios.append(channel_noise(t, Y) / noise.std(axis=0))
    assert abs(np.median(ratios) - 1) < 0.1
    assert np.mean(np.abs(np.array(ratios) - 1) <= 0.3) >= 0.85


@pytest.mark.parametrize("seed", range(3))
def test_median_is_numpys_to_the_bit(seed):
    # the noise estimate's median (one partition of contiguous rows) must give np.median's numbers exactly: odd and
    # even lengths, ties, zeros, NaN, both axes, 1-d, strided and in-place input
    rng = np.random.default_rng(seed)
    for trial in range(400):
        k, c = int(rng.integers(1, 120)), int(rng.integers(1, 5))
        a = rng.standard_normal((k, c)) ** 2
        if trial % 4 == 1:
            a = np.round(a, 1)  # ties
        elif trial % 4 == 2:
            a = np.where(rng.random((k, c)) < 0.6, 0.0, 1e-30)  # a noise-free record's rounding
        elif trial % 4 == 3:
            a[rng.integers(k), rng.integers(c)] = np.nan
        for axis in (0, 1):
            assert np.array_equal(median(a, axis=axis), np.median(a, axis=axis), equal_nan=True)
        assert np.array_equal(median(a[::2, 0]), np.median(a[::2, 0]), equal_nan=True)
        rows = np.ascontiguousarray(a.T)
        want = np.median(rows, axis=1)
        assert np.array_equal(median(rows, axis=1, overwrite_input=True), want, equal_nan=True)


@pytest.mark.parametrize("seed", range(3))
def test_states_and_input_read_together_are_each_read_alone(seed):
    # NoiseSamples.records reads [X, W] in one pass and splits the record: each column's reading, its
    # coloured-noise fit included, is that column's alone (white and AR(1) noise, noise-free columns)
    from ioc.statistics.noise import _channel_records, _split_record

    rng = np.random.default_rng(seed)
    t = np.arange(6000) * 0.01
    X = np.column_stack([_signal(t), np.cos(0.7 * t)])
    W = np.sin(0.9 * t)[:, None] + 0.3 * np.cos(2.3 * t)[:, None]
    e = rng.standard_normal((t.size, 4))
    for j in range(1, t.size):  # AR(1) noise of coefficient 0.8 on the second state and the input
        e[j, [1, 3]] = 0.8 * e[j - 1, [1, 3]] + 0.6 * e[j, [1, 3]]
    X = X + np.array([1e-2, 3e-3, 0.0]) * e[:, :3]
    W = W + 2e-3 * e[:, 3:]
    together = _split_record(_channel_records(t, np.hstack([X, W]))[0], X.shape[1])
    for got, Y in zip(together, (X, W)):
        best, fit = _channel_records(t, Y)[0]
        np.testing.assert_allclose(got[0], best, rtol=1e-12, atol=0)
        assert set(got[1]) == set(fit) and np.array_equal(got[1]["cols"], fit["cols"])
        for key in set(fit) - {"cols"}:
            np.testing.assert_allclose(got[1][key], fit[key], rtol=1e-12, atol=0)
