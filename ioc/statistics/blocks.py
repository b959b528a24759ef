"""Block statistics: everything the stats-based methods and the certificate read off the data.

The data are cut into blocks — contiguous runs of whole windows within a trajectory, with the
samples they cover — and each kind of row is reduced per block to a small triangular factor
(``R_b'R_b = F_b'F_b``):

- ``windows`` — the window feature rows ``[svec δxx, svec Ixx, vec Ixu (, svec Iuu)]``;
- ``utility`` — the utility rows ``[Fx, Fu, -ξ]`` of the measured samples;
- ``gain`` — the gain regressor ``[X, U - V]`` of every sample.

The total factor of a kind is the QR reduction of its block factors: a fit costs the same
whatever the length of the data, the blocks give the uncertainty (the cluster sandwich over
blocks, the block bootstrap) without touching the samples again, and two sets of statistics
merge by one more QR (a tree of reductions: chunks of a long log, Dask partitions).

Beside the data's own factors, the certificate needs what noise and quadrature alone would do
to the same rows (docs/design.md §4.5): the statistics also hold the factors of

- the difference the data's estimated noise makes (``*_noise``): the rows recomputed from the
  data with fresh noise of the estimated level added, minus the rows of the data;
- the estimated quadrature error (``windows_quad``, ``linear_quad``): a second rule of the
  same order, the difference scaled to estimate the first rule's error
  (:func:`ioc.moments.alternative_rule`; for a held input, :mod:`ioc.statistics.hold`), and
  ``windows_corrected`` (the rows plus that error);
- the system-check rows ``[Ix, Iu, dx]`` (continuous) or ``[x_k, u_k, x_{k+1}]`` (discrete).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from ..core.linalg import canonical_factor, qr_reduce, vech_size
from ..core.parallel import capacity, one_blas_thread
from ..core.qr import Folder, fold, qr_factor
from ..data.dataset import Dataset
from ..data.model import MIN_WINDOW
from ..errors import InputError
from .hold import dataset_hold
from .moments import (
    DEFAULT_WINDOW,
    alternative_rule,
    check_rule,
    check_utility,
    choose_rule,
    held_rule,
    rule_name,
    sample_rows,
    segment_features,
    segment_span,
    specification_rows,
)
from .noise import _channel_rms, capped, differences, estimate_noise, follow_shares, model_bounds
from .offset import PointRowsFolder, point_window

__all__ = ["Statistics", "BlockFactors", "compute_statistics", "perturbed_totals", "TARGET_BLOCKS",
           "StatisticsAccumulator", "block_bounds"]

#: Blocks per dataset aimed at: enough for a sandwich or a bootstrap over blocks, few enough that
#: every block holds many windows.
TARGET_BLOCKS = 48


@dataclass
class BlockFactors:
    """Per-block triangular factors of one kind of rows and their total.

    Attributes
    ----------
    blocks : list of ndarray
        ``R_b`` (at most ``d`` rows each, ``d`` columns).
    total : ndarray
        Factor of all the rows.
    rows : ndarray of int
        Rows per block.
    """

    blocks: list
    total: np.ndarray
    rows: np.ndarray

    @property
    def count(self) -> int:
        return int(self.rows.sum())

    @property
    def d(self) -> int:
        return self.total.shape[1]

    def combined(self, index) -> np.ndarray:
        """Factor of the rows of the blocks ``index`` (with repetition: a bootstrap resample)."""
        return qr_reduce((self.blocks[i] for i in index), out_cols=self.d)

    def leave_one_out(self) -> list:
        """Factors with each block removed in turn (prefix and suffix reductions: O(B d³))."""
        B = len(self.blocks)
        prefix, suffix = [np.zeros((0, self.d))], [np.zeros((0, self.d))] * (B + 1)
        for b in range(B):
            prefix.append(qr_factor(np.vstack([prefix[-1], self.blocks[b]]), self.d))
        for b in range(B - 1, -1, -1):
            suffix[b] = qr_factor(np.vstack([suffix[b + 1], self.blocks[b]]), self.d)
        return [qr_factor(np.vstack([prefix[b], suffix[b + 1]]), self.d) for b in range(B)]


@dataclass
class Statistics:
    """The reduced statistics of a dataset (see the module notes). All arrays in the data's units.

    Attributes
    ----------
    n, m : int
    dt : float or None
        Sampling period of discrete-time data.
    window : int
    rule : str
        Quadrature rule (``"mixed"`` when trajectories differ); ``"sum"`` in discrete time.
    windows, utility, gain : BlockFactors
    windows_noise, windows_quad, windows_corrected : ndarray
        Total factors (see the module notes).
    windows_renoised, utility_renoised, linear_renoised : ndarray or None
        Total factors of the rows recomputed with fresh noise (the certificate's perturbed fit); None
        where the statistics were computed without them (``compute_statistics(perturbed=False)``).
    linear_corrected : ndarray
        The system-check rows with their estimated quadrature error removed.
    utility_noise, gain_noise : ndarray
        Factors of the rows' noise differences (utility) and of the re-noised gain rows.
    linear, linear_noise, linear_quad : ndarray
        System-check rows: the data's, the noise difference, the quadrature error.
    block_trajectory : ndarray of int
        Trajectory of every block.
    block_first_sample : ndarray of int
        Every block's first sample within its trajectory (its samples run to the next block's first,
        the last block's to the trajectory's end): :meth:`block_samples`.
    noise : NoiseModel
    exploratory_utility : int
        Utility samples on trajectories with a probe.
    hold : dict
        The input hold the rows assume (``"hold"``) and how it was decided (``"how"``,
        ``"requested"``, the detection's evidence): ``diagnostics["hold"]`` of a fit.
    """

    n: int
    m: int
    dt: float | None
    window: int
    rule: str
    windows: BlockFactors
    utility: BlockFactors
    gain: BlockFactors
    windows_noise: np.ndarray
    windows_quad: np.ndarray
    windows_corrected: np.ndarray
    windows_renoised: np.ndarray | None
    utility_renoised: np.ndarray | None
    linear_renoised: np.ndarray | None
    linear_corrected: np.ndarray
    utility_noise: np.ndarray
    gain_noise: np.ndarray
    linear: np.ndarray
    linear_noise: np.ndarray
    linear_quad: np.ndarray
    block_trajectory: np.ndarray
    block_exploratory: np.ndarray
    noise: object
    samples: int
    exploratory_utility: int
    has_probe: bool
    trajectory_names: list = field(default_factory=list)
    block_first_sample: np.ndarray | None = None
    #: The system-check rows per block (``linear`` is their total): the jackknife's deleted-group systems.
    linear_factors: BlockFactors | None = None
    #: The specification tests' rows per block (:func:`ioc.statistics.moments.specification_rows`).
    policy: BlockFactors | None = None
    specification: BlockFactors | None = None
    #: Their totals recomputed with fresh noise of the estimated level (the tests' errors-in-variables allowance).
    policy_renoised: np.ndarray | None = None
    specification_renoised: np.ndarray | None = None
    #: The same with the fresh noise negated (an antithetic pair: their mean change is the noise's bias).
    policy_antithetic: np.ndarray | None = None
    specification_antithetic: np.ndarray | None = None
    #: The fit's rows (windows, utility, gain, system check) recomputed with that negated draw.
    windows_antithetic: np.ndarray | None = None
    utility_antithetic: np.ndarray | None = None
    gain_antithetic: np.ndarray | None = None
    linear_antithetic: np.ndarray | None = None
    hold: dict = field(default_factory=dict)
    #: The operating-point check's rows, folded beside the window rows (``compute_statistics(point=True)``;
    #: :func:`ioc.statistics.offset.point_check`).
    point_rows: object = None

    @property
    def discrete(self) -> bool:
        return self.dt is not None

    @property
    def blocks(self) -> int:
        return len(self.windows.blocks)

    def block_samples(self, lengths) -> list:
        """Every block's samples, as indices into the trajectories stacked in order (``lengths`` samples each)."""
        if self.block_first_sample is None:
            raise ValueError("these statistics do not record where their blocks start")
        lengths = np.asarray(lengths, int)
        offsets = np.r_[0, np.cumsum(lengths)[:-1]]
        traj, first = self.block_trajectory, self.block_first_sample
        same = np.r_[traj[1:] == traj[:-1], False]  # the next block is the same trajectory's
        end = np.where(same, np.r_[first[1:], 0], lengths[traj])
        return [offsets[j] + np.arange(a, e) for j, a, e in zip(traj, first, end)]

    @property
    def utility_count(self) -> int:
        return self.utility.count

    def reduced_utility(self):
        return self.utility.total if self.utility.count else None

    def cross_utility_rows(self):
        """``[Fx, Fu, 2 X⊗U, -ξ]``: the utility rows of ``x'Sx + 2x'Nu + u'Ru``, as columns of the
        specification test's factor of ``[Fx, Fu, X⊗U, X, U, -ξ]`` (None without it)."""
        if self.specification is None:
            return None
        p = vech_size(self.n) + vech_size(self.m)
        F = self.specification.total
        return np.hstack([F[:, :p], 2.0 * F[:, p:p + self.n * self.m], F[:, -1:]])

    def perturbed(self, kind: str) -> Statistics:
        """The statistics as a fit sees them with the data perturbed (the certificate's second fit).

        ``"noise"``: every total factor recomputed from the data with fresh noise of the estimated
        level; ``"antithetic"``: the same with that draw negated; ``"quadrature"``: the window rows
        with their estimated quadrature error removed.
        The block factors are kept (they serve the uncertainty, not a fit). Statistics computed without
        their perturbed totals (``compute_statistics(perturbed=False)``) hold only the re-noised gain's
        (``gain_noise``): their ``"noise"`` set has None for every other total.
        """
        from dataclasses import replace

        def swap(f: BlockFactors, total):
            return BlockFactors(f.blocks, total, f.rows)

        # the specification rows with the same draw: a cross-term fit reads its utility rows there
        def spec(total):
            return self.specification if self.specification is None or total is None else swap(self.specification,
                                                                                                  total)

        if kind == "noise":
            return replace(self, windows=swap(self.windows, self.windows_renoised),
                           utility=swap(self.utility, self.utility_renoised), gain=swap(self.gain, self.gain_noise),
                           linear=self.linear_renoised, specification=spec(self.specification_renoised))
        if kind == "antithetic":  # the same fresh draw, negated
            return replace(self, windows=swap(self.windows, self.windows_antithetic),
                           utility=swap(self.utility, self.utility_antithetic),
                           gain=swap(self.gain, self.gain_antithetic), linear=self.linear_antithetic,
                           specification=spec(self.specification_antithetic))
        if kind == "quadrature":
            return replace(self, windows=swap(self.windows, self.windows_corrected), linear=self.linear_corrected)
        raise ValueError(f"unknown perturbation {kind!r}")


def block_bounds(windows: np.ndarray, target: int) -> list:
    """Per trajectory, window boundaries of its blocks (about ``target`` blocks in all, ≥1 window each)."""
    total = max(int(windows.sum()), 1)
    out = []
    for w in windows:
        nb = int(np.clip(round(target * w / total), 1, w))
        edges = np.unique(np.linspace(0, w, nb + 1).round().astype(int))
        out.append(edges)
    return out


#: Windows per chunk of the accumulation: the chunk's rows are the only per-sample arrays held.
CHUNK_WINDOWS = 1 << 12


def _block_factors(blocks: list, cols: int) -> BlockFactors:
    """The blocks' factors and their total (the block factors folded in order, as they were formed)."""
    Rb = [f.factor for f in blocks]
    total = np.zeros((0, cols))
    for R in Rb:
        total = canonical_factor(fold(total, R))
    return BlockFactors(Rb, total, np.array([f.rows for f in blocks], int))


#: Fresh-noise draws behind ``windows_noise`` and ``utility_noise`` hold at least this many windows
#: (per trajectory; :func:`noise_draws`): these factors size what the noise puts along each direction
#: (the identifiability decisions, hippocampal's compensation), and on short records one draw's
#: size moved with the seed by ±25 %, and a decision with it.
NOISE_DRAW_WINDOWS = 4096
#: At most this many draws.
MAX_NOISE_DRAWS = 16
#: The generator key that sets the further draws apart from the first (any fixed number).
NOISE_DRAW_KEY = 7919


def noise_draws(windows: int) -> int:
    """How many fresh-noise draws a trajectory of ``windows`` windows averages its noise factors over."""
    return int(np.clip(-(-NOISE_DRAW_WINDOWS // max(int(windows), 1)), 1, MAX_NOISE_DRAWS))


class _Noise:
    """Fresh noise of the estimated level for one trajectory, drawn in fixed sample blocks.

    The draws of sample block ``j`` come from the generator ``[seed, trajectory, channel, j]``,
    so any sample range is reproducible without drawing the whole trajectory at once (chunks of
    the accumulation overlap by their stencils, and a streamed trajectory never is whole).
    """

    def __init__(self, seed, idx, sx, su, sxi, n, m, block, samples=None, follow=None):
        self.key, self.scale, self.dims, self.block = (seed, idx), (sx, su, sxi), (n, m, 1), block
        self.samples = samples  # the trajectory's length: no draw draws more than it
        # ``(shares, mean squares)`` per channel group where some noise follows the signal (:meth:`profiled`)
        self.follow = follow
        self._cache = {}

    def _draws(self, j, draw=0):
        if (draw, j) not in self._cache:
            # chunks walk forwards, each from its stencil's first sample (in the block before its first): older
            # blocks are not asked for again. Kept, a 10⁶-sample trajectory's draws held 40 MB (issue 32).
            for old in [dj for dj in self._cache if dj[1] < j - 1]:
                del self._cache[old]
            # the first draw keeps its generators; the further ones (:func:`noise_draws`) have their own
            key = [*self.key] if draw == 0 else [*self.key, NOISE_DRAW_KEY, draw]
            # no more than the trajectory holds: a generator's first draws do not depend on how many follow, so the
            # first draw's values are those of a whole block (at a 10³-sample trajectory, a 40960-sample block's
            # draws were a fifth of the certificate's further pairs' CPU)
            size = self.block if self.samples is None else min(self.block, self.samples - j * self.block)
            self._cache[(draw, j)] = [np.random.default_rng([*key, c, j]).standard_normal((size, d))
                                      for c, d in enumerate(self.dims)]
        return self._cache[(draw, j)]

    def noise(self, lo: int, hi: int, draw: int = 0):
        """``(eX, eU, exi)``: the noise of samples ``lo .. hi-1`` (already scaled) in draw ``draw``."""
        # each block's draws scaled straight into the result: one pass, not a concatenation and then a product
        out = [np.empty((hi - lo, d)) for d in self.dims]
        for j in range(lo // self.block, (hi - 1) // self.block + 1):
            a, b = max(lo, j * self.block) - j * self.block, min(hi, (j + 1) * self.block) - j * self.block
            at = j * self.block + a - lo
            for c, D in enumerate(self._draws(j, draw)):
                np.multiply(D[a:b], self.scale[c], out=out[c][at:at + b - a])
        return out[0], out[1], out[2][:, 0]

    def profiled(self, drawn, X, W, xi):
        """``drawn`` (:meth:`noise`) with each sample's level following its signal where the data's does.

        ``X``, ``W`` and ``xi`` are the data at the same samples (``W`` the recorded input ``U``: its
        sensor's error follows it, not the expert's share ``U - V``). A channel whose noise has
        the share ``f`` of its variance following its signal (``NoiseModel.follow``) gets the level
        ``σ √(1 - f + f y² / ȳ²)`` at a sample of value ``y`` (``ȳ²`` its mean square over the trajectory):
        the same RMS, but where the data's noise is. White channels (``f = 0``) are left as drawn.
        """
        if self.follow is None:
            return drawn
        out = list(drawn)
        for c, (Y, (f, ms)) in enumerate(zip((X, W, xi), self.follow)):
            f = np.atleast_1d(f)
            if Y is None or not np.any(f > 0):
                continue
            y2 = np.square(Y if Y.ndim == 2 else Y[:, None])
            w = np.sqrt(1.0 - f + f * np.where(np.isfinite(y2), y2, 0.0) / np.maximum(np.atleast_1d(ms), 1e-300))
            out[c] = drawn[c] * (w if drawn[c].ndim == 2 else w[:, 0])
        return tuple(out)


def compute_statistics(dataset: Dataset, window: int | None = None, *, target_blocks: int = TARGET_BLOCKS,
                       rule: str = "auto", seed: int = 0, noise=None, progress=None, hold: str = "auto",
                       point: bool = False, draws: int | None = None, perturbed: bool = True) -> Statistics:
    """Block statistics of an in-memory dataset (see the module notes).

    The rows are built and reduced chunk by chunk (:data:`CHUNK_WINDOWS` windows and their
    samples at a time, the data with fresh noise likewise): beside the data, the memory of the
    accumulation does not grow with the number of samples.

    Parameters
    ----------
    dataset : Dataset
    window : int, optional
        Sample intervals per window (default 10 in continuous time, 1 in discrete time).
    target_blocks : int
        Blocks aimed at over the whole dataset.
    rule : {"auto", "boole", "simpson", "cubic", "trapezoid"}
        Quadrature rule of a smooth input in continuous time.
    seed : int
        Seeds the noise re-injection (independent streams per trajectory, channel and sample block).
    noise : NoiseModel, optional
        The data's noise (estimated from the data when not given).
    progress : callable(done, total), optional
        Called after every chunk with the samples done so far.
    hold : {"auto", "smooth", "foh", "zoh"}
        How the input moved between samples (:mod:`ioc.statistics.hold`): a held input's rows
        come from its exact rule; ``"auto"`` decides from the data (``Statistics.hold`` says how).
        Discrete-time data are ``"zoh"`` (any other but ``"auto"`` is an InputError).
    point : bool
        Also fold the rows of the certificate's operating-point check (``Statistics.point_rows``,
        :func:`ioc.statistics.offset.point_check`) from the same window integrals, where its windows
        and rule are these (``rule="auto"``; one step per window in discrete time).
    draws : int, optional
        Fresh-noise draws behind ``windows_noise`` and ``utility_noise`` (default :func:`noise_draws`):
        statistics wanted only for their perturbed totals (the certificate's further antithetic pairs)
        need the first draw alone, at a fraction of the CPU.
    perturbed : bool
        Also fold the fresh draw's perturbed totals (:data:`PERTURBED_TOTALS` and the totals read off them),
        which only the certificate, the uncertainty, an identified system's bias and hippocampal's tolerances
        read. With False only ``gain_noise`` of them is built (every method's rank decisions read the
        re-noised gain), the others are None; every other factor is the same to the bit.

    Raises
    ------
    InputError
        A window, rule or hold the data do not allow.
    """
    return _accumulate(dataset, window, target_blocks, rule, seed, noise, progress, hold, point, draws,
                       perturbed=perturbed)


#: The totals a fresh draw sets (:func:`perturbed_totals`): the fit's rows with the draw added and with it negated.
PERTURBED_TOTALS = ("windows_renoised", "linear_renoised", "policy_renoised", "specification_renoised",
                    "windows_antithetic", "linear_antithetic", "policy_antithetic", "specification_antithetic")


def perturbed_totals(dataset: Dataset, window: int, *, seed: int, noise, hold: str = "auto") -> dict:
    """The statistics' totals of another fresh draw: what :meth:`Statistics.perturbed` reads, and nothing else.

    ``{name: factor}`` for :data:`PERTURBED_TOTALS` and the totals read off their columns (``gain_noise``,
    ``utility_renoised`` and their antithetic copies), to the bit those of
    ``compute_statistics(dataset, window, seed=seed, noise=noise, hold=hold)``, but without the data's own
    rows, their block factors and the noise's differences (which do not depend on the draw): the
    certificate's further antithetic pairs, where those were two thirds of the pairs' CPU.

    Parameters
    ----------
    dataset : Dataset
        In memory.
    window : int
        Sample intervals per window.
    seed : int
        Seeds the draw (as :func:`compute_statistics`'s).
    noise : NoiseModel
        The data's noise (the fit's estimate: the draw's level).
    hold : {"auto", "smooth", "foh", "zoh"}
        As :func:`compute_statistics`'s.
    """
    return _accumulate(dataset, window, TARGET_BLOCKS, "auto", seed, noise, None, hold, False, 1, perturbed_only=True)


def _accumulate(dataset, window, target_blocks, rule, seed, noise, progress, hold, point, draws,
                perturbed_only=False, perturbed=True):
    """:func:`compute_statistics`; with ``perturbed_only``, :func:`perturbed_totals`."""
    discrete = dataset.is_discrete
    L = int(window or (1 if discrete else DEFAULT_WINDOW))
    if L < (1 if discrete else MIN_WINDOW):
        raise InputError(f"window must be at least {1 if discrete else MIN_WINDOW} sample intervals, got {L}")
    if not discrete:
        check_rule(rule, L)
    n, m = dataset.n, dataset.m
    counts = np.array([(tr.k - 1) // L for tr in dataset])
    for idx, (tr, w) in enumerate(zip(dataset, counts)):
        if w == 0:
            raise InputError(f"trajectory {tr.name or idx} has {tr.k} samples, fewer than one window of {L} intervals")
    acc = StatisticsAccumulator(n, m, discrete, L, seed, draws=draws, perturbed=perturbed,
                                perturbed_only=perturbed_only)
    if point and rule == "auto" and point_window(discrete, L) == L:
        acc.point = PointRowsFolder(counts, L, n, m)
    total = dataset.n_samples
    with one_blas_thread():
        held, hold_info = dataset_hold(dataset, hold, rule)
        # a second thread only on an idle core, and only where the data's half has rows to build
        threaded = not perturbed_only and dataset.n_samples >= THREADED_SAMPLES and capacity() >= 2
        with _FreshRows(acc, dataset, noise, threaded=threaded) as fresh:
            fresh.model_bounds()
            for idx, (tr, edges) in enumerate(zip(dataset, block_bounds(counts, target_blocks))):
                r = held_rule(held, choose_rule(tr, L, rule, discrete))
                acc.trajectory(idx, tr, edges, r, fresh, progress, total)
        return acc.finish(dataset.dt, fresh.noise, dataset.n_samples, dataset.has_probe, [tr.name for tr in dataset],
                          hold_info)


@dataclass
class _Columns:
    """A block's factor read off another's columns (:attr:`StatisticsAccumulator._DERIVED`), as a folder has it."""

    factor: np.ndarray
    rows: int


def _rows(blocks: tuple, a: int, b: int) -> tuple:
    """Rows ``a:b`` of the rows given as a tuple of column blocks (views)."""
    return tuple(P[a:b] for P in blocks)


@dataclass
class _Chunk:
    """What the fresh-noise half of a chunk needs from its data half (:meth:`StatisticsAccumulator.data_rows`)."""

    state: dict  # the trajectory's (``StatisticsAccumulator.begin``)
    arrays: tuple  # t, X, U, V, xi holding samples from ``off``
    off: int
    start: int
    count: int
    weights: dict
    F: np.ndarray
    lin: np.ndarray
    U_rows: np.ndarray | None


#: Samples from which :func:`compute_statistics` folds the fresh-noise rows on a second thread
#: (:class:`_FreshRows`), where a core is idle beside this one (:func:`~ioc.core.parallel.capacity`);
#: below, the thread's hand-overs cost more than they save (design §6.6), and on a busy machine the
#: two halves only take turns on the same cores.
THREADED_SAMPLES = 50_000


class _FreshRows:
    """The fresh-noise half of the accumulation, on a second thread (a context manager).

    The data's rows of a chunk do not depend on the noise; their fresh-noise copy does. So the
    main thread builds and folds the data's rows while this thread estimates the noise (when it
    is not given: the divided differences here, the model bounds on the main thread first, see
    :func:`ioc.noise.estimate_noise`) and then, chunk by chunk as handed over, builds and folds
    the fresh-noise rows. The two halves fold into disjoint factors, each in chunk order, so the
    statistics are those of the sequential accumulation to the bit; on two cores the fit takes
    about the time of the larger half. (LAPACK's QR and numpy's array loops run without the
    interpreter lock.) With ``threaded=False`` both halves run on the calling thread, in turn.
    """

    def __init__(self, acc, dataset, noise, threaded=True):
        import queue
        from concurrent.futures import Future

        self.acc, self.dataset, self.noise, self.threaded = acc, dataset, noise, threaded
        self.queue, self.error = queue.Queue(maxsize=4), None  # a few chunks ahead: bounded memory
        self.bounds = Future()

    def model_bounds(self):
        """The noise estimate's model bounds, computed on this (the main) thread, when the noise is estimated."""

        if self.threaded and self.noise is None:
            try:
                self.bounds.set_result(model_bounds(self.dataset))
            except BaseException as exc:
                self.bounds.set_exception(exc)
                raise

    def __enter__(self):

        if not self.threaded:  # all on this thread, in the sequential order
            if self.noise is None:
                self.noise = estimate_noise(self.dataset)
            return self
        self.thread = threading.Thread(target=self._run, name="ioc-fresh-rows", daemon=True)
        self.thread.start()
        return self

    def fold(self, chunk):
        c = chunk.state
        if c["fresh"] is None:
            i, nz = c["idx"], self.noise
            sxi = nz.xi[i] if self.dataset[i].xi is not None else 0.0
            follow = None
            if nz.follow is not None and any(np.any(np.asarray(f[i]) > 0) for f in nz.follow):
                rx, _, rxi = _channel_rms(self.dataset[i])
                ru = np.sqrt(np.mean(np.square(self.dataset[i].U), axis=0))  # the recorded input's, as profiled
                follow = tuple((f[i], r ** 2) for f, r in zip(nz.follow, (rx, ru, 0.0 if rxi is None else rxi)))
            c["fresh"] = self.acc.fresh_noise(i, nz.x[i], nz.u[i], sxi, c["k"], follow)
        self.acc.fresh_rows(chunk)

    def put(self, chunk):
        if not self.threaded:
            return self.fold(chunk)
        if self.error is not None:
            self.queue.put(None)
            self.thread.join()
            raise self.error
        self.queue.put(chunk)

    def _run(self):

        try:
            with one_blas_thread():
                if self.noise is None:
                    self.noise = capped(differences(self.dataset), self.bounds.result(), follow_shares(self.dataset))
                while (chunk := self.queue.get()) is not None:
                    self.fold(chunk)
        except BaseException as exc:  # noqa: BLE001 - re-raised on the main thread
            self.error = exc
            while self.queue.get() is not None:  # let the main thread finish handing over
                pass

    def __exit__(self, kind, exc, tb):
        if not self.threaded:
            return False
        self.queue.put(None)
        self.thread.join()
        if self.error is not None and kind is None:
            raise self.error
        return False


class StatisticsAccumulator:
    """The factors of :class:`Statistics`, folded chunk by chunk (see :func:`compute_statistics`).

    A trajectory is announced with :meth:`begin` (its sample count, blocks, rule and noise) and
    then fed in order, whole (:meth:`trajectory`) or in stretches of any size (:meth:`feed`, a
    streamed file): the rows of a chunk of windows are built once its samples (and the stencils'
    three beyond) have arrived. Two accumulators over disjoint trajectories :meth:`merge` (the
    blocks are concatenated, the running factors folded): a Dask partition's statistics.
    """

    _TOTALS = ("windows_noise", "windows_quad", "windows_corrected", "windows_renoised", "utility_noise",
               "linear", "linear_noise", "linear_quad", "linear_renoised", "linear_corrected", "policy_renoised",
               "specification_renoised", "policy_antithetic", "specification_antithetic", "windows_antithetic",
               "linear_antithetic")
    #: Factors read off others' columns, never folded themselves: the gain rows ``[X, U - V]`` are columns of
    #: the policy rows ``[X, V, X∘X∘X, U - V]``, the utility rows ``[Fx, Fu, -ξ]`` of the specification rows
    #: ``[Fx, Fu, X⊗U, X, U, -ξ]`` on the same samples (``R'R = M'M``: the factor of some of ``M``'s columns
    #: is that of the same columns of ``R``), with the data, with fresh noise and with it negated.
    _DERIVED = {"gain": "policy", "utility": "specification", "gain_noise": "policy_renoised",
                "gain_antithetic": "policy_antithetic", "utility_renoised": "specification_renoised",
                "utility_antithetic": "specification_antithetic"}

    def __init__(self, n, m, discrete, L, seed, *, draws=None, perturbed=True, perturbed_only=False):
        self.n, self.m, self.L, self.seed, self.discrete = n, m, L, seed, bool(discrete)
        self.draws = draws  # the fresh-noise draws of the noise factors (None: noise_draws of each trajectory)
        self.perturbed_only = perturbed_only  # the fresh draw's totals alone (:func:`perturbed_totals`)
        # the fresh draw's totals at all (False: of them, the re-noised gain's alone)
        self.perturbed = bool(perturbed) or perturbed_only
        self.d = 2 * vech_size(n) + n * m + (vech_size(m) if discrete else 0)
        self.du = vech_size(n) + vech_size(m) + 1
        cols = {"windows": self.d, "utility": self.du, "gain": n + m, "linear": 2 * n + m,
                "policy": 2 * (n + m), "specification": self.du + n * m + n + m}
        self.tot = {k: Folder(cols[k.split("_")[0]]) for k in self._TOTALS}
        self.blocks = {"windows": [], "linear": [], "policy": [], "specification": []}
        self.cols = cols
        self.rules, self.block_traj, self.block_expl, self.block_first = set(), [], [], []
        self.util_expl, self.util_count, self.util_zero, self.util_inputs = 0, 0, True, False
        self.samples_done = 0
        self.cur = None
        self.point = None  # the operating-point check's rows (compute_statistics(point=True))

    def merge(self, other: StatisticsAccumulator) -> StatisticsAccumulator:
        """Fold ``other`` (later trajectories) into this accumulator."""
        for k in self.tot:
            self.tot[k].R = fold(self.tot[k].R, other.tot[k].R)
            self.tot[k].rows += other.tot[k].rows
        for k in self.blocks:
            self.blocks[k] += other.blocks[k]
        self.rules |= other.rules
        self.block_traj += other.block_traj
        self.block_expl += other.block_expl
        self.block_first += other.block_first
        self.util_expl += other.util_expl
        self.util_count += other.util_count
        self.util_zero &= other.util_zero
        self.util_inputs |= other.util_inputs
        self.samples_done += other.samples_done
        return self

    def begin(self, idx, k, edges, r, sx, su, sxi, exploratory):
        """Announce trajectory ``idx``: ``k`` samples, block edges (windows), rule, noise levels (``None``: later)."""
        L = self.L
        alt, factor, exact = alternative_rule(r, L)
        self.rules.add(rule_name(r))
        first_block = len(self.blocks["windows"])
        for edge in edges[:-1]:
            for kind in self.blocks:
                self.blocks[kind].append(Folder(self.cols[kind]))
            self.block_traj.append(idx)
            self.block_expl.append(exploratory)
            self.block_first.append(int(edge) * L)  # a block's samples run from its first window's start
        self.cur = dict(k=int(k), edges=np.asarray(edges), w=int(edges[-1]), r=r, alt=alt, factor=factor,
                        exact=exact, first_block=first_block, exploratory=exploratory, next=0, buf=None, idx=idx,
                        fresh=None if sx is None else self.fresh_noise(idx, sx, su, sxi, k))

    def fresh_noise(self, idx, sx, su, sxi, samples=None, follow=None) -> _Noise:
        """The fresh-noise generator of trajectory ``idx`` (``samples`` long, when known) at the given levels
        (``follow``: :class:`_Noise`'s, where some of the noise follows the signal)."""
        return _Noise(self.seed, idx, sx, su, sxi, self.n, self.m, CHUNK_WINDOWS * self.L, samples, follow)

    def trajectory(self, idx, tr, edges, r, fresh: _FreshRows, progress=None, total=None):
        """A whole in-memory trajectory (chunk by chunk, each chunk's samples copied into contiguous arrays).

        The data's rows are folded here, their fresh-noise copy by ``fresh`` (its noise levels too).
        """
        self.begin(idx, tr.k, edges, r, None, None, None, tr.is_exploratory)
        c = self.cur
        arrays = (tr.t, tr.X, tr.U, tr.V, tr.xi)
        for start in range(0, c["w"], CHUNK_WINDOWS):
            count = min(c["w"], start + CHUNK_WINDOWS) - start
            # the chunk's samples (stencils included) copied once into contiguous arrays: a read CSV's columns are
            # strided views of its table, and every row product and sparse product would copy or stride them
            lo, hi = segment_span(c["k"], self.L, start, count)
            hi = c["k"] if start + count >= c["w"] else hi  # the last chunk's samples run to the trajectory's end
            part = [None if a is None else np.ascontiguousarray(a[lo:hi]) for a in arrays]
            fresh.put(self.data_rows(*part, lo, start, count))
            if progress is not None:
                progress(self.samples_done, total)

    def feed(self, t, X, U, V, xi):
        """The next samples of the announced trajectory (``V``, ``xi`` None when absent)."""
        c = self.cur
        parts = [t, X, U, V, xi]
        if c["buf"] is not None:
            off, old = c["buf"]
            parts = [None if a is None else np.concatenate([b, a]) for a, b in zip(parts, old)]
        else:
            off = 0
        have = off + parts[0].shape[0]
        L, w = self.L, c["w"]
        while c["next"] < w:
            start = c["next"]
            count = min(w, start + CHUNK_WINDOWS) - start
            last = start + count >= w
            need = c["k"] if last else min((start + count) * L + 3, c["k"])
            if have < need:
                break
            self._chunk(*parts, off, start, count)
            c["next"] = start + count
            if c["next"] < w:  # keep what the next chunk reads: from its stencil's first sample
                keep = max(c["next"] * L - 2, 0) - off
                parts = [None if a is None else a[keep:] for a in parts]
                off += keep
        c["buf"] = None if c["next"] >= w else (off, parts)

    def end(self):
        """The announced trajectory is complete (all its samples fed)."""
        c = self.cur
        if c["next"] < c["w"]:
            raise InputError(f"a streamed trajectory ended after {c['buf'][0] + c['buf'][1][0].shape[0]} of its "
                             f"{c['k']} samples")
        self.cur = None

    def _chunk(self, t, X, U, V, xi, off, start, count):
        """Windows ``start .. start+count`` and their samples; the arrays hold samples from ``off``."""
        self.fresh_rows(self.data_rows(t, X, U, V, xi, off, start, count))

    def data_rows(self, t, X, U, V, xi, off, start, count) -> _Chunk:
        """The data's half of :meth:`_chunk`: its rows folded; what the fresh-noise half needs, returned."""
        c, L = self.cur, self.L
        if self.perturbed_only:  # the fresh half builds its own quadrature weights (the same: they read the grid)
            return _Chunk(c, (t, X, U, V, xi), off, start, count, {}, None, None, None)
        r, alt, k, w, edges = c["r"], c["alt"], c["k"], c["w"], c["edges"]
        names = (r,) if alt is None else (r, alt)
        weights = {}  # the quadrature weights, built once for the data and for its fresh-noise copy
        feats = segment_features(t, X, U, L, names, start, count, offset=off, k=k, weights=weights, V=V)
        F, lin = feats[r]
        tot = self.tot
        tot["linear"].add(lin)
        if alt is not None:
            Fa, lina = feats[alt]
            Eq = c["factor"] * (Fa - F)  # the estimated (signed) quadrature error of the rows
            tot["windows_quad"].add(Eq)
            tot["windows_corrected"].add(F - Eq if c["exact"] else F)
            Eql = c["factor"] * (lina - lin)
            tot["linear_quad"].add(Eql)
            tot["linear_corrected"].add(lin - Eql if c["exact"] else lin)
        else:
            tot["windows_corrected"].add(F)
            tot["linear_corrected"].add(lin)
        if self.point is not None:  # the same integrals, the same correction
            if self.discrete:
                T = np.full(count, float(L))
            else:
                T = t[np.arange(start + 1, start + count + 1) * L - off] - t[np.arange(start, start + count) * L - off]
            self.point.windows(c["idx"], start, lin, lin - Eql if alt is not None and c["exact"] else lin, T)
        cuts = np.unique(np.clip(edges, start, start + count))
        first_block = c["first_block"]
        for b0, b1 in zip(cuts[:-1], cuts[1:]):
            blk = first_block + int(np.searchsorted(edges, b0, side="right")) - 1
            self.blocks["windows"][blk].add(F[b0 - start:b1 - start])
            self.blocks["linear"][blk].add(lin[b0 - start:b1 - start])
        # samples of this chunk: from its first window's start to the next chunk's first sample
        s0, s1 = start * L, ((start + count) * L if start + count < w else k)
        cut = slice(s0 - off, s1 - off)
        Vc = None if V is None else V[cut]
        # the gain rows [X, U - V] are read off the policy rows' columns: formed only for the operating point
        Z, U_rows, mask = sample_rows(X[cut], U[cut], Vc, None if xi is None else xi[cut], gain=self.point is not None)
        if self.point is not None:
            self.point.samples(c["idx"], s0, Z[:, :self.n], Z[:, self.n:])
        P_rows, S_rows = specification_rows(X[cut], U[cut], Vc, U_rows, mask, blocks=True)
        if U_rows is not None:
            self.util_zero &= not np.any(U_rows[:, -1])
            self.util_inputs |= bool(np.any(U_rows[:, vech_size(self.n):-1]))
            self.util_count += U_rows.shape[0]
            self.util_expl += U_rows.shape[0] if c["exploratory"] else 0
            where = np.cumsum(mask)  # utility rows up to each sample
        # sample blocks: a block's samples run from its first window's start to the next block's
        sb = np.clip(np.where(edges < w, edges * L, k), s0, s1)
        for b in range(len(edges) - 1):
            a, e = int(sb[b]), int(sb[b + 1])
            if e <= a:
                continue
            self.blocks["policy"][first_block + b].add(_rows(P_rows, a - s0, e - s0))  # the gain rows' too
            if U_rows is not None and U_rows.shape[0]:
                ua = int(where[a - s0 - 1]) if a > s0 else 0
                self.blocks["specification"][first_block + b].add(_rows(S_rows, ua, int(where[e - s0 - 1])))
        self.samples_done += s1 - s0
        return _Chunk(c, (t, X, U, V, xi), off, start, count, weights, F, lin, U_rows)

    def fresh_rows(self, chunk: _Chunk):
        """The fresh-noise half of :meth:`_chunk`: the rows of the data with fresh noise, and their differences."""
        c, L = chunk.state, self.L
        t, X, U, V, xi = chunk.arrays
        r, k, w, fresh, off, start, count = c["r"], c["k"], c["w"], c["fresh"], chunk.off, chunk.start, chunk.count
        tot = self.tot
        lo, hi = segment_span(k, L, start, count)
        s0, s1 = start * L, ((start + count) * L if start + count < w else k)
        def signal(a, b):  # the data at samples a .. b-1, which the fresh noise's level follows where the data's does
            if fresh.follow is None:
                return None, None, None
            sl = slice(a - off, b - off)
            return X[sl], U[sl], None if xi is None else xi[sl]

        # one draw over the windows' samples and the sample rows' (s0 .. s1 lies inside, save the last chunk's tail)
        drawn = fresh.profiled(fresh.noise(lo, max(hi, s1)), *signal(lo, max(hi, s1)))
        eX, eU = (e[:hi - lo] for e in drawn[:2])
        sl = slice(lo - off, hi - off)
        Fn, linn = segment_features(t[sl], X[sl] + eX, U[sl] + eU, L, (r,), start, count, offset=lo, k=k,
                                    weights=chunk.weights, V=None if V is None else V[sl])[r]
        only = self.perturbed_only  # the noise's differences from the data's rows are not asked for
        draws = 1 if only else noise_draws(w) if self.draws is None else int(self.draws)
        # windows_noise, utility_noise: the mean square over the draws (each draw's rows over √draws)
        extra_rows = []
        for d in range(1, draws):
            eXd, eUd, _ = fresh.profiled(fresh.noise(lo, hi, d), *signal(lo, hi))
            Fd, _ = segment_features(t[sl], X[sl] + eXd, U[sl] + eUd, L, (r,), start, count, offset=lo, k=k,
                                     weights=chunk.weights, V=None if V is None else V[sl])[r]
            extra_rows.append(Fd - chunk.F)
        if not only:
            tot["windows_noise"].add(np.vstack([Fn - chunk.F] + extra_rows) / np.sqrt(draws) if extra_rows
                                     else Fn - chunk.F)
            tot["linear_noise"].add(linn - chunk.lin)
        del extra_rows
        full = self.perturbed  # else of the draw's totals only the policy rows' (the re-noised gain's)
        if full:
            tot["windows_renoised"].add(Fn)
            tot["linear_renoised"].add(linn)
            # the same draw negated (an antithetic pair: the pair's mean change is the noise's bias, see below)
            Fa, lina = segment_features(t[sl], X[sl] - eX, U[sl] - eU, L, (r,), start, count, offset=lo, k=k,
                                        weights=chunk.weights, V=None if V is None else V[sl])[r]
            tot["windows_antithetic"].add(Fa)
            tot["linear_antithetic"].add(lina)
        eX, eU, exi = (e[s0 - lo:s1 - lo] for e in drawn)
        cut = slice(s0 - off, s1 - off)
        xic = None if xi is None else xi[cut]
        Xn, Unoisy, Vc = X[cut] + eX, U[cut] + eU, None if V is None else V[cut]
        Un, mask = sample_rows(Xn, Unoisy, Vc, None if xic is None else xic + exi, gain=False)[1:]
        Pn, Sn = specification_rows(Xn, Unoisy, Vc, Un if full else None, mask, blocks=True)
        tot["policy_renoised"].add(Pn)
        if full:
            # the same draw negated: the pair's mean change keeps the noise's second-order (bias) effect and
            # cancels its first-order (random) one, so the tests' allowance hardly depends on the draw
            Xa, Ua = X[cut] - eX, U[cut] - eU
            Una = sample_rows(Xa, Ua, Vc, None if xic is None else xic - exi, gain=False)[1]
            Pa, Sa = specification_rows(Xa, Ua, Vc, Una, mask, blocks=True)
            tot["policy_antithetic"].add(Pa)
            if Sn is not None:
                tot["specification_renoised"].add(Sn)
                tot["specification_antithetic"].add(Sa)
        if chunk.U_rows is not None and not only:
            rows = [Un - chunk.U_rows]
            for d in range(1, draws):
                eXd, eUd, exid = fresh.profiled(fresh.noise(s0, s1, d), *signal(s0, s1))
                Und = sample_rows(X[cut] + eXd, U[cut] + eUd, Vc, None if xic is None else xic + exid, gain=False)[1]
                rows.append(Und - chunk.U_rows)
            tot["utility_noise"].add(np.vstack(rows) / np.sqrt(draws) if draws > 1 else rows[0])

    def finish(self, dt, noise, samples, has_probe, names, hold=None) -> Statistics:
        """The statistics (with :attr:`perturbed_only`, the dict of :func:`perturbed_totals`)."""
        only = self.perturbed_only
        if not only:
            check_utility(self.util_count, self.util_zero, self.util_inputs)
        f = {} if only else {k: _block_factors(v, self.cols[k]) for k, v in self.blocks.items()}
        t = {k: v.factor for k, v in self.tot.items() if not only or k in PERTURBED_TOTALS}
        if not self.perturbed:  # not folded: None, not an empty factor (a fit reading one would read no rows)
            t.update({k: None for k in PERTURBED_TOTALS if k != "policy_renoised"})
        n, m, du = self.n, self.m, self.du
        # the columns [X, U - V] of [X, V, X∘X∘X, U - V] and [Fx, Fu, -ξ] of [Fx, Fu, X⊗U, X, U, -ξ]
        sel = {"policy": np.r_[0:n, 2 * n + m:2 * (n + m)],
               "specification": np.r_[0:du - 1, self.cols["specification"] - 1]}
        for kind, source in self._DERIVED.items():
            cols = sel[source.split("_")[0]]
            if only and kind in ("gain", "utility"):
                continue
            if kind in ("gain", "utility"):
                f[kind] = _block_factors([_Columns(qr_factor(R[:, cols], cols.size), rows)
                                          for R, rows in zip(f[source].blocks, f[source].rows)], cols.size)
            else:
                t[kind] = None if t[source] is None else qr_factor(t[source][:, cols], cols.size)
        if only:
            return t
        return Statistics(
            n=self.n, m=self.m, dt=dt, window=self.L, rule=next(iter(self.rules)) if len(self.rules) == 1 else "mixed",
            windows=f["windows"], utility=f["utility"], gain=f["gain"], linear_factors=f["linear"],
            policy=f["policy"], specification=f["specification"], **t,
            block_trajectory=np.array(self.block_traj, int), block_exploratory=np.array(self.block_expl, bool),
            block_first_sample=np.array(self.block_first, int), noise=noise, samples=samples,
            exploratory_utility=self.util_expl, has_probe=has_probe,
            trajectory_names=names, hold=dict(hold or {}),
            point_rows=None if self.point is None else self.point.result())
