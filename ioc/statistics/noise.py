"""The measurement noise of the data, estimated from the data themselves (docs/design.md §4.5).

Every tolerance the toolkit uses — the certificate, the rank decisions, the misspecification
checks — is scaled by what the data's noise explains. The noise of a channel is read off its
high-order divided differences: a d-th divided difference annihilates polynomials of degree
below d, so a smooth signal sampled finely contributes almost nothing (about ``(ωh)^d`` of its
size) while white noise of standard deviation σ contributes exactly σ once the difference
weights are normalised to unit norm. The order is the one of the smallest robust (median-based)
scale over the orders 2..6, so a fast signal at low order is overtaken by a higher order, and the
level is that order's RMS with each difference clipped at a few local deviations (:func:`tail_rms`):
the variance of Gaussian and of heavy-tailed noise, which an isolated kink or a short transient
moves little. Noise correlated between samples
(coloured) is read from the growth of the differences over longer strides, by an AR(1) fit
(:func:`coloured_noise`) whose coefficient is one per channel over all trajectories (:func:`resolve`), and where
a channel's readings cannot resolve it, the one they accept from the channels' pooled fit (:func:`_pooled_pick`).

The expert's input channel is ``U - V`` (the probe ``V`` is known exactly and may be rough); the
utility channel uses only its measured samples (with their own times). Estimates are per
trajectory, because noise levels (and units of sensors) may differ between recordings; only the noise's
correlation (its AR(1) coefficient) is shared, per channel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import utility_features, vech_size
from ..core.qr import Folder

__all__ = ["NoiseModel", "channel_noise", "coloured_noise", "estimate_noise", "noise_segments", "model_bounds",
           "differences", "capped", "solve_factor", "NoiseSamples", "KAPPA", "MEDIAN_CHI2_1", "ORDERS", "robust_rms",
           "tail_rms", "quantisation_noise", "WINSOR", "resolve", "median", "signal_share", "follow_shares"]

#: Tolerance multiple of one re-noised draw's effect (its size is chi-distributed): the certificate's
#: and the methods' allowance for what the data's noise does.
KAPPA = 4.0

#: Divided-difference orders tried; the smallest robust scale wins.
ORDERS = (2, 3, 4, 5, 6)
#: Channels of up to this many samples are estimated on all of them; longer ones on :data:`SEGMENTS` contiguous
#: segments of ``MAX_SAMPLES // 10`` samples spread evenly over the record (:func:`noise_segments`).
MAX_SAMPLES = 200_000
#: Segments a channel longer than :data:`MAX_SAMPLES` is estimated on: 10⁵ samples in all, whatever its length.
#: Each segment is estimated as a record of its length is; the median over five has a standard error of 0.2-0.3 %
#: of the level under white, proportional and per-channel noise, 0.9 % under Student t₃, and is within 1.2 % of the
#: estimate from every sample (10⁶ samples, design §4.5). The cost is mostly per segment: five cost half of ten.
SEGMENTS = 5
#: Strides (samples) at which the differences are also taken, for noise correlated between samples.
STRIDES = (1, 2, 4, 8, 16, 32)
#: A scale that grows by less than this factor when the stride doubles has levelled off (noise): the noise's
#: variance grows at most in proportion to the stride (a random walk's, at lags within its correlation
#: length), a smooth signal's as ``stride^(2d)``.
LEVELLED = 1.6
#: A reading of the coloured-noise fit that grows by more than this factor per doubling of the stride shows
#: the signal (noise grows by at most √2, a smooth signal by about ``2^d``; short records scatter).
COLOUR_GROWTH = 2.0
#: A reading at a doubled stride larger than this factor shows the signal, not noise: a smooth signal's grow by
#: ``2^d ≥ 4`` (orders from 2), AR(1) noise's by up to about 1.9 at φ = 0.9 (its spectrum at the differences'
#: peak frequency, which halves with the stride), a short record's readings scatter (:func:`_channel_records`).
NOISE_GROWTH = 3.0
#: Strides of the coloured-noise fit (:func:`coloured_noise`), on an even grid.
COLOUR_STRIDES = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32)
#: A stride is read where the record spans this many times its stencil (``k ≥ s (d + 3) ×`` this).
COLOUR_SPAN = 4
#: The strided readings take the differences at every ⌈s / this⌉-th start, and at most
#: :data:`COLOUR_MEDIAN` of them (evenly spread): a median of a few thousand is precise to about 2 %.
COLOUR_THIN = 4
COLOUR_MEDIAN = 4096
#: Where the fitted orders' readings at a stride spread by more than this factor (in scale), the stride shows
#: the signal: noise of any correlation has nearly the same unit-norm scale at every order, a signal falls with it.
ORDER_SPREAD = 1.35
#: Orders whose readings the coloured-noise fit takes (the highest: the signal is smallest there).
FIT_ORDERS = (4, 5, 6)
#: The AR(1) coefficients per sample the coloured-noise fit tries (0: white).
AR_GRID = np.concatenate([[0.0], 1.0 - np.geomspace(0.9, 0.003, 120)])
#: A state's noise read as coloured is capped at this multiple of its one-step (discrete-time) residual. No
#: predictor from the past removes an AR(1) process's innovation, ``√(1 - φ²)`` of its level, so this bound
#: holds for φ up to 0.995. A digital loop driven by a white probe has states that read as coloured noise
#: (they are an AR process), but the one-step regression leaves nothing of them.
COLOURED_BOUND = 10.0
#: A state's one-step residual reads as white noise where its lag-1 covariance is within this many standard
#: errors of white noise's (:func:`white_residual_noise`); records of fewer than ``WHITE_SAMPLES × n`` residuals
#: are not read. AR(1) noise at φ ≥ 0.5 is > 4 standard errors away on 300 samples at a sample per time constant.
WHITE_Z = 3.0
WHITE_SAMPLES = 20
#: The white level read off the residuals caps a coloured reading at this multiple: its sampling error on a few
#: hundred samples, and AR(1) noise of small φ that passes for white (read at about ``√(1 - φ)`` of its level).
WHITE_MARGIN = 1.2
#: The fitted level replaces the strided scale where it is higher by more than this factor: below, the
#: colour changes little, and white noise's scattered readings would raise its level.
COLOURED_GAIN = 1.1
#: Noise whose highest-order reading grows by less than this factor (in variance) from stride 1 to 2 is
#: white at the sampling, and not fitted (AR(1) at φ = 0.1 grows by about 1.2, white noise by 1 ± 0.1 on
#: a few hundred samples).
WHITE_GROWTH = 1.1
#: The fit extrapolates at most to a level this much above (in variance) the largest reading it fits:
#: beyond, the noise is correlated over longer than the signal-free strides, and is not told from the signal.
EXTRAPOLATION = 2.0
#: The least fitted φ reported as the noise's colour (:attr:`NoiseModel.phi_x` …; the levels do not use it): white
#: noise's readings scatter the fit to φ of 0.1–0.3 (the sweep's white and proportional noise, some read as
#: coloured), and AR(1) noise below it moves a residual's lag-one test (mle's) by at most 1/√(1-φ) = 1.4.
CORRELATED_PHI = 0.5
#: A channel takes the φ pooled over the channels (:func:`_pooled_pick`) where its own fit's cost (weighted squares
#: of the logs) there is within this much of its least. The true φ of AR(1) noise at 0.9 is within it on about 3
#: of 4 channels of three short records; φ = 0.5 read at 0.75 or 0.9 (or the reverse) costs 290–6000 more; a
#: sensor of other noise that cannot resolve its φ is pulled less the lower this is (docs/design.md §4.5).
POOL_CONSISTENT = 25.0
#: Median of a χ²₁ variable: median(e²) / 0.4549 estimates σ² for Gaussian e.
MEDIAN_CHI2_1 = 0.454936
#: Samples of a run whose median square is one local scale (odd: the median is one sample).
LOCAL = 31
#: The mean of the median of LOCAL χ²₁ variables (the order statistic's expectation,
#: ∫ F⁻¹(p) Beta(16, 16)(dp)): mean(local medians) / this estimates σ² without bias.
MEDIAN_CHI2_1_LOCAL = 0.483455
#: A run whose local variance falls by more than this factor from the lowest to the highest order shows
#: the signal, not the noise (noise of any level has the same unit-norm scale at every order).
SIGNAL_DROP = 4.0
#: Neighbouring differences of order d share samples, so a run holds fewer independent ones and its
#: median square is higher: robust_rms² of white noise's unit-norm d-th differences, by simulation
#: (10⁶ samples × 20 repeats, standard error below 0.001).
LOCAL_ORDER_BIAS = {1: 1.0218, 2: 1.0423, 3: 1.0598, 4: 1.0754, 5: 1.0886, 6: 1.0994}
#: The noise's variance is the mean square of its differences with each clipped at this many local standard
#: deviations (its run's median-based scale): Gaussian noise passes unclipped (beyond 6σ: 2e-9 of samples), so
#: the level is its plain RMS; a heavy tail's few large samples, which carry much of its variance (Student t₃:
#: a median-based scale reads 0.8 of its RMS), count up to there; a spike or a step of the signal counts at
#: most as one such sample per difference it enters.
WINSOR = 6.0


#: The share of a channel's noise variance that follows its signal's square (:func:`signal_share`) is read where the
#: runs' local noise variance grows with the signal's local mean square at a t statistic above this (white, coloured,
#: heavy-tailed and per-channel noise read 0 on every channel of three plants, proportional noise 0.6-1 on most);
#: below it the noise is taken as white, and every fresh draw is what it was (docs/design.md §4.5).
FOLLOW_T = 4.0
#: Runs of :data:`LOCAL` samples the share needs (fewer: the noise is taken as white).
FOLLOW_RUNS = 8


#: A channel whose distinct values lie on a grid of at most this many steps over its range is quantised.
LATTICE_STEPS = 1 << 24


def quantisation_noise(Y: np.ndarray) -> np.ndarray:
    """The quantisation noise ``q / √12`` of each column of ``Y`` (k, c) whose values lie on a grid of step ``q``.

    A sensor read through an ``b``-bit converter, or a file written with a fixed number of
    decimals, records every value as an integer multiple of one step ``q`` (its grid may be offset).
    Rounding to that grid is an error uniform on ``±q/2`` where the signal moves by more than
    ``q`` between samples, and a deterministic one where it moves less, which the divided
    differences read as no noise at all; either way the channel is known only to about
    ``q/√12``, which is a floor on its noise. Columns with fewer than three distinct values,
    or whose values lie on no grid of at most :data:`LATTICE_STEPS` steps, give 0.
    """
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    out = np.zeros(Y.shape[1])
    for c in range(Y.shape[1]):
        v = np.unique(Y[:, c][np.isfinite(Y[:, c])])
        if v.size < 3:
            continue
        gaps = np.diff(v)
        q = gaps.min()
        if not q > 0 or (v[-1] - v[0]) / q > LATTICE_STEPS:
            continue
        r = gaps / q  # on a grid every gap is a whole number of steps (to the rounding of the values)
        if np.all(np.abs(r - np.round(r)) <= 1e-3):
            out[c] = q / np.sqrt(12.0)
    return out


def median(a: np.ndarray, axis: int = 0, overwrite_input: bool = False):
    """``np.median(a, axis)`` to the bit, of a 1-d or 2-d float array, by one partition of contiguous rows.

    np.median partitions about two middle positions and the last (for NaN) at once, along the axis as laid
    out: on the noise estimate's strided columns and long records that took 2-4x longer than one
    partition about the upper middle of contiguous rows, the lower middle read as the largest value below
    it. The two middle values' mean is np.mean's ``(a + b) / 2``; a row with a NaN gives NaN, as np.median's.
    With ``overwrite_input``, a C-contiguous ``a`` whose ``axis`` is its last is partitioned in place.
    """
    a = np.asarray(a)
    n = a.shape[axis] if a.ndim else 0
    if n == 0 or a.dtype != np.float64 or a.ndim > 2:
        return np.median(a, axis=axis, overwrite_input=overwrite_input)
    h = n // 2
    if overwrite_input and axis % a.ndim == a.ndim - 1 and a.flags.c_contiguous:
        p = a
    else:
        p = np.moveaxis(a, axis, -1).copy(order="C")
    p.partition(h, axis=-1)
    mid = p[..., h]
    if n % 2 == 0:
        mid = (p[..., :h].max(axis=-1) + mid) / 2
    nan = np.isnan(p[..., h:].max(axis=-1))  # NaN sorts last: into the upper part
    if np.any(nan):
        mid = np.where(nan, np.nan, mid)
    return mid[()] if np.ndim(mid) == 0 else mid


def robust_rms(E: np.ndarray) -> np.ndarray:
    """The RMS of the noise in each column of ``E`` (k, c) or ``E`` (k,), robust to outliers.

    The median square of each run of :data:`LOCAL` samples is a local scale that an isolated
    kink or spike does not move; their mean is the RMS over the record, so that noise whose level
    follows the signal (proportional noise) is measured at its RMS, not at its typical sample's.
    Records shorter than two runs use the median square of all of them.
    """
    E = np.asarray(E, float)
    k = E.shape[0]
    if k == 0:
        return np.full(E.shape[1:], np.inf)
    runs = k // LOCAL
    if runs < 2:
        return np.sqrt(median(E ** 2, axis=0) / MEDIAN_CHI2_1)
    # the runs tile the record from both ends alike (the remainder split between them)
    local = _local_squares(E, runs, (k - runs * LOCAL) // 2)
    return np.sqrt(np.mean(local, axis=0) / MEDIAN_CHI2_1_LOCAL)


def tail_rms(E: np.ndarray) -> np.ndarray:
    """The RMS of the noise in each column of ``E`` (k, c) or ``E`` (k,), heavy tails included.

    Like :func:`robust_rms`, the median square of each run of :data:`LOCAL` samples is a local
    scale; the level is the mean square of all samples, each clipped at :data:`WINSOR` of its
    run's local standard deviations. Gaussian noise is read at its plain RMS and a heavy-tailed
    one near it (the variance the errors of a fit follow), while an isolated outlier counts as at
    most one sample of ``WINSOR`` local deviations. Records shorter than two runs use
    :func:`robust_rms`.

    Examples
    --------
    >>> import numpy as np
    >>> from ioc.statistics.noise import robust_rms, tail_rms
    >>> e = np.random.default_rng(0).standard_t(3, 100_000) / np.sqrt(3.0)  # unit variance
    >>> bool(robust_rms(e) < 0.7 < 0.85 < tail_rms(e) < 1.0)
    True
    """
    E = np.asarray(E, float)
    k = E.shape[0]
    runs = k // LOCAL
    if runs < 2:
        return robust_rms(E)
    return np.sqrt(np.mean(_local_moments(E, runs, (k - runs * LOCAL) // 2)[1], axis=0))


def _local_moments(E: np.ndarray, runs: int, start: int = 0):
    """``(median squares, clipped mean squares)`` of each of ``runs`` runs of :data:`LOCAL` rows of ``E`` from
    ``start``: the run's median square (:func:`_local_squares`) and the mean of its squares, each at most
    :data:`WINSOR` ² times the run's variance read from that median."""
    sq = _local_squares(E, runs, start, keep=True)
    med = sq[:, LOCAL // 2].copy()
    cap = (WINSOR ** 2 / MEDIAN_CHI2_1_LOCAL) * med
    return med, np.minimum(sq, cap[:, None], out=sq).mean(axis=1)  # a mean: the partition's order is no matter


def _local_squares(E: np.ndarray, runs: int, start: int = 0, keep: bool = False) -> np.ndarray:
    """The median square of each of ``runs`` consecutive runs of :data:`LOCAL` rows of ``E`` from ``start``
    (with ``keep``, all the runs' squares, partitioned about their medians: ``[:, LOCAL // 2]``)."""
    # LOCAL is odd: the median is the middle order statistic, which partition finds (np.median's value, less work),
    # in place: the squares are a fresh array
    sq = E[start:start + runs * LOCAL].reshape(runs, LOCAL, *E.shape[1:]) ** 2
    sq.partition(LOCAL // 2, axis=1)
    return sq if keep else sq[:, LOCAL // 2]


def uniform_grid(tau: np.ndarray) -> bool:
    """Are the sample times ``tau`` evenly spaced (to 1e-9 of the largest step)?"""
    steps = np.diff(tau)
    return bool(steps.size) and bool(np.ptp(steps) <= 1e-9 * np.abs(steps).max())


def _differences(tau: np.ndarray, Y: np.ndarray) -> dict:
    """The unit-norm divided differences of ``Y`` of every order in :data:`ORDERS` the record allows.

    On an even grid the d-th difference is the first difference of the (d-1)-th, scaled by the
    binomial stencil's norm: one subtraction per order instead of d + 1 products (the same
    numbers to rounding).
    """
    k = Y.shape[0]
    diffs = {}
    if uniform_grid(tau):
        from math import comb

        raw = Y
        for d in range(1, max(ORDERS) + 1):
            if k < d + 3:
                break
            raw = raw[1:] - raw[:-1]
            if d in ORDERS:
                diffs[d] = raw / np.sqrt(comb(2 * d, d))  # Σ_i C(d, i)² = C(2d, d)
        return diffs
    for d in ORDERS:
        if k < d + 3:
            break
        w = _difference_weights(tau, d)
        diffs[d] = sum(w[i][:, None] * Y[i:k - d + i] for i in range(d + 1))
    return diffs


def _binomial_stencil(d: int) -> np.ndarray:
    """The unit-norm d-th difference stencil of an even grid, ``(-1)^(d-i) C(d, i)``."""
    from math import comb

    w = np.array([(-1.0) ** (d - i) * comb(d, i) for i in range(d + 1)])
    return w / np.linalg.norm(w)


def _difference_weights(tau: np.ndarray, d: int):
    """Divided-difference weights, unit norm, over every run of d + 1 consecutive samples.

    ``w_i = 1 / Π_{j≠i} (t_i - t_j)`` annihilates polynomials of degree < d on any grid (on a
    uniform grid it is :func:`_binomial_stencil`, which :func:`_differences` applies by recursion
    instead). Returns a list of d + 1 weight vectors (length k - d).
    """
    k = tau.size
    cols = [tau[i:k - d + i] for i in range(d + 1)]
    w = []
    for i in range(d + 1):
        prod = np.ones(k - d)
        for j in range(d + 1):
            if j != i:
                prod = prod * (cols[i] - cols[j])
        w.append(1.0 / prod)
    norm = np.sqrt(sum(wi ** 2 for wi in w))
    return [wi / norm for wi in w]


def noise_segments(k: int) -> list:
    """The samples a noise estimate of a ``k``-sample channel reads: all, or a few spread segments.

    Beyond :data:`MAX_SAMPLES`, :data:`SEGMENTS` contiguous segments of ``MAX_SAMPLES // 10``
    samples, the first at the start, the last at the end and the rest evenly between, so that noise
    whose level changes along the record (proportional to the signal, a sensor's drift) is read at
    its typical level. The subset is fixed by ``k`` alone: no draw, and a streamed record can
    collect it.

    Examples
    --------
    >>> from ioc.statistics.noise import noise_segments
    >>> noise_segments(1000)
    [slice(0, 1000, None)]
    >>> [(s.start, s.stop) for s in noise_segments(1_000_000)]
    [(0, 20000), (245000, 265000), (490000, 510000), (735000, 755000), (980000, 1000000)]
    """
    if k <= MAX_SAMPLES:
        return [slice(0, k)]
    seg = MAX_SAMPLES // 10
    return [slice(int(a), int(a) + seg) for a in np.linspace(0, k - seg, SEGMENTS).astype(int)]


def channel_noise(t: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Measurement-noise standard deviation of each column of ``Y`` (k, c) sampled at ``t`` (k,).

    The divided-difference level at every sample (:func:`_difference_scale`; the differences'
    RMS with their tails clipped, so that a heavy tail's variance is read), and at strides of
    2, 4, … samples where the scale has stopped growing: coloured noise is correlated between
    neighbouring samples, so its differences are small at stride 1 and grow towards its level as
    the stride passes its correlation length, where they level off; a signal's differences instead
    keep growing with the stride (as ``stride^d``), and are never taken. Noise correlated over
    more than a few samples has not reached its level by then: on an even grid, where the
    differences' growth over the strides shows such noise (:func:`coloured_noise`), its fitted
    level is taken when higher (by more than :data:`COLOURED_GAIN`). Returns zeros when there are
    too few samples for the lowest order.
    """
    return _channel_noise(t, Y)[0]


def _channel_noise(t: np.ndarray, Y: np.ndarray):
    """:func:`channel_noise` and, per column, whether the noise was found coloured (correlated between samples)."""
    records = _channel_records(t, Y)
    fits = [r[1] for r in records]
    return _channel_result(records, _colour_solve(fits, [np.arange(np.shape(r[0])[0]) for r in records]))[:2]


def _channel_records(t: np.ndarray, Y: np.ndarray) -> list:
    """The records (all of ``Y``, or its segments beyond :data:`MAX_SAMPLES`) of one channel set, each
    ``(best, fit)``: the level without the coloured-noise fit and the fit's readings (:func:`_colour_readings`;
    None off an even grid)."""
    t = np.asarray(t, float)
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    if t.size > MAX_SAMPLES:  # segments: a median over fewer differences is as good and far cheaper (design §4.5)
        return [r for sl in noise_segments(t.size) for r in _channel_records(t[sl], Y[sl])]
    # the variance at stride 1 (heavy tails included); the strides' growth read by the robust scale, which a step
    # of the signal does not move (it enters a subsampled record's few differences ``stride`` times as heavily)
    robust, best = _difference_scale(t, Y, tails=True)
    scales = [robust]
    for stride in STRIDES[1:]:
        if t.size < stride * (ORDERS[0] + 3) * 4:
            break
        # every offset's subsampled record, pooled by the median (a few offsets suffice)
        scales.append(np.median([_difference_scale(t[o::stride], Y[o::stride]) for o in range(min(stride, 4))],
                                axis=0))
    # a reading is noise's only while every doubling of the stride before it grew it as noise can (at most
    # NOISE_GROWTH): a signal's grow as ``stride^d`` and then level off too, where the stride nears half its period
    # (a probe's sines at 2.4 Hz sampled at 100 Hz read at 27 % of the state's RMS, noise-free)
    noise_like = np.ones(Y.shape[1], bool)
    for i, (low, high) in enumerate(zip(scales[:-1], scales[1:])):
        if i:
            noise_like &= low <= NOISE_GROWTH * scales[i - 1]
        level = noise_like & (high < LEVELLED * low)  # the growth from ``low`` to ``high`` has stopped: noise
        # taken where it has grown beyond white noise's scatter: the largest of equal readings is biased high
        best = np.where(level & (low > COLOURED_GAIN * best), low, best)
    return [(best, _colour_readings(Y) if uniform_grid(t) else None)]


def _split_record(record, n: int):
    """One :func:`_channel_records` record of the columns ``[X, W]`` as the records of ``X`` (its first ``n``
    columns) and of ``W``: ``(best, fit)`` each, the fit's columns renumbered within their own."""
    best, fit = record
    if fit is None:
        return (best[:n], None), (best[n:], None)
    out = []
    for keep, first, own in ((fit["cols"] < n, 0, slice(None, n)), (fit["cols"] >= n, n, slice(n, None))):
        part = {"level": fit["level"][own], "cols": fit["cols"][keep] - first}
        for key in ("mu", "cost", "reach"):
            if key in fit:
                part[key] = fit[key][:, keep]
        if "fitted" in fit:
            part["fitted"] = fit["fitted"][keep]
        out.append(part)
    return (best[:n], out[0]), (best[n:], out[1])


def _channel_result(records, solved):
    """``(estimate, coloured, phi)`` of a channel set from its records' ``(best, fit)`` and their solved
    ``(level, phi)`` (:func:`_colour_solve`): the median over the records. ``phi``: the AR(1) coefficient of
    the noise where the sensor's fitted φ is at least :data:`CORRELATED_PHI`, else 0."""
    est, col, ar = [], [], []
    for (best, fit), sol in zip(records, solved):
        if fit is None:
            est.append(best)
            col.append(np.zeros(best.shape, bool))
            ar.append(np.zeros(best.shape))
            continue
        level, phi, sensor = sol
        coloured = (phi > 0) & (level > COLOURED_GAIN * best)
        est.append(np.where(coloured, level, best))
        col.append(coloured)
        # φ also where the levelled strided reading (``best``) already reads the level, or where only the sensor's
        # other records fitted it: the noise is correlated all the same; not where a white-noise scatter of the
        # readings can put it (φ of 0.1–0.3 on white noise, some of them read as coloured)
        ar.append(np.where(sensor >= CORRELATED_PHI, sensor, 0.0))
    if len(est) == 1:
        return est[0], col[0], ar[0]
    return np.median(est, axis=0), np.mean(col, axis=0) > 0.5, np.median(ar, axis=0)


def _ar1_log_gain():
    """``log g_d(φ^s)`` of every order and stride: the variance of unit-norm d-th differences at stride ``s``
    of unit AR(1) noise, ``Σ_ij w_i w_j φ^(s|i-j|) = a_0 + 2 Σ_l a_l φ^(s l)`` (``a_l`` the stencil's
    autocorrelation), on :data:`AR_GRID`."""
    out = {}
    for d in ORDERS:
        w = _binomial_stencil(d)
        a = [float(np.dot(w[:d + 1 - lag], w[lag:])) for lag in range(d + 1)]
        for s in COLOUR_STRIDES:
            g = a[0] + 2 * sum(a[lag] * AR_GRID ** (s * lag) for lag in range(1, d + 1))
            out[d, s] = np.log(np.maximum(g, 1e-300))
    return out


_LOG_GAIN = _ar1_log_gain()


def coloured_noise(Y: np.ndarray):
    """The level and AR(1) coefficient per sample of noise on each column of ``Y`` (k, c), on an even grid.

    The unit-norm d-th differences at a stride of ``s`` samples, at every start, carry
    ``σ² g_d(φ^s)`` of AR(1) noise (``g_d = 1`` for white noise, and near 0 at small strides when
    ``φ`` is near 1) and a smooth signal's ``(ωhs)^(2d)``, which grows far faster with the stride
    and falls with the order. Each order's median square is read at :data:`COLOUR_STRIDES`; a
    reading of an order in :data:`FIT_ORDERS` is kept up to the stride where it grows by more than
    :data:`COLOUR_GROWTH` per doubling or where those orders' readings spread by more than
    :data:`ORDER_SPREAD` (the signal), and ``(σ, φ)`` is the weighted least-squares fit of
    ``log σ² + log g_d(φ^s)`` to the kept readings' logs (weights: the number of differences over
    the stride, about each log's inverse variance), with a smooth signal's share ``c_d s^(2d)`` per order
as a nuisance (:func:`_nuisance_fit`), ``σ`` profiled out over :data:`AR_GRID`. ``φ``
    is limited so that the fitted level is at most :data:`EXTRAPOLATION` times the largest kept
    reading (in variance): noise correlated over longer than the signal-free strides is not told
    from the signal. Columns whose highest order grows by less than :data:`WHITE_GROWTH` from
    stride 1 to 2, or where no order kept two strides, give ``φ = 0`` and that order's stride-1
    reading. The median square of Gaussian noise reads its level at any correlation; the
    record's is taken, not local runs' (neighbouring strided differences share their noise).
    """
    level, phi, _ = _colour_solve([_colour_readings(Y)], [np.arange(np.shape(Y)[1])])[0]
    return level, phi


def _colour_readings(Y: np.ndarray) -> dict:
    """One record's coloured-noise fit for every φ of :data:`AR_GRID` (:func:`coloured_noise`), before φ is chosen.

    ``level`` (c,): the highest order's stride-1 reading (``φ = 0``); ``cols``: the columns fitted; over
    them, ``mu`` (φ, cols) the profiled ``log σ²``, ``cost`` (φ, cols) the weighted squares, ``reach``
    (φ, cols) the largest kept reading's ``log g``, and ``fitted`` (cols,) whether some order kept two strides.
    """
    Y = np.asarray(Y, float)
    k, c = Y.shape
    out = {"level": np.zeros(c), "cols": np.zeros(0, int)}
    top = max(FIT_ORDERS)
    first = _strided_readings(Y, COLOUR_STRIDES[:2], (top,))
    if (top, 1) in first:
        out["level"] = np.sqrt(first[top, 1])
    if (top, 2) not in first:
        return out
    # white at the sampling where the highest order does not grow from stride 1 to 2: no fit (and no cost)
    cols = np.flatnonzero(first[top, 2] > WHITE_GROWTH * first[top, 1])
    if not cols.size:
        return out
    readings = _strided_readings(Y[:, cols], COLOUR_STRIDES)
    logs, weights, gains, orders_of, strides_of = [], [], [], [], []
    fitted = np.zeros(cols.size, bool)  # some order kept two strides or more
    for d in FIT_ORDERS:
        kept = {}
        for s in COLOUR_STRIDES:
            if (d, s) not in readings:
                break
            v = np.maximum(readings[d, s], 1e-300)
            at = [readings[e, s] for e in FIT_ORDERS if (e, s) in readings]
            # the signal shows first in the lower orders: every fitted order's reading near the lowest
            kept[s] = np.max(at, axis=0) <= ORDER_SPREAD ** 2 * np.min(at, axis=0)
            half = [r for r in kept if r <= s // 2]
            if half:  # the growth from the stride at most half as long, which must be kept too
                r = half[-1]
                kept[s] &= kept[r] & (v < COLOUR_GROWTH ** (2 * np.log2(s / r)) * readings[d, r])
            logs.append(np.log(v))
            weights.append(kept[s] * (k - d * s) / s)
            gains.append(_LOG_GAIN[d, s])
            orders_of.append(d)
            strides_of.append(s)
        fitted |= np.sum(list(kept.values()), axis=0) >= 2
    L, W, G = np.array(logs), np.array(weights), np.array(gains)  # (readings, c), (readings, c), (readings, φ)
    mu, cost = _nuisance_fit(L, W, G, orders_of, strides_of)
    reach = np.where(W[:, None, :] > 0, G[:, :, None], -np.inf).max(axis=0)  # the kept readings' largest log g
    out.update(cols=cols, mu=mu, cost=cost, reach=reach, fitted=fitted)
    return out


def _nuisance_fit(L, W, G, orders, strides):
    """``(mu, cost)`` (φ, c): the fit of ``σ² g_d(φ^s) + c_d (s / 32)^(2d)`` to the readings, for every φ.

    ``L`` (readings, c) the readings' logs, ``W`` their weights, ``G`` (readings, φ) the log gains, ``orders``
    and ``strides`` each reading's. ``c_d ≥ 0`` is a smooth signal's share (a d-th difference of a signal
    of frequency ω carries ``(ωhs)^(2d)``), one per order, a nuisance: the signal passing the growth and
    spread tests at the longest kept strides is then not read as noise correlated over longer. For each φ
    the fit is linear in ``(σ², c_d)``; it is solved in the readings' relative errors, and ``cost`` is the
    weighted squares of the logs. ``mu = log σ²``; ``cost`` is infinite where ``σ² ≤ 0``.
    """
    orders, strides = np.asarray(orders), np.asarray(strides)
    n, c = L.shape
    P = G.shape[1]
    q = 1 + len(FIT_ORDERS)
    sig = np.zeros((n, q - 1))  # the signal's column of each order, scaled to at most 1
    for j, d in enumerate(FIT_ORDERS):
        sig[orders == d, j] = (strides[orders == d] / max(COLOUR_STRIDES)) ** (2 * d)
    g = np.exp(G)  # (n, P)
    # in units of each column's largest reading; one below e^-50 of it counts as that (a noise-free record)
    top = L.max(axis=0)
    L = np.maximum(L - top, -50.0)
    # the normal equations of the relative errors (each row divided by its reading), by products
    W1, W2 = W * np.exp(-L), W * np.exp(-2 * L)  # (n, c)
    A = np.empty((P, c, q, q))
    A[..., 0, 0] = (g * g).T @ W2
    for j in range(1, q):
        A[..., 0, j] = A[..., j, 0] = g.T @ (W2 * sig[:, j - 1:j])
    A[..., 1:, 1:] = np.einsum("nc,ni,nj->cij", W2, sig, sig)[None]
    b = np.empty((P, c, q))
    b[..., 0] = g.T @ W1
    b[..., 1:] = (W1.T @ sig)[None]
    eye = np.eye(q)
    trace = np.trace(A, axis1=2, axis2=3)[..., None, None]
    ridge = np.where(trace > 0, 1e-12 * trace, 1.0) * eye  # an order (or a column) with no kept reading
    free = np.ones((P, c, q), bool)
    for _ in range(q):  # c_d ≥ 0: a negative share is fixed at 0 and the rest refitted (an active set)
        both = free[..., :, None] & free[..., None, :]
        x = np.linalg.solve(np.where(both, A, 0.0) + ridge + eye * ~free[..., :, None],
                            np.where(free, b, 0.0)[..., None])[..., 0]
        neg = (x < 0) & free
        neg[..., 0] = False
        if not neg.any():
            break
        free &= ~neg
    x = np.where(free, x, 0.0)
    model = g[:, :, None] * x[None, ..., 0] + np.einsum("nj,pcj->npc", sig, x[..., 1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        cost = np.einsum("nc,npc->pc", W, (L[:, None, :] - np.log(np.maximum(model, 1e-300))) ** 2)
    cost[~(x[..., 0] > 0)] = np.inf
    return np.log(np.maximum(x[..., 0], 1e-300)) + top, cost


def _colour_solve(fits, columns):
    """``[(level, phi, sensor)]`` of each record's :func:`_colour_readings` ``fits``; ``columns[i]`` names record
    ``i``'s columns: the same name shares one φ over the records (one sensor's noise process), each record its own
    σ. ``phi`` is 0 on a column the record's own readings did not fit (its level is then the stride-1 reading);
    ``sensor`` is the name's φ there too, where another record fitted it (the noise's colour, not its level)."""
    names = np.unique(np.concatenate([np.asarray(c)[f["cols"]] for f, c in zip(fits, columns)] or [[]]))
    P = AR_GRID.size
    cost = np.zeros((P, names.size))
    reach = np.full((P, names.size), -np.inf)
    for f, c in zip(fits, columns):
        if not f["cols"].size:
            continue
        j = np.searchsorted(names, np.asarray(c)[f["cols"]])
        ok = f["fitted"]
        np.add.at(cost, (slice(None), j[ok]), f["cost"][:, ok])
        np.maximum.at(reach, (slice(None), j[ok]), f["reach"][:, ok])
    pick = _pooled_pick(cost, reach)
    named = np.isfinite(reach).any(axis=0)  # some record fitted the name
    out = []
    for f, c in zip(fits, columns):
        level, phi, sensor = f["level"].copy(), np.zeros(f["level"].size), np.zeros(f["level"].size)
        if f["cols"].size:
            j = np.searchsorted(names, np.asarray(c)[f["cols"]])
            p = pick[j]
            fitted = f["fitted"]
            level[f["cols"]] = np.where(fitted, np.sqrt(np.exp(f["mu"][p, np.arange(p.size)])), level[f["cols"]])
            phi[f["cols"]] = np.where(fitted, AR_GRID[p], 0.0)
        if names.size:  # every column of a name some record fitted, those this record's readings left out too
            c = np.asarray(c)
            j = np.minimum(np.searchsorted(names, c), names.size - 1)
            known = (names[j] == c) & named[j]
            sensor = np.where(known, AR_GRID[pick[j]], 0.0)
        out.append((level, phi, sensor))
    return out


def _pooled_pick(cost, reach):
    """The index in :data:`AR_GRID` of each channel's φ from the fit's ``cost`` and ``reach`` (φ, channels).

    A channel's own φ is its least cost within the extrapolation limit. Where its readings cannot resolve φ (a
    short record, a fast signal: the limit binds, or the cost is flat), the φ of the channels' summed cost (within
    the limit of the largest reach over them) is taken if the channel's own cost there is within
    :data:`POOL_CONSISTENT` of its least: a prior its own readings do not reject. The pool is taken once more over
    the channels that accept it, so that a sensor of different noise does not pull it (it keeps its own φ).
    """
    limit = -np.log(EXTRAPOLATION)
    own = np.where(reach < limit, np.inf, cost)
    pick = np.argmin(own, axis=0)
    fitted = np.isfinite(reach).any(axis=0)
    if fitted.sum() < 2:
        return pick
    least = cost.min(axis=0)
    use = fitted
    for _ in range(2):  # the pool, then the pool of the channels that accept it
        pooled = np.where(reach[:, use].max(axis=1) < limit, np.inf, cost[:, use].sum(axis=1))
        if not np.isfinite(pooled).any():
            return pick
        p = int(np.argmin(pooled))
        accept = fitted & (cost[p] - least <= POOL_CONSISTENT)
        if accept.sum() < 2 or np.array_equal(accept, use):
            break
        use = accept
    return np.where(accept & (accept.sum() >= 2), p, pick)


def _strided_readings(Y: np.ndarray, strides, orders=FIT_ORDERS) -> dict:
    """``{(d, s): variance}``: the median square of the unit-norm d-th differences of ``Y`` at stride ``s``,
    Gaussian-scaled, for ``d`` in ``orders``. The differences at every ``⌈s/4⌉``-th start only (neighbouring
    starts of a long stride hold nearly the same information, at the same cost), at most
    :data:`COLOUR_MEDIAN` of them."""
    from math import comb

    k = Y.shape[0]
    readings = {}
    for s in strides:
        D = Y
        for d in range(1, max(orders) + 1):
            if k < s * (d + 3) * COLOUR_SPAN:
                break
            D = D[s:] - D[:-s]
            if d in orders:
                step = max(-(-s // COLOUR_THIN), -(-D.shape[0] // COLOUR_MEDIAN))
                readings[d, s] = median(D[::step] ** 2, axis=0) / (comb(2 * d, d) * MEDIAN_CHI2_1)
    return readings


def _difference_scale(t: np.ndarray, Y: np.ndarray, tails: bool = False):
    """White-noise standard deviation of each column of ``Y`` from its divided differences (the smallest order's).

    Each order's scale is the RMS of the local scales of runs of :data:`LOCAL` differences
    (:func:`robust_rms`), Gaussian-consistent, and the order whose scale is smallest (the signal's least)
    is taken. With ``tails``, ``(robust, clipped)`` is returned, ``clipped`` the RMS of that order's
    differences each clipped at :data:`WINSOR` local standard deviations of its run (:func:`tail_rms`),
    which reads a heavy tail's variance too. Where few runs show noise (their local scale the same at
    every order, as noise of any level has; a run whose scale falls by more than :data:`SIGNAL_DROP` in
    variance shows the signal), the data are all but noise-free and the rounding is read by the median
    over the record instead, in both: a mean would take in the fast start of a decaying trajectory.
    """
    k, c = Y.shape
    # Time in units of the typical step: high-order divided differences over tiny steps overflow.
    tau = (t - t[0]) / max(median(np.diff(t)) if k > 1 else 1.0, np.finfo(float).tiny)
    diffs = _differences(tau, Y)
    if not diffs:
        return (np.zeros(c), np.zeros(c)) if tails else np.zeros(c)
    runs = (k - max(diffs)) // LOCAL
    orders = list(diffs)
    if runs >= 2:
        local = {d: _local_squares(e, runs) / LOCAL_ORDER_BIAS[d] for d, e in diffs.items()}
        stack = np.array(list(local.values()))  # (orders, runs, c)
        noise = stack.max(axis=0) <= SIGNAL_DROP * stack.min(axis=0)
        # a channel where few runs show noise (noise-free data, where rounding is all): the median over the record
        few = noise.sum(axis=0) < max(2, runs // 4)
        var = np.mean(stack, axis=1) / MEDIAN_CHI2_1_LOCAL  # (orders, c)
        if few.any():  # the record's median square, read only where it is used
            # by row of the transpose: contiguous rows, not gathered strided columns (the squares are a fresh
            # array: partitioned in place, np.median's value without its copy)
            var[:, few] = [median(diffs[d].T[few] ** 2, axis=1, overwrite_input=True) / MEDIAN_CHI2_1
                           for d in orders]
    else:
        var = np.array([robust_rms(diffs[d]) ** 2 / LOCAL_ORDER_BIAS[d] for d in orders])
        few = np.ones(c, bool)  # too short for local runs: the robust scale only
    var[np.isnan(var)] = np.inf
    pick = np.argmin(var, axis=0)
    best = np.sqrt(var[pick, np.arange(c)])
    best[~np.isfinite(best)] = 0.0
    if not tails:
        return best
    clip = best.copy()
    for i, d in enumerate(orders):  # the picked order's clipped RMS only: one pass over the differences
        cols = np.flatnonzero((pick == i) & ~few & (best > 0))
        if cols.size:
            E = diffs[d][:runs * LOCAL, cols].reshape(runs, LOCAL, cols.size)
            cap = (WINSOR ** 2 * LOCAL_ORDER_BIAS[d] / MEDIAN_CHI2_1_LOCAL) * local[d][:, cols]  # local median squares
            clip[cols] = np.sqrt(np.minimum(E ** 2, cap[:, None]).mean(axis=(0, 1)))
    clip[~np.isfinite(clip)] = 0.0
    return best, clip


def signal_share(t: np.ndarray, Y: np.ndarray, level: np.ndarray | None = None) -> np.ndarray:
    """The share of each column's noise variance that follows the square of its signal (0 white, 1 proportional).

    The noise of a sensor whose error scales with its reading is largest where the signal is; a fit
    whose excitation sits in those samples (a decaying start) is biased by it far more than by white
    noise of the same RMS (design §4.5, *Noise that follows the signal*). The local variance of the
    highest-order unit-norm differences over runs of :data:`LOCAL` samples (median-based, as
    :func:`robust_rms`) is regressed on the signal's local mean square, ``v = a + b s``; the share
    is ``b s̄ / v̄`` in ``[0, 1]`` where the slope's t statistic exceeds :data:`FOLLOW_T`, else 0.
    ``level`` (the shape of ``Y``; default ``Y``) is the signal the noise's level follows where that is
    not the one differenced: a sensor's error follows the recorded input ``U``, while the expert's input
    ``U - V`` carries that noise (the probe ``V`` is known).

    Examples
    --------
    >>> import numpy as np
    >>> from ioc.statistics.noise import signal_share
    >>> t = np.linspace(0.0, 10.0, 2001)
    >>> y = np.exp(-0.3 * t) * np.sin(3 * t)
    >>> rng = np.random.default_rng(0)
    >>> Y = np.column_stack([y + 0.01 * rng.standard_normal(t.size), y * (1 + 0.01 * rng.standard_normal(t.size))])
    >>> white, proportional = signal_share(t, Y)
    >>> bool(white == 0.0 and proportional > 0.8)
    True
    """
    Y = np.asarray(Y, float)
    if Y.ndim == 1:
        Y = Y[:, None]
    L = Y if level is None else np.asarray(level, float).reshape(Y.shape)
    out = np.zeros(Y.shape[1])
    diffs = _differences(np.asarray(t, float), Y)
    if not diffs:
        return out
    d = max(diffs)  # the highest order: the least of a smooth signal left in the differences
    runs = diffs[d].shape[0] // LOCAL
    if runs < FOLLOW_RUNS:
        return out
    v = _local_squares(diffs[d], runs) / MEDIAN_CHI2_1_LOCAL
    sq = (L[d // 2:d // 2 + runs * LOCAL] ** 2).reshape(runs, LOCAL, -1).mean(axis=1)  # each run's samples
    ds, dv = sq - sq.mean(axis=0), v - v.mean(axis=0)
    sxx = np.einsum("rc,rc->c", ds, ds)
    b = np.einsum("rc,rc->c", ds, dv) / np.maximum(sxx, 1e-300)
    res = dv - b * ds
    se = np.sqrt(np.einsum("rc,rc->c", res, res) / (runs - 2) / np.maximum(sxx, 1e-300))
    share = b * sq.mean(axis=0) / np.maximum(v.mean(axis=0), 1e-300)
    return np.where((sxx > 0) & (b > FOLLOW_T * se), np.clip(share, 0.0, 1.0), 0.0)


@dataclass(frozen=True)
class NoiseModel:
    """Estimated white measurement noise, per trajectory and channel (standard deviations).

    Attributes
    ----------
    follow : tuple of ndarray, optional
        The share of each channel's variance whose level follows its signal (:func:`signal_share`).
    x : ndarray (trajectories, n)
    u : ndarray (trajectories, m)
        Noise of the expert's input ``U - V`` (equal to that of ``U``: the probe is known).
    xi : ndarray (trajectories,)
        Noise of the measured utility (0 where a trajectory has none).
    phi_x, phi_u, phi_xi : ndarray or None
        Each channel's AR(1) coefficient per sample, of the same shapes: where the divided differences found
        the noise coloured (:func:`coloured_noise`), else 0; None where the levels were given, not read.
    """

    x: np.ndarray
    u: np.ndarray
    xi: np.ndarray
    #: ``(fx (trajectories, n), fu (trajectories, m), fxi (trajectories,))``: the share of each channel's noise
    #: variance that follows the square of its signal (:func:`signal_share`; None: white noise everywhere).
    follow: tuple | None = None
    phi_x: np.ndarray | None = None
    phi_u: np.ndarray | None = None
    phi_xi: np.ndarray | None = None

    def follows_signal(self, dataset, floor: float | None = None) -> bool:
        """Whether some channel's noise follows its signal (:attr:`follow`) at a level above ``floor`` × its RMS.

        Rounding error follows the signal too (it is relative), so noise-free data read shares of 1;
        below :data:`FOLLOW_FLOOR` such noise moves nothing a fit or its certificate reads.
        """
        return self.follow is not None and self.above_rounding(dataset, floor, self.follow)

    def above_rounding(self, dataset, floor: float | None = None, among=None) -> bool:
        """Whether some channel's noise is above ``floor`` (default :data:`FOLLOW_FLOOR`) × its RMS: noisy data.

        ``among``: ``(fx, fu, fxi)`` per trajectory; only the channels where it is positive count.
        """
        floor = FOLLOW_FLOOR if floor is None else floor
        for i, tr in enumerate(dataset):
            rx, ru, rxi = _channel_rms(tr)
            fx, fu, fxi = (np.ones_like(self.x[i]), np.ones_like(self.u[i]), 1.0) if among is None else \
                (np.asarray(f[i]) for f in among)
            if (np.any((fx > 0) & (self.x[i] > floor * rx)) or np.any((fu > 0) & (self.u[i] > floor * ru))
                    or (rxi is not None and fxi > 0 and self.xi[i] > floor * rxi)):
                return True
        return False

    def relative(self, dataset) -> dict:
        """Noise relative to each channel's RMS, pooled (the median over trajectories).

        ``dataset`` is a :class:`~ioc.model.Dataset` or a streamed one's summary (whose
        trajectories carry ``channel_rms``).
        """
        rms = [_channel_rms(tr) for tr in dataset]
        rx = [self.x[i] / np.maximum(r[0], 1e-300) for i, r in enumerate(rms)]
        ru = [self.u[i] / np.maximum(r[1], 1e-300) for i, r in enumerate(rms)]
        out = {"x": float(np.median(rx)), "u": float(np.median(ru))}
        rxi = [self.xi[i] / max(r[2], 1e-300) for i, r in enumerate(rms) if r[2] is not None]
        out["xi"] = float(np.median(rxi)) if rxi else None
        return out


#: Noise below this share of its channel's RMS is rounding or quadrature error, whether or not it follows the
#: signal (:meth:`NoiseModel.follows_signal`): its errors-in-variables move is below 1e-16 of the statistics.
FOLLOW_FLOOR = 1e-8


def _channel_rms(tr):
    """``(rms of X (n,), rms of U - V (m,), rms of the measured ξ or None)`` of one trajectory."""
    if hasattr(tr, "channel_rms"):
        return tr.channel_rms
    xi = None if tr.xi is None else float(np.sqrt(np.mean(tr.xi[_rows(tr.utility_mask)] ** 2)))
    return np.sqrt(np.mean(tr.X ** 2, axis=0)), np.sqrt(np.mean(tr.expert_input ** 2, axis=0)), xi


class NoiseSamples:
    """The samples one trajectory's noise estimate reads (:func:`noise_segments`), collected as they arrive.

    ``k`` samples in all, ``q`` of them with a measured utility. :meth:`add` takes the rows in
    order, all at once (the in-memory dataset) or a batch at a time (the streamed log); the
    estimate is the same either way, since it reads only these segments.
    """

    def __init__(self, k: int, q: int, copy: bool = True):
        self.segs, self.useg = noise_segments(k), noise_segments(q)
        self.at = self.uat = 0
        self.q = q
        self.coloured_x = None  # set by differences()
        self.keep = np.array if copy else (lambda v: v)  # copies: views would keep whole batches alive
        self.parts, self.uparts = [], []

    def add(self, t, X, W, U=None, xi=None):
        """The next rows: times, states, expert inputs ``U - V``; ``U`` and ``xi`` for the utility."""
        a, b = self.at, self.at + t.size
        for sl in self.segs:
            lo, hi = max(sl.start, a), min(sl.stop, b)
            if lo < hi:
                self.parts.append((sl.start, *(self.keep(v[lo - a:hi - a]) for v in (t, X, W, W if U is None else U))))
        self.at = b
        if xi is None or not self.useg[0].stop:
            return
        mask = _rows(np.isfinite(xi))
        tm, xm, Xm, Um = t[mask], xi[mask], X[mask], U[mask]
        ua, ub = self.uat, self.uat + tm.size
        for sl in self.useg:
            lo, hi = max(sl.start, ua), min(sl.stop, ub)
            if lo < hi:
                self.uparts.append((sl.start, *(self.keep(v[lo - ua:hi - ua]) for v in (tm, xm, Xm, Um))))
        self.uat = ub

    @staticmethod
    def _joined(parts):
        segs = {}
        for key, *arrays in parts:
            segs.setdefault(key, []).append(arrays)
        return [[a[0] if len(a) == 1 else np.concatenate(a) for a in zip(*segs[key])] for key in sorted(segs)]

    def differences(self):
        """``(sx, su, sxi)`` from divided differences, the median over the segments, this trajectory alone
        (:func:`resolve` of several shares the coloured-noise fit's φ over them).

        Each at least the channel's quantisation noise (:func:`quantisation_noise`; the input's is
        that of the recorded ``U``, the probe being known exactly).
        """
        sx, su, sxi, self.coloured_x, _ = resolve([self.records()])[0]
        return sx, su, sxi

    def records(self):
        """This trajectory's channels read before the coloured-noise fit chooses φ (:func:`resolve`): per segment,
        ``(best, fit, floor)`` of the states, of the input and of the utility (:func:`_channel_records`; ``floor``
        the quantisation noise)."""
        segs = self._joined(self.parts)
        # the states and the input on one time grid: one pass over the segment's differences, not two (each
        # column is read alone; about a fifth of the noise estimate's CPU at 10⁶ samples, issue 32)
        both = [_split_record(_channel_records(t, np.hstack([X, W]))[0], X.shape[1]) for t, X, W, _ in segs]
        x = [(*rx, quantisation_noise(X)) for (rx, _), (_, X, _, _) in zip(both, segs)]
        u = [(*ru, quantisation_noise(U)) for (_, ru), (_, _, _, U) in zip(both, segs)]
        xi = []
        if self.q >= ORDERS[0] + 3:
            xi = [(*_channel_records(t, v)[0], quantisation_noise(v)) for t, v, _, _ in self._joined(self.uparts)]
        return x, u, xi

    def shares(self):
        """``(fx, fu, fxi)``: the share of each channel's noise variance that follows its signal
        (:func:`signal_share`), the median over the segments (the input's channel is ``U - V``, its noise's
        level read against the recorded ``U``: the sensor's)."""
        segs = self._joined(self.parts)
        both = np.median([signal_share(t, np.hstack([X, W]), np.hstack([X, U])) for t, X, W, U in segs], axis=0)
        n = segs[0][1].shape[1]
        xi = [signal_share(t, v)[0] for t, v, _, _ in self._joined(self.uparts)] if self.q >= ORDERS[0] + 3 else []
        return both[:n], both[n:], float(np.median(xi)) if xi else 0.0

    def input_bound(self, Kt, m: int) -> np.ndarray:
        """RMS of ``U - V - X Kt`` over the segments (:func:`tail_rms`): the bound on the input noise."""
        E = [W - X @ Kt for _, X, W, _ in self._joined(self.parts)]
        return tail_rms(np.concatenate(E)) if E else np.full(m, np.inf)

    def utility_bound(self, theta, n: int, m: int) -> float:
        """RMS of the utility's residual on its quadratic features (:func:`tail_rms`): the bound on its noise."""

        res = []
        for _, xi, X, U in self._joined(self.uparts):
            F = np.empty((xi.size, vech_size(n) + vech_size(m)))
            utility_features(X, F[:, :vech_size(n)])
            utility_features(U, F[:, vech_size(n):])
            res.append(xi - F @ theta[:, 0])
        return float(tail_rms(np.concatenate(res))) if res else np.inf


def _samples(tr) -> NoiseSamples:
    q = 0 if tr.xi is None else int(tr.utility_mask.sum())
    s = NoiseSamples(tr.k, q, copy=False)
    s.add(tr.t, tr.X, tr.expert_input, tr.U, tr.xi)
    return s


_ROWS = 1 << 16  # samples per chunk of the regressions: their rows are never all in memory at once


def _regression(pieces, p: int):
    """Least-squares coefficients of ``Y`` on ``Z`` over the row pieces ``(Z, Y)`` (None with too few rows).

    Up to :data:`MAX_SAMPLES` rows in all, ``numpy.linalg.lstsq`` on them; beyond, the pieces
    are folded into one triangular factor of ``[Z, Y]`` as they come (Householder QR, a few
    thousand rows at a time) and the coefficients are the minimum-norm solution of the small
    triangular system: the same least-squares solution to rounding, without holding the rows.
    """

    folder, rows, held = None, 0, []
    for Z, Y in pieces:
        rows += Z.shape[0]
        if folder is None and rows <= MAX_SAMPLES:
            held.append((Z, Y))  # few rows: numpy's lstsq on them, as before (the same numbers to the bit)
            continue
        if folder is None:
            folder = Folder(Z.shape[1] + Y.shape[1])
            for H in held:
                folder.add(H)
            held = []
        folder.add((Z, Y))
    if folder is None:
        if not held or rows <= p:
            return None
        M = np.vstack([np.hstack(H) for H in held])
        return np.linalg.lstsq(M[:, :p], M[:, p:], rcond=None)[0]
    return solve_factor(folder.R, rows, p)


def solve_factor(R, rows: int, p: int):
    """Least-squares coefficients of the last columns on the first ``p`` from the factor ``R`` of ``[Z, Y]``."""
    if rows <= p:
        return None
    R = np.vstack([R, np.zeros((max(0, R.shape[1] - R.shape[0]), R.shape[1]))])
    return np.linalg.lstsq(R[:p, :p], R[:p, p:], rcond=None)[0]


def _chunks(k: int):
    return (slice(a, min(a + _ROWS, k)) for a in range(0, k, _ROWS))


def _rows(mask):
    """``mask`` as an index: a slice (a view, no copy) when it selects every row."""
    return slice(None) if mask.all() else mask


def model_bounds(dataset):
    """Upper bounds on the noise from the linear relations the data must satisfy.

    The expert's input ``u - v = -K x`` leaves a residual of at least the input noise in every
    channel, and in discrete time ``x⁺ = A x + B u`` leaves at least the state noise: the RMS
    (:func:`tail_rms`) of each least-squares residual bounds that channel's noise from above. Divided
    differences overestimate the noise of a signal that is coarsely sampled (a digital loop at
    a few samples per time constant); the bound caps them there. Likewise the utility, quadratic in
    ``(x, u)``, bounds its own noise. Returns ``(bx, bu, bxi, wx)`` per trajectory (``inf`` where no
    bound applies; ``wx`` the states' white level the one-step residuals show, :func:`white_residual_noise`).
    The regressions run over chunks of samples, so their memory does not grow with the data.
    """
    n, m = dataset.n, dataset.m
    bx = np.full((len(dataset), n), np.inf)
    wx = np.full((len(dataset), n), np.inf)
    bu = np.full((len(dataset), m), np.inf)
    Kt = _regression(((tr.X[sl], tr.expert_input[sl]) for tr in dataset for sl in _chunks(tr.k)), n)
    samples = [_samples(tr) for tr in dataset]
    if Kt is not None:
        for i, s in enumerate(samples):
            bu[i] = s.input_bound(Kt, m)
    if dataset.is_discrete:
        def xu(tr, sl):
            return np.hstack([tr.X[sl], tr.U[sl]])

        T = _regression(((xu(tr, sl), tr.X[1:][sl]) for tr in dataset for sl in _chunks(tr.k - 1)), n + m)
        if T is not None:
            for i, tr in enumerate(dataset):
                segs = [tr.X[1:][sl] - xu(tr, sl) @ T for sl in noise_segments(tr.k - 1)]
                E = np.concatenate(segs)
                bx[i] = tail_rms(E) if E.size else np.inf
                wx[i] = white_residual_noise(segs, T[:n].T, T[n:].T, bu[i])
    # the utility is quadratic in (x, u): the regression's residual bounds the utility's noise
    bxi = np.full(len(dataset), np.inf)
    rows = [(i, tr) for i, tr in enumerate(dataset) if tr.xi is not None and tr.utility_mask.sum()]
    if rows:

        def feats(tr, sl):
            mask = _rows(tr.utility_mask[sl])
            X, U, xi = tr.X[sl][mask], tr.U[sl][mask], tr.xi[sl][mask]
            F = np.empty((xi.shape[0], vech_size(n) + vech_size(m)), order="F")  # written column by column
            utility_features(X, F[:, :vech_size(n)])
            utility_features(U, F[:, vech_size(n):])
            return F, xi[:, None]

        p = vech_size(n) + vech_size(m)
        theta = _regression((feats(tr, sl) for _, tr in rows for sl in _chunks(tr.k)), p)
        if theta is not None:
            for i, _ in rows:
                bxi[i] = samples[i].utility_bound(theta, n, m)
    return bx, bu, bxi, wx


def white_residual_noise(segments, A, B, su) -> np.ndarray:
    """The states' noise levels (n,) that the one-step residuals ``r = x⁺ - A x - B u`` show, where they
    show white noise; ``inf`` where they do not (or the record is short).

    White state noise ``e`` (levels ``σ``) and input noise (levels ``su``) give ``r_k = e_{k+1} - A e_k -
    B e_u,k``: lag-0 covariance ``Σ + AΣA' + B Σ_u B'`` (solved for the diagonal ``Σ``) and lag-1 ``-AΣ``.
    A channel whose residual lag-1 covariance is within :data:`WHITE_Z` standard errors of that (the lag-1
    products' own, so that noise whose level varies along the record is not read as coloured) is read as
    white at ``σ``. Coloured noise moves it away (AR(1) at ``φ`` by about ``φ`` times the lag-0 covariance
    at a sample per time constant), so a coloured channel is not read here. ``segments``: the residuals
    of contiguous stretches of samples, (k_s, n) each.
    """
    n = A.shape[0]
    segs = [E for E in segments if E.shape[0] > 2]
    k = sum(E.shape[0] for E in segs)
    if k < WHITE_SAMPLES * n:
        return np.full(n, np.inf)
    G0 = sum(E.T @ E for E in segs) / k
    G1 = sum(E[1:].T @ E[:-1] for E in segs) / (k - len(segs))  # E[r_{k+1} r_k']
    su2 = np.where(np.isfinite(su), su, 0.0) ** 2
    target = (G0 - (B * su2) @ B.T).ravel()
    # column j: E_jj + a_j a_j', the lag-0 covariance of unit white noise on state j alone
    D = np.stack([np.outer(np.eye(n)[j], np.eye(n)[j]) + np.outer(A[:, j], A[:, j]) for j in range(n)], axis=-1)
    var = np.maximum(np.linalg.lstsq(D.reshape(n * n, n), target, rcond=None)[0], 0.0)
    lag1 = -A * var[None, :]
    # the lag-1 products' own spread: noise whose level varies along the record (a sensor's error proportional
    # to its reading) spreads them up to 4 times wider than the lag-0 covariance a constant level gives
    P = np.vstack([E[1:] * E[:-1] for E in segs])
    se = np.sqrt(np.mean(np.square(P - np.diag(G1)), axis=0) / P.shape[0])
    z = np.abs(np.diag(G1) - np.diag(lag1)) / np.maximum(se, np.finfo(float).tiny)
    return np.where(z <= WHITE_Z, np.sqrt(var), np.inf)


def estimate_noise(dataset) -> NoiseModel:
    """The :class:`NoiseModel` of a dataset (divided differences, capped by the model bounds; the shares of
    the noise that follow the signal, :func:`follow_shares`)."""
    return capped(differences(dataset), model_bounds(dataset), follow_shares(dataset))


def follow_shares(dataset) -> tuple:
    """``(fx, fu, fxi)`` per trajectory: the share of each channel's noise that follows its signal
    (:meth:`NoiseSamples.shares`; ``NoiseModel.follow``)."""
    parts = [_samples(tr).shares() for tr in dataset]
    return (np.array([p[0] for p in parts]), np.array([p[1] for p in parts]), np.array([p[2] for p in parts], float))


def differences(dataset) -> list:
    """Each trajectory's ``(sx, su, sxi, cx, phi)`` from divided differences (:func:`estimate_noise` before the caps).

    ``cx`` (n,) marks the states whose noise was found coloured (:func:`coloured_noise`); ``phi``
    ``(px (n,), pu (m,), pxi)`` each channel's AR(1) coefficient there (0 where white).
    """
    return resolve([_samples(tr).records() for tr in dataset])


def resolve(records) -> list:
    """Each trajectory's ``(sx, su, sxi, cx, phi)`` from the :meth:`NoiseSamples.records` of all of them.

    The coloured-noise fit chooses one AR(1) coefficient per channel (:func:`_colour_solve`): φ is a
    property of the sensor's noise process, the same in every trajectory, so short records borrow the
    strength of the others; each trajectory (each segment) keeps its own level. Then, per trajectory,
    each segment's estimate at least its quantisation noise, and the median over the segments.
    """
    fits, columns = [], []
    for x, u, xi in records:
        n, m = x[0][0].size, u[0][0].size
        for group, cols in ((x, np.arange(n)), (u, n + np.arange(m)), (xi, np.array([n + m]))):
            fits += [fit for _, fit, _ in group if fit is not None]
            columns += [cols for _, fit, _ in group if fit is not None]
    solved = iter(_colour_solve(fits, columns))
    out = []
    for x, u, xi in records:
        res = []
        for group in (x, u, xi):
            parts = [(*_channel_result([(best, fit)], [None if fit is None else next(solved)]), floor)
                     for best, fit, floor in group]
            res.append(([np.maximum(e, floor) for e, _, _, floor in parts], [c for _, c, _, _ in parts],
                        [p for _, _, p, _ in parts]))
        sxi = float(np.median(res[2][0])) if res[2][0] else 0.0
        # φ as the levels: the median over the segments (0 where a segment read the channel white)
        phi = (np.median(res[0][2], axis=0), np.median(res[1][2], axis=0),
               float(np.median(res[2][2])) if res[2][2] else 0.0)
        out.append((np.median(res[0][0], axis=0), np.median(res[1][0], axis=0), sxi,
                    np.mean(res[0][1], axis=0) > 0.5, phi))
    return out


def capped(parts, bounds, follow=None) -> NoiseModel:
    """The :class:`NoiseModel` of the divided-difference estimates ``parts``, capped by :func:`model_bounds`.

    For states whose noise reads coloured (``parts``' fourth entry) the discrete-time state bound is
    :data:`COLOURED_BOUND` times the one-step residual: the regression on noisy states absorbs the
    noise's own correlation, and its residual is about the noise's innovation, not its level. Where
    the residuals show white noise (:func:`white_residual_noise`), every state's reading is capped at
    :data:`WHITE_MARGIN` times that level: a colour read there was the signal's (a loop driven by a white
    probe), and a white reading above it holds some of the signal too.
    """
    bx, bu, bxi, wx = bounds
    x = np.array([p[0] for p in parts])
    if parts and len(parts[0]) > 3:
        bx = np.where(np.array([p[3] for p in parts]), bx * COLOURED_BOUND, bx)
    bx = np.minimum(bx, wx * WHITE_MARGIN)
    u = np.array([p[1] for p in parts])
    phi = {}
    if parts and len(parts[0]) > 4:  # the noise's colour, read with the levels (not capped: a bound is no colour)
        phi = {"phi_x": np.array([p[4][0] for p in parts], float), "phi_u": np.array([p[4][1] for p in parts], float),
               "phi_xi": np.array([p[4][2] for p in parts], float)}
    return NoiseModel(np.minimum(x, bx), np.minimum(u, bu), np.minimum(np.array([p[2] for p in parts], float), bxi),
                      follow, **phi)
