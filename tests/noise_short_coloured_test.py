"""The noise estimate of short records under AR(1) noise (issue 28): a channel whose readings cannot resolve φ."""

import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))

import generators as gen  # noqa: E402

from ioc.statistics.noise import differences  # noqa: E402


def _ratios(plant, seed, phi):
    """Estimate / realised level of every channel of three 3 s trajectories (301 samples) of ioc's simulator, AR(1)
    noise at 1 % of each channel's RMS with the coefficient ``phi`` (one, or one per channel: states, inputs,
    utility)."""
    trajs, dt = gen.clean_data("ioc-sim", gen.plant(plant, seed), "three-short", seed)
    rng = np.random.default_rng(900 + seed)
    data, added = [], []
    for t, X, U, V, xi in trajs:
        Y = np.column_stack([X, U, xi])
        e = np.column_stack([gen.ar1_noise(t.shape, p, rng) for p in np.broadcast_to(phi, Y.shape[1])])
        E = 0.01 * np.sqrt(np.mean(Y ** 2, axis=0)) * e
        n, m = X.shape[1], U.shape[1]
        data.append((t, X + E[:, :n], U + E[:, n:n + m], V, xi + E[:, -1]))
        added.append(E.std(axis=0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est = differences(gen.to_dataset(data, dt))
    return np.array([np.r_[sx, su, sxi] / a for (sx, su, sxi, *_), a in zip(est, added)])


def test_three_short_records_of_one_noise_process_are_read_near_their_level():
    # 301 samples of AR(1) noise at φ = 0.9 hold about 15 independent stretches: a channel's own readings place φ
    # only roughly, and the level extrapolated from it scatters (issue 28 item 1; on 16 seeds x 3 plants 77 % of
    # channels within ±30 % before the pooled φ, 82 % after); read low rather than high (the extrapolation limit)
    r = np.concatenate([_ratios(plant, seed, 0.9).ravel() for plant in ("two-mass", "random", "f16")
                        for seed in range(4)])
    assert np.mean(np.abs(r - 1) <= 0.3) >= 0.7
    assert abs(np.median(r) - 1) < 0.2
    assert np.mean(r > 1.3) <= 0.02


def test_a_channel_of_other_noise_beside_them_keeps_its_own_level():
    # the pool must not pull a sensor whose noise is another process: its readings reject the pooled φ
    rows = []
    for seed in range(3):
        r = _ratios("two-mass", seed, [0.9, 0.9, 0.9, 0.9, 0.3, 0.3, 0.9])  # n = 4, m = 2, the utility
        rows.append(r[:, 4:6])
    r = np.array(rows)
    assert np.all(np.abs(r - 1) <= 0.3)
