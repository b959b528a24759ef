"""A long record's noise is estimated on a fixed subset of it (ioc.statistics.noise.noise_segments; issue 32)."""

import numpy as np
import pytest

import ioc.statistics.noise as noise
from ioc.statistics.noise import MAX_SAMPLES, channel_noise, noise_segments

#: The subset's size the estimate's precision was measured at (design §4.5): a fixed cost at any length.
SUBSET = 100_000


def _signal(t):
    """Three channels whose size is the same all along the record (a probed loop's steady state)."""
    return np.column_stack([np.sin(1.3 * t) + 0.5 * np.cos(0.4 * t), 2.0 * np.sin(2.1 * t + 0.3 * np.sin(0.05 * t)),
                            np.cos(0.7 * t)])


@pytest.mark.parametrize("k", [MAX_SAMPLES + 1, 3 * MAX_SAMPLES + 7, 10 ** 6, 10 ** 9])
def test_a_long_record_is_read_on_a_fixed_subset_spread_over_it(k):
    segs = noise_segments(k)
    sizes = [s.stop - s.start for s in segs]
    assert sum(sizes) <= SUBSET and len(set(sizes)) == 1  # fixed: not growing with the record
    assert segs[0].start == 0 and segs[-1].stop == k  # from the start to the end
    starts = np.array([s.start for s in segs])
    assert np.all(np.diff(starts) >= sizes[0])  # disjoint, in order
    assert np.ptp(np.diff(starts)) <= 1  # evenly spread
    assert noise_segments(k) == segs  # no draw


def test_records_up_to_max_samples_are_read_whole():
    assert noise_segments(MAX_SAMPLES) == [slice(0, MAX_SAMPLES)]
    rng = np.random.default_rng(5)
    t = np.arange(5000) * 0.01
    Y = _signal(t) + 0.01 * rng.standard_normal((t.size, 3))
    base = channel_noise(t, Y)
    Y[-200:] += 0.05 * rng.standard_normal((200, 3))  # the last samples' noise counts
    assert np.all(channel_noise(t, Y) > base)


def test_the_estimate_of_a_long_record_reads_only_its_subset():
    # samples outside the subset do not enter: louder noise there leaves the estimate unchanged to the bit
    rng = np.random.default_rng(11)
    k = MAX_SAMPLES + 50_000
    t = np.arange(k) * 0.01
    E = 0.01 * rng.standard_normal((k, 3))
    inside = np.zeros(k, bool)
    for s in noise_segments(k):
        inside[s] = True
    Y = _signal(t)
    quiet = channel_noise(t, Y + E)
    E[~inside] *= 10
    np.testing.assert_array_equal(channel_noise(t, Y + E), quiet)


@pytest.mark.parametrize("kind", ["white", "proportional"])
def test_the_subset_reads_the_level_all_samples_read(monkeypatch, kind):
    # within 2 %: five segments' median is precise to about 0.5 % of the level (design §4.5); proportional noise
    # as long as its level is the same all along the record (a level that drifts is read at its median segment's)
    rng = np.random.default_rng({"white": 1, "proportional": 2}[kind])
    k = 300_000
    t = np.arange(k) * 0.01
    Y = _signal(t)
    scale = Y if kind == "proportional" else np.sqrt(np.mean(Y ** 2, axis=0))
    noisy = Y + 0.01 * scale * rng.standard_normal(Y.shape)
    subset = channel_noise(t, noisy)
    monkeypatch.setattr(noise, "MAX_SAMPLES", 10 * k)
    every = channel_noise(t, noisy)
    np.testing.assert_allclose(subset, every, rtol=0.02)

