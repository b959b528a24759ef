"""The noise estimate (ioc.statistics.noise): the RMS level per channel, white or proportional to the signal."""

from math import comb

import numpy as np
import pytest

from ioc.statistics.noise import LOCAL, LOCAL_ORDER_BIAS, MEDIAN_CHI2_1_LOCAL, channel_noise, robust_rms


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
