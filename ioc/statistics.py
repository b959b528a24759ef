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
  (:func:`ioc.moments.alternative_rule`), and ``windows_corrected`` (the rows plus that error);
- the system-check rows ``[Ix, Iu, dx]`` (continuous) or ``[x_k, u_k, x_{k+1}]`` (discrete).
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .linalg import canonical_factor, qr_reduce, vech_size
from .model import MIN_WINDOW, Dataset, TrajectorySet
from .moments import (
    DEFAULT_WINDOW,
    alternative_rule,
    check_rule,
    check_utility,
    choose_rule,
    sample_rows,
    segment_features,
    segment_span,
    trajectory_rule,
)

__all__ = ["Statistics", "BlockFactors", "compute_statistics", "one_blas_thread", "TARGET_BLOCKS"]

#: Blocks per dataset aimed at: enough for a sandwich or a bootstrap over blocks, few enough that
#: every block holds many windows.
TARGET_BLOCKS = 48


def _qr(M: np.ndarray, cols: int) -> np.ndarray:
    """Upper-triangular factor of the rows ``M`` (``min(rows, cols) × cols``)."""
    if M.shape[0] == 0:
        return np.zeros((0, cols))
    return canonical_factor(np.linalg.qr(M, mode="r"))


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
            prefix.append(_qr(np.vstack([prefix[-1], self.blocks[b]]), self.d))
        for b in range(B - 1, -1, -1):
            suffix[b] = _qr(np.vstack([suffix[b + 1], self.blocks[b]]), self.d)
        return [_qr(np.vstack([prefix[b], suffix[b + 1]]), self.d) for b in range(B)]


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
    windows_renoised, utility_renoised, linear_renoised : ndarray
        Total factors of the rows recomputed with fresh noise (the certificate's perturbed fit).
    linear_corrected : ndarray
        The system-check rows with their estimated quadrature error removed.
    utility_noise, gain_noise : ndarray
        Factors of the rows' noise differences (utility) and of the re-noised gain rows.
    linear, linear_noise, linear_quad : ndarray
        System-check rows: the data's, the noise difference, the quadrature error.
    block_trajectory : ndarray of int
        Trajectory of every block.
    noise : NoiseModel
    exploratory_utility : int
        Utility samples on trajectories with a probe.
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
    windows_renoised: np.ndarray
    utility_renoised: np.ndarray
    linear_renoised: np.ndarray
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

    @property
    def discrete(self) -> bool:
        return self.dt is not None

    @property
    def blocks(self) -> int:
        return len(self.windows.blocks)

    @property
    def utility_count(self) -> int:
        return self.utility.count

    def reduced_utility(self):
        return self.utility.total if self.utility.count else None

    def perturbed(self, kind: str) -> Statistics:
        """The statistics as a fit sees them with the data perturbed (the certificate's second fit).

        ``"noise"``: every total factor recomputed from the data with fresh noise of the estimated
        level; ``"quadrature"``: the window rows with their estimated quadrature error removed.
        The block factors are kept (they serve the uncertainty, not a fit).
        """
        from dataclasses import replace

        def swap(f: BlockFactors, total):
            return BlockFactors(f.blocks, total, f.rows)

        if kind == "noise":
            return replace(self, windows=swap(self.windows, self.windows_renoised),
                           utility=swap(self.utility, self.utility_renoised), gain=swap(self.gain, self.gain_noise),
                           linear=self.linear_renoised)
        if kind == "quadrature":
            return replace(self, windows=swap(self.windows, self.windows_corrected), linear=self.linear_corrected)
        raise ValueError(f"unknown perturbation {kind!r}")


def _block_bounds(windows: np.ndarray, target: int) -> list:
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


_BLAS_LOCK = threading.Lock()
_BLAS_STATE = {"depth": 0, "saved": [], "controls": None}


def _openblas_controls() -> list:
    """``(get, set)`` thread-count functions of the OpenBLAS libraries loaded (numpy's, SciPy's); Linux only.

    SciPy's LAPACK is loaded first: the QRs run on it, and a library loaded after the scan
    would keep its threads (measured 40x slower folds on a loaded 2-core machine).
    """
    import ctypes

    import scipy.linalg.lapack  # noqa: F401

    try:
        with open("/proc/self/maps") as f:
            paths = sorted({line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line})
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for suffix in ("scipy_openblas_{}_num_threads64_", "scipy_openblas_{}_num_threads",
                       "openblas_{}_num_threads64_", "openblas_{}_num_threads"):
            get, put = getattr(lib, suffix.format("get"), None), getattr(lib, suffix.format("set"), None)
            if get is not None and put is not None:
                get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                out.append((get, put))
                break
    return out


@contextlib.contextmanager
def one_blas_thread():
    """Run OpenBLAS on one thread inside the block (restored after the outermost one).

    The accumulation is a long series of tall-skinny Householder QRs, which LAPACK does with
    matrix-vector products: OpenBLAS threads them, and its threads only wait on each other —
    measured 6-12x slower on 2 threads than on one on a loaded 2-core machine (issue 14).
    """
    with _BLAS_LOCK:
        st = _BLAS_STATE
        if st["depth"] == 0:
            if st["controls"] is None:
                st["controls"] = _openblas_controls()
            st["saved"] = [(put, get()) for get, put in st["controls"]]
            for put, _ in st["saved"]:
                put(1)
        st["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            st["depth"] -= 1
            if st["depth"] == 0:
                for put, k in st["saved"]:
                    put(k)


#: Rows per Householder QR: a few thousand rows of a few dozen columns stay in cache (about 2x faster
#: than one QR of ~10^5 rows, measured at 25 columns).
_FOLD_ROWS = 1 << 12


def _fold(R: np.ndarray, M) -> np.ndarray:
    """Triangular factor of the rows ``[R; M]`` (Householder QR, LAPACK's dgeqrf in place).

    ``M`` is an array or a tuple of column blocks (``[Z, Y]`` without forming it). The rows are
    copied once into a Fortran-ordered buffer that LAPACK overwrites: numpy's ``qr`` would copy
    a C-ordered block twice more and form the factor of each chunk apart.
    """
    from scipy.linalg import lapack

    parts = M if isinstance(M, tuple) else (M,)
    r, cols, rows = R.shape[0], R.shape[1], parts[0].shape[0]
    if rows == 0:
        return R
    buf = np.empty((r + rows, cols), order="F")
    buf[:r] = R
    c = 0
    for P in parts:
        buf[r:, c:c + P.shape[1]] = P
        c += P.shape[1]
    qr, _, _, info = lapack.dgeqrf(buf, overwrite_a=True)
    if info:
        raise np.linalg.LinAlgError(f"QR failed (dgeqrf info {info})")
    return np.triu(qr[:min(qr.shape[0], cols)])


class _Folder:
    """A running triangular factor of rows arriving in pieces (an array, or a tuple of column blocks)."""

    __slots__ = ("R", "rows")

    def __init__(self, cols: int):
        self.R = np.zeros((0, cols))
        self.rows = 0

    def add(self, M):
        parts = M if isinstance(M, tuple) else (M,)
        R, k = self.R, parts[0].shape[0]
        for i in range(0, k, _FOLD_ROWS):
            R = _fold(R, tuple(P[i:i + _FOLD_ROWS] for P in parts))
        self.R = R
        self.rows += k

    @property
    def factor(self) -> np.ndarray:
        return canonical_factor(self.R)


def _block_factors(blocks: list, cols: int) -> BlockFactors:
    """The blocks' factors and their total (the block factors folded in order, as they were formed)."""
    Rb = [f.factor for f in blocks]
    total = np.zeros((0, cols))
    for R in Rb:
        total = canonical_factor(_fold(total, R))
    return BlockFactors(Rb, total, np.array([f.rows for f in blocks], int))


class _Noise:
    """Fresh noise of the estimated level for one trajectory, drawn in fixed sample blocks.

    The draws of sample block ``j`` come from the generator ``[seed, trajectory, channel, j]``,
    so any sample range is reproducible without drawing the whole trajectory at once (chunks of
    the accumulation overlap by their stencils, and a streamed trajectory never is whole).
    """

    def __init__(self, seed, idx, sx, su, sxi, n, m, block):
        self.key, self.scale, self.dims, self.block = (seed, idx), (sx, su, sxi), (n, m, 1), block
        self._cache = {}

    def _draws(self, j):
        if j not in self._cache:
            if len(self._cache) > 3:  # chunks walk forwards: older blocks are never asked for again
                self._cache.pop(min(self._cache))
            self._cache[j] = [np.random.default_rng([*self.key, c, j]).standard_normal((self.block, d))
                              for c, d in enumerate(self.dims)]
        return self._cache[j]

    def noise(self, lo: int, hi: int):
        """``(eX, eU, exi)``: the noise of samples ``lo .. hi-1`` (already scaled)."""
        parts = [[], [], []]
        for j in range(lo // self.block, (hi - 1) // self.block + 1):
            a, b = max(lo, j * self.block) - j * self.block, min(hi, (j + 1) * self.block) - j * self.block
            for c, D in enumerate(self._draws(j)):
                parts[c].append(D[a:b])
        eX, eU, exi = (np.concatenate(p) if len(p) > 1 else p[0] for p in parts)
        return eX * self.scale[0], eU * self.scale[1], exi[:, 0] * self.scale[2]


def compute_statistics(dataset: Dataset, window: int | None = None, *, target_blocks: int = TARGET_BLOCKS,
                       rule: str = "auto", seed: int = 0, noise=None, progress=None) -> Statistics:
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
        Quadrature rule in continuous time.
    seed : int
        Seeds the noise re-injection (independent streams per trajectory, channel and sample block).
    noise : NoiseModel, optional
        The data's noise (estimated from the data when not given).
    progress : callable(done, total), optional
        Called after every chunk with the samples done so far.
    """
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
    acc = _StatisticsAccumulator(n, m, discrete, L, seed)
    total = dataset.n_samples
    with one_blas_thread():
        with _FreshRows(acc, dataset, noise, threaded=dataset.n_samples >= THREADED_SAMPLES) as fresh:
            fresh.model_bounds()
            for idx, (tr, edges) in enumerate(zip(dataset, _block_bounds(counts, target_blocks))):
                acc.trajectory(idx, tr, edges, choose_rule(tr, L, rule, discrete), fresh, progress, total)
        return acc.finish(dataset.dt, fresh.noise, dataset.n_samples, dataset.has_probe, [tr.name for tr in dataset])


@dataclass
class _Chunk:
    """What the fresh-noise half of a chunk needs from its data half (:meth:`_StatisticsAccumulator.data_rows`)."""

    state: dict  # the trajectory's (``_StatisticsAccumulator.begin``)
    arrays: tuple  # t, X, U, V, xi holding samples from ``off``
    off: int
    start: int
    count: int
    weights: dict
    F: np.ndarray
    lin: np.ndarray
    U_rows: np.ndarray | None


#: Samples from which :func:`compute_statistics` folds the fresh-noise rows on a second thread
#: (:class:`_FreshRows`); below, the thread's hand-overs cost more than they save (measured).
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
        from .noise import _model_bounds

        if self.threaded and self.noise is None:
            try:
                self.bounds.set_result(_model_bounds(self.dataset))
            except BaseException as exc:
                self.bounds.set_exception(exc)
                raise

    def __enter__(self):
        from .noise import estimate_noise

        if not self.threaded:  # all on this thread, in the sequential order
            if self.noise is None:
                self.noise = estimate_noise(self.dataset)
            return self
        self.thread = threading.Thread(target=self._run, name="ioc-fresh-rows", daemon=True)
        self.thread.start()
        return self

    def _fold(self, chunk):
        c = chunk.state
        if c["fresh"] is None:
            i, nz = c["idx"], self.noise
            sxi = nz.xi[i] if self.dataset[i].xi is not None else 0.0
            c["fresh"] = self.acc.fresh_noise(i, nz.x[i], nz.u[i], sxi)
        self.acc.fresh_rows(chunk)

    def put(self, chunk):
        if not self.threaded:
            return self._fold(chunk)
        if self.error is not None:
            self.queue.put(None)
            self.thread.join()
            raise self.error
        self.queue.put(chunk)

    def _run(self):
        from .noise import _capped, _differences

        try:
            with one_blas_thread():
                if self.noise is None:
                    self.noise = _capped(_differences(self.dataset), self.bounds.result())
                while (chunk := self.queue.get()) is not None:
                    self._fold(chunk)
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


class _StatisticsAccumulator:
    """The factors of :class:`Statistics`, folded chunk by chunk (see :func:`compute_statistics`).

    A trajectory is announced with :meth:`begin` (its sample count, blocks, rule and noise) and
    then fed in order, whole (:meth:`trajectory`) or in stretches of any size (:meth:`feed`, a
    streamed file): the rows of a chunk of windows are built once its samples (and the stencils'
    three beyond) have arrived. Two accumulators over disjoint trajectories :meth:`merge` (the
    blocks are concatenated, the running factors folded): a Dask partition's statistics.
    """

    _TOTALS = ("windows_noise", "windows_quad", "windows_corrected", "windows_renoised", "utility_noise",
               "utility_renoised", "gain_noise", "linear", "linear_noise", "linear_quad", "linear_renoised",
               "linear_corrected")

    def __init__(self, n, m, discrete, L, seed):
        self.n, self.m, self.L, self.seed = n, m, L, seed
        self.d = 2 * vech_size(n) + n * m + (vech_size(m) if discrete else 0)
        self.du = vech_size(n) + vech_size(m) + 1
        cols = {"windows": self.d, "utility": self.du, "gain": n + m, "linear": 2 * n + m}
        self.tot = {k: _Folder(cols[k.split("_")[0]]) for k in self._TOTALS}
        self.blocks = {"windows": [], "utility": [], "gain": []}
        self.cols = cols
        self.rules, self.block_traj, self.block_expl = set(), [], []
        self.util_expl, self.util_count, self.util_zero, self.util_inputs = 0, 0, True, False
        self.samples_done = 0
        self.cur = None

    def merge(self, other: _StatisticsAccumulator) -> _StatisticsAccumulator:
        """Fold ``other`` (later trajectories) into this accumulator."""
        for k in self.tot:
            self.tot[k].R = _fold(self.tot[k].R, other.tot[k].R)
            self.tot[k].rows += other.tot[k].rows
        for k in self.blocks:
            self.blocks[k] += other.blocks[k]
        self.rules |= other.rules
        self.block_traj += other.block_traj
        self.block_expl += other.block_expl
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
        self.rules.add(r)
        first_block = len(self.blocks["windows"])
        for _ in edges[:-1]:
            for kind in self.blocks:
                self.blocks[kind].append(_Folder(self.cols[kind]))
            self.block_traj.append(idx)
            self.block_expl.append(exploratory)
        self.cur = dict(k=int(k), edges=np.asarray(edges), w=int(edges[-1]), r=r, alt=alt, factor=factor,
                        exact=exact, first_block=first_block, exploratory=exploratory, next=0, buf=None, idx=idx,
                        fresh=None if sx is None else self.fresh_noise(idx, sx, su, sxi))

    def fresh_noise(self, idx, sx, su, sxi) -> _Noise:
        """The fresh-noise generator of trajectory ``idx`` at the given levels."""
        return _Noise(self.seed, idx, sx, su, sxi, self.n, self.m, CHUNK_WINDOWS * self.L)

    def trajectory(self, idx, tr, edges, r, fresh: _FreshRows, progress=None, total=None):
        """A whole in-memory trajectory (its arrays are read in place, chunk by chunk).

        The data's rows are folded here, their fresh-noise copy by ``fresh`` (its noise levels too).
        """
        self.begin(idx, tr.k, edges, r, None, None, None, tr.is_exploratory)
        c = self.cur
        for start in range(0, c["w"], CHUNK_WINDOWS):
            count = min(c["w"], start + CHUNK_WINDOWS) - start
            fresh.put(self.data_rows(tr.t, tr.X, tr.U, tr.V, tr.xi, 0, start, count))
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
        r, alt, k, w, edges = c["r"], c["alt"], c["k"], c["w"], c["edges"]
        names = (r,) if alt is None else (r, alt)
        weights = {}  # the quadrature weights, built once for the data and for its fresh-noise copy
        feats = segment_features(t, X, U, L, names, start, count, offset=off, k=k, weights=weights)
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
        cuts = np.unique(np.clip(edges, start, start + count))
        first_block = c["first_block"]
        for b0, b1 in zip(cuts[:-1], cuts[1:]):
            blk = first_block + int(np.searchsorted(edges, b0, side="right")) - 1
            self.blocks["windows"][blk].add(F[b0 - start:b1 - start])
        # samples of this chunk: from its first window's start to the next chunk's first sample
        s0, s1 = start * L, ((start + count) * L if start + count < w else k)
        cut = slice(s0 - off, s1 - off)
        Z, U_rows, mask = sample_rows(X[cut], U[cut], None if V is None else V[cut], None if xi is None else xi[cut])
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
            self.blocks["gain"][first_block + b].add(Z[a - s0:e - s0])
            if U_rows is not None and U_rows.shape[0]:
                ua = int(where[a - s0 - 1]) if a > s0 else 0
                self.blocks["utility"][first_block + b].add(U_rows[ua:int(where[e - s0 - 1])])
        self.samples_done += s1 - s0
        return _Chunk(c, (t, X, U, V, xi), off, start, count, weights, F, lin, U_rows)

    def fresh_rows(self, chunk: _Chunk):
        """The fresh-noise half of :meth:`_chunk`: the rows of the data with fresh noise, and their differences."""
        c, L = chunk.state, self.L
        t, X, U, V, xi = chunk.arrays
        r, k, w, fresh, off, start, count = c["r"], c["k"], c["w"], c["fresh"], chunk.off, chunk.start, chunk.count
        tot = self.tot
        lo, hi = segment_span(k, L, start, count)
        eX, eU, _ = fresh.noise(lo, hi)
        sl = slice(lo - off, hi - off)
        Fn, linn = segment_features(t[sl], X[sl] + eX, U[sl] + eU, L, (r,), start, count, offset=lo, k=k,
                                    weights=chunk.weights)[r]
        tot["windows_noise"].add(Fn - chunk.F)
        tot["windows_renoised"].add(Fn)
        tot["linear_noise"].add(linn - chunk.lin)
        tot["linear_renoised"].add(linn)
        s0, s1 = start * L, ((start + count) * L if start + count < w else k)
        eX, eU, exi = fresh.noise(s0, s1)
        cut = slice(s0 - off, s1 - off)
        xic = None if xi is None else xi[cut]
        Zn, Un, _ = sample_rows(X[cut] + eX, U[cut] + eU, None if V is None else V[cut],
                                None if xic is None else xic + exi)
        tot["gain_noise"].add(Zn)
        if chunk.U_rows is not None:
            tot["utility_noise"].add(Un - chunk.U_rows)
            tot["utility_renoised"].add(Un)

    def finish(self, dt, noise, samples, has_probe, names) -> Statistics:
        check_utility(self.util_count, self.util_zero, self.util_inputs)
        f = {k: _block_factors(v, self.cols[k]) for k, v in self.blocks.items()}
        t = {k: v.factor for k, v in self.tot.items()}
        return Statistics(
            n=self.n, m=self.m, dt=dt, window=self.L, rule=next(iter(self.rules)) if len(self.rules) == 1 else "mixed",
            windows=f["windows"], utility=f["utility"], gain=f["gain"], **t,
            block_trajectory=np.array(self.block_traj, int), block_exploratory=np.array(self.block_expl, bool),
            noise=noise, samples=samples, exploratory_utility=self.util_expl, has_probe=has_probe,
            trajectory_names=names)


def _reinject(tr, noise, idx, rngs):
    """``tr`` with fresh noise of the estimated level on X, U and ξ (one generator per channel)."""
    from .model import Trajectory

    X = tr.X + noise.x[idx] * rngs[0].standard_normal(tr.X.shape)
    U = tr.U + noise.u[idx] * rngs[1].standard_normal(tr.U.shape)
    xi = None if tr.xi is None else tr.xi + noise.xi[idx] * rngs[2].standard_normal(tr.xi.shape)
    return Trajectory(tr.t, X, U, tr.V, xi, name=tr.name)


# ---- streamed statistics: a log read in record batches, never whole (issue 14) --------------------

#: Methods that read the statistics only (no raw samples), so a streamed log serves them.
STATISTICS_METHODS = ("oneshot", "utility-ls", "sdp", "hippocampal")


class _Norm:
    """Per-column RMS of rows arriving in pieces, safe against over- and underflow (``scaling._rms``)."""

    def __init__(self, c):
        self.big, self.ssq, self.rows = np.zeros(c), np.zeros(c), 0

    def add(self, Y):
        if not Y.shape[0]:
            return
        big = np.maximum(self.big, np.abs(Y).max(axis=0))
        safe = np.where(np.isfinite(big) & (big > 0), big, 1.0)
        old = np.where(self.big > 0, self.big, 1.0)
        self.ssq = self.ssq * (np.where(self.big > 0, old / safe, 0.0)) ** 2 + np.sum((Y / safe) ** 2, axis=0)
        self.big, self.rows = big, self.rows + Y.shape[0]

    def merge(self, other):
        if other.rows:
            big = np.maximum(self.big, other.big)
            safe = np.where(big > 0, big, 1.0)
            self.ssq = (self.ssq * (np.where(self.big > 0, self.big / safe, 0.0)) ** 2
                        + other.ssq * (np.where(other.big > 0, other.big / safe, 0.0)) ** 2)
            self.big, self.rows = big, self.rows + other.rows
        return self

    @property
    def rms(self):
        safe = np.where(np.isfinite(self.big) & (self.big > 0), self.big, 1.0)
        return safe * np.sqrt(self.ssq / max(self.rows, 1))


@dataclass
class _TrajectorySurvey:
    """What the first pass learns of one trajectory (its samples are not kept)."""

    name: str
    source: str
    k: int = 0
    t_last: float = -np.inf
    dt_min: float = np.inf
    dt_max: float = -np.inf
    exploratory: bool = False
    utility: int = 0
    x: _Norm = None
    u: _Norm = None
    w: _Norm = None
    xi: _Norm = None
    xu_util: _Norm = None  # |x|², |u|² over the utility samples (the cost unit)

    @property
    def is_uniform(self) -> bool:
        return bool(self.dt_max - self.dt_min <= 1e-9 * max(abs(self.dt_min), abs(self.dt_max)))


class _Survey:
    """Pass one over a log: trajectories, sizes, grids, channel sizes and the noise regressions' factors."""

    def __init__(self):
        self.trajs, self.layout = {}, None
        self.gain_factor = self.utility_factor = None

    def add(self, tid, source, lay, t, X, U, V, xi):
        from .equations import utility_features

        n, m = X.shape[1], U.shape[1]
        if self.layout is None:
            self.layout = (n, m)
            self.gain_factor, self.utility_factor = _Folder(n + m), _Folder(vech_size(n) + vech_size(m) + 1)
        s = self.trajs.get(tid)
        if s is None:
            s = self.trajs[tid] = _TrajectorySurvey(tid, source, x=_Norm(n), u=_Norm(m), w=_Norm(m), xi=_Norm(1),
                                                     xu_util=_Norm(n + m))
        steps = np.diff(np.concatenate([[s.t_last], t]) if s.k else t)
        if steps.size and not np.all(steps > 0):
            bad = int(np.argmax(~(steps > 0)))
            raise InputError(f"{source}: t is not strictly increasing within trajectory {tid!r} (sample "
                             f"{s.k + bad + (1 if s.k else 1)} of it)")
        inner = np.diff(t) if s.k == 0 else steps
        if inner.size:
            s.dt_min, s.dt_max = min(s.dt_min, float(inner.min())), max(s.dt_max, float(inner.max()))
        s.k += t.size
        s.t_last = float(t[-1])
        W = U if V is None else U - V
        s.exploratory |= V is not None and bool(np.any(V != 0))
        s.x.add(X)
        s.u.add(U)
        s.w.add(W)
        self.gain_factor.add(np.hstack([X, W]))
        if xi is not None:
            mask = np.isfinite(xi)
            q = int(mask.sum())
            if q:
                s.utility += q
                s.xi.add(xi[mask][:, None])
                s.xu_util.add(np.hstack([X[mask], U[mask]]))
                F = np.empty((q, vech_size(n) + vech_size(m) + 1))
                utility_features(X[mask], F[:, :vech_size(n)])
                utility_features(U[mask], F[:, vech_size(n):-1])
                F[:, -1] = xi[mask]
                self.utility_factor.add(F)

    def merge(self, other: _Survey) -> _Survey:
        for tid, s in other.trajs.items():
            if tid in self.trajs:
                raise InputError(f"{s.source}: trajectory {tid!r} is also in {self.trajs[tid].source} (trajectory "
                                 "ids must be distinct across the files of one dataset)")
            self.trajs[tid] = s
        if other.layout is not None:
            if self.layout is None:
                self.layout = other.layout
                self.gain_factor, self.utility_factor = other.gain_factor, other.utility_factor
            else:
                if self.layout != other.layout:
                    raise InputError(f"the files of one dataset need the same columns x1..xn, u1..um: n, m = "
                                     f"{self.layout} and {other.layout}")
                pairs = ((self.gain_factor, other.gain_factor), (self.utility_factor, other.utility_factor))
                for mine, theirs in pairs:
                    mine.R, mine.rows = _fold(mine.R, theirs.R), mine.rows + theirs.rows
        return self

    def scaling(self, rescale: bool):
        """The :class:`~ioc.scaling.Scaling` ``Scaling.decades`` gives the whole data."""
        from .scaling import Scaling

        n, m = self.layout
        if not rescale:
            return Scaling.identity(n, m)
        trajs = list(self.trajs.values())
        x, u = _Norm(n), _Norm(m)
        for s in trajs:
            x.merge(s.x)
            u.merge(s.u)
        utility = None
        if any(s.utility for s in trajs):
            xi, xu = _Norm(1), _Norm(n + m)
            for s in trajs:
                if s.utility:
                    xi.merge(s.xi)
                    xu.merge(s.xu_util)
            utility = (float(xi.rms[0]), xu.rms)
        return Scaling.from_rms(x.rms, u.rms, utility)

    def coefficients(self, scaling):
        """The noise bounds' regression coefficients in scaled units (``noise._model_bounds``)."""
        from .equations import utility_features
        from .noise import _solve_factor

        n, m = self.layout
        Kt = _solve_factor(self.gain_factor.R * np.concatenate([1 / scaling.dx, 1 / scaling.du])[None, :],
                           self.gain_factor.rows, n)
        theta = None
        if self.utility_factor.rows:
            p = vech_size(n) + vech_size(m)
            one = np.ones((1, p))
            f = np.empty((1, p))
            utility_features((1 / scaling.dx)[None, :], f[:, :vech_size(n)])
            utility_features((1 / scaling.du)[None, :], f[:, vech_size(n):])
            utility_features(np.ones((1, n)), one[:, :vech_size(n)])
            utility_features(np.ones((1, m)), one[:, vech_size(n):])
            cols = np.concatenate([f[0] / one[0], [1 / scaling.c]])
            theta = _solve_factor(self.utility_factor.R * cols[None, :], self.utility_factor.rows, p)
        return Kt, theta


class _NoisePass:
    """Pass two over a log: each trajectory's noise, from the samples of ``noise.noise_segments`` only."""

    def __init__(self, survey: _Survey, scaling, Kt, theta):
        self.survey, self.scaling, self.Kt, self.theta = survey, scaling, Kt, theta
        self.out = {}
        self.cur = None

    def _start(self, tid):
        from .noise import noise_segments

        s = self.survey.trajs[tid]
        self.cur = dict(tid=tid, at=0, uat=0, segs=noise_segments(s.k), useg=noise_segments(s.utility),
                        parts=[], uparts=[])

    def add(self, tid, t, X, U, V, xi):
        if self.cur is None or self.cur["tid"] != tid:
            self._finish()
            self._start(tid)
        c = self.cur
        a, b = c["at"], c["at"] + t.size
        W = U if V is None else U - V
        for sl in c["segs"]:
            lo, hi = max(sl.start, a), min(sl.stop, b)
            if lo < hi:  # copies, not views that would keep whole batches alive
                c["parts"].append((sl.start, *(np.array(v[lo - a:hi - a]) for v in (t, X, W))))
        c["at"] = b
        if xi is not None and c["useg"][0].stop:
            mask = np.isfinite(xi)
            q = int(mask.sum())
            ua, ub = c["uat"], c["uat"] + q
            if q:
                tm, xm, Xm, Um = t[mask], xi[mask], X[mask], U[mask]
                for sl in c["useg"]:
                    lo, hi = max(sl.start, ua), min(sl.stop, ub)
                    if lo < hi:
                        c["uparts"].append((sl.start, *(np.array(v[lo - ua:hi - ua]) for v in (tm, xm, Xm, Um))))
            c["uat"] = ub

    def _finish(self):
        from .equations import utility_features
        from .noise import _MEDIAN_CHI2_1, ORDERS, channel_noise

        c = self.cur
        if c is None:
            return
        self.cur = None
        n, m = self.survey.layout
        segs = {}
        for key, *arrays in c["parts"]:
            segs.setdefault(key, []).append(arrays)
        segs = [[np.concatenate(a) for a in zip(*segs[key])] for key in sorted(segs)]
        sx = np.median([channel_noise(t, X) for t, X, _ in segs], axis=0)
        su = np.median([channel_noise(t, W) for t, _, W in segs], axis=0)
        bu = np.full(m, np.inf)
        if self.Kt is not None:
            E = np.concatenate([W - X @ self.Kt for _, X, W in segs])
            bu = np.sqrt(np.median(E ** 2, axis=0) / _MEDIAN_CHI2_1) if E.shape[0] else bu
        sxi, bxi = 0.0, np.inf
        if c["uparts"]:
            useg = {}
            for key, *arrays in c["uparts"]:
                useg.setdefault(key, []).append(arrays)
            useg = [[np.concatenate(a) for a in zip(*useg[key])] for key in sorted(useg)]
            if self.survey.trajs[c["tid"]].utility >= ORDERS[0] + 3:
                sxi = float(np.median([channel_noise(t, xi)[0] for t, xi, _, _ in useg]))
            if self.theta is not None:
                p = vech_size(n) + vech_size(m)
                res = []
                for _, xi, X, U in useg:
                    F = np.empty((xi.size, p))
                    utility_features(X, F[:, :vech_size(n)])
                    utility_features(U, F[:, vech_size(n):])
                    res.append(xi - F @ self.theta[:, 0])
                E = np.concatenate(res)
                bxi = float(np.sqrt(np.median(E ** 2) / _MEDIAN_CHI2_1))
        self.out[c["tid"]] = (np.minimum(sx, np.inf), np.minimum(su, bu), min(sxi, bxi))

    def result(self, names):
        from .noise import NoiseModel

        self._finish()
        return NoiseModel(np.array([self.out[t][0] for t in names]), np.array([self.out[t][1] for t in names]),
                          np.array([self.out[t][2] for t in names], float))


@dataclass
class StreamedTrajectory:
    """A streamed trajectory as the statistics' users see it: its size, not its samples."""

    name: str
    k: int
    is_exploratory: bool
    channel_rms: tuple  # rms of X (n,), of U - V (m,), of the measured ξ (or None); scaled units
    xi: object = None


@dataclass
class StreamedData(TrajectorySet):
    """A log reduced to its statistics in a streamed pass (:func:`stream_statistics`).

    Stands for the dataset where the statistics-based methods read one (sizes, the time domain,
    the trajectories' sample counts and channel sizes); the samples themselves are not held, so a
    method that needs them (the trajectory fit) refuses it.
    """

    n: int
    m: int
    trajectories: tuple
    statistics: Statistics
    scaling: object
    system: object = None
    meta: dict = field(default_factory=dict)
    dt: float | None = None

    @property
    def is_discrete(self) -> bool:
        return False

    @property
    def has_utility(self) -> bool:
        return any(tr.channel_rms[2] is not None for tr in self.trajectories)


def _files(source):
    from .io import _expand, _stem

    files, several = _expand(source)
    return [(f, str(f) if several else str(source), _stem(f) if several else "0") for f in files]


def _pieces(file, name, default_id, columns, scaling=None):
    """``(trajectory id, t, X, U, V, xi)`` runs of one file, in order (each trajectory's rows together)."""
    from .io._batches import batches

    seen, current = set(), None
    for b in batches(file, name, default_id, columns):
        lay = b.layout
        n, m = lay.n, lay.m
        d = b.data
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(b.codes)) + 1, [d.shape[0]]])
        for a, e in zip(cuts[:-1], cuts[1:]):
            tid = b.ids[b.codes[a]]
            if tid != current:
                if tid in seen:
                    raise InputError(f"{name}: the rows of trajectory {tid!r} are not together; the streamed path "
                                     "reads a log once, in order: sort it by trajectory (or read it whole)")
                seen.add(tid)
                current = tid
            rows = d[a:e]
            t, X, U = rows[:, 0], rows[:, 1:1 + n], rows[:, 1 + n:1 + n + m]
            V = rows[:, 1 + n + m:1 + n + 2 * m] if lay.has_v else None
            xi = rows[:, -1] if lay.has_xi else None
            if scaling is not None and not scaling.is_identity:
                X, U = X / scaling.dx, U / scaling.du
                V = None if V is None else V / scaling.du
                xi = None if xi is None else xi / scaling.c
            yield tid, t, X, U, V, xi


def survey_file(file, name, default_id, columns=None) -> _Survey:
    """Pass one over one file (a Dask task)."""
    sv = _Survey()
    with one_blas_thread():
        for tid, t, X, U, V, xi in _pieces(file, name, default_id, columns):
            sv.add(tid, name, None, t, X, U, V, xi)
    return sv


def noise_file(file, name, default_id, survey, scaling, Kt, theta, columns=None) -> dict:
    """Pass two over one file: ``{trajectory: (σx, σu, σξ)}`` (a Dask task)."""
    np_ = _NoisePass(survey, scaling, Kt, theta)
    with one_blas_thread():
        for tid, t, X, U, V, xi in _pieces(file, name, default_id, columns, scaling):
            np_.add(tid, t, X, U, V, xi)
        np_._finish()
    return np_.out


def statistics_file(file, name, default_id, plan, columns=None) -> _StatisticsAccumulator:
    """Pass three over one file: its trajectories' factors, to be merged (a Dask task)."""
    with one_blas_thread():
        acc = _StatisticsAccumulator(plan["n"], plan["m"], False, plan["window"], plan["seed"])
        current = None
        for tid, t, X, U, V, xi in _pieces(file, name, default_id, columns, plan["scaling"]):
            if tid != current:
                if current is not None:
                    acc.end()
                idx = plan["index"][tid]
                sx, su, sxi = plan["noise"][tid]
                acc.begin(idx, plan["k"][tid], plan["edges"][idx], plan["rule"][tid], sx, su, sxi,
                          plan["exploratory"][tid])
                current = tid
            V = V if plan["exploratory"][tid] else None  # an all-zero probe is a pure expert trajectory
            acc.feed(t, X, U, V, xi if plan["utility"][tid] else None)
        if current is not None:
            acc.end()
        return acc


def _plan(survey: _Survey, noise: dict, scaling, window, rule, seed, target_blocks):
    names = list(survey.trajs)
    L = int(window or DEFAULT_WINDOW)
    if L < MIN_WINDOW:
        raise InputError(f"window must be at least {MIN_WINDOW} sample intervals, got {L}")
    check_rule(rule, L)
    rules = {}
    for tid, s in survey.trajs.items():
        if s.k < 3:
            raise InputError(f"{s.source}: trajectory {tid!r} has {s.k} samples; at least 3 are needed")
        if (s.k - 1) // L == 0:
            raise InputError(f"trajectory {tid} has {s.k} samples, fewer than one window of {L} intervals")
        rules[tid] = trajectory_rule(tid, s.is_uniform, L, rule)
    counts = np.array([(survey.trajs[t].k - 1) // L for t in names])
    return {"n": survey.layout[0], "m": survey.layout[1], "window": L, "seed": seed, "scaling": scaling,
            "index": {t: i for i, t in enumerate(names)}, "noise": noise, "rule": rules,
            "k": {t: survey.trajs[t].k for t in names}, "edges": _block_bounds(counts, target_blocks),
            "exploratory": {t: survey.trajs[t].exploratory for t in names},
            "utility": {t: survey.trajs[t].utility > 0 for t in names}}


def _summary(survey, noise_model, stats, scaling, system, source, files):
    n, m = survey.layout
    trajs = []
    for s in survey.trajs.values():
        xi = float(s.xi.rms[0]) / scaling.c if s.utility else None
        trajs.append(StreamedTrajectory(s.name, s.k, s.exploratory, (s.x.rms / scaling.dx, s.w.rms / scaling.du, xi)))
    meta = {"source": str(source), "streamed": True}
    if len(files) > 1:
        meta["files"] = [str(f[0]) for f in files]
    return StreamedData(n, m, tuple(trajs), stats, scaling, system, meta)


def stream_statistics(source, window: int | None = None, *, system=None, columns=None, rescale: bool = True,
                      rule: str = "auto", seed: int = 0, target_blocks: int = TARGET_BLOCKS, client=None,
                      progress=None) -> StreamedData:
    """The statistics of a log read in record batches, in memory bounded by the batch and chunk sizes.

    Three passes over the files (data CSV, ``.csv.gz``, Parquet; a directory or glob of them):
    the trajectories, their grids and channel sizes (the scaling) and the noise regressions;
    each trajectory's noise from the samples :func:`ioc.noise.noise_segments` names; the block
    statistics, each chunk folded into the block factors as it is read (fresh noise re-injected
    chunk by chunk). The result equals :func:`compute_statistics` on the whole dataset read into
    memory and scaled as :func:`ioc.fit` scales it, to rounding. Rows of a trajectory must be
    together in the log (a trajectory does not span files); continuous time only.

    With ``client`` (a ``dask.distributed.Client``), every file is one task per pass on the
    workers, and the files' statistics are merged on the client by a tree of QR reductions.

    Returns
    -------
    StreamedData
        Its ``statistics`` (in scaled units) and ``scaling``; pass it to :func:`ioc.fit`.
    """
    from .model import LinearSystem

    if system is not None:
        system = LinearSystem.coerce(system)
        if system.dt is not None:
            raise InputError("the streamed statistics are continuous-time only (for now); read a digital "
                             "controller's log into memory")
    files = _files(source)
    run = _local_map if client is None else _dask_map(client)
    bar = _bar(progress, 3 * len(files))
    surveys = run(survey_file, [(f, name, default, columns) for f, name, default in files], bar)
    survey = surveys[0]
    for sv in surveys[1:]:
        survey.merge(sv)
    if survey.layout is None:
        raise InputError(f"{source}: no data rows")
    scaling = survey.scaling(rescale)
    Kt, theta = survey.coefficients(scaling)
    noise = {}
    for part in run(noise_file, [(f, name, default, survey, scaling, Kt, theta, columns)
                                 for f, name, default in files], bar):
        noise.update(part)
    names = list(survey.trajs)
    from .noise import NoiseModel

    noise_model = NoiseModel(np.array([noise[t][0] for t in names]), np.array([noise[t][1] for t in names]),
                             np.array([noise[t][2] for t in names], float))
    plan = _plan(survey, noise, scaling, window, rule, seed, target_blocks)
    accs = run(statistics_file, [(f, name, default, plan, columns) for f, name, default in files], bar)
    while len(accs) > 1:  # a tree of QR reductions, in file order
        accs = [accs[i].merge(accs[i + 1]) if i + 1 < len(accs) else accs[i] for i in range(0, len(accs), 2)]
    samples = sum(s.k for s in survey.trajs.values())
    stats = accs[0].finish(None, noise_model, samples, any(s.exploratory for s in survey.trajs.values()), names)
    if bar is not None:
        bar.close()
    return _summary(survey, noise_model, stats, scaling, system, source, files)


def _bar(progress, total):
    if progress is False:
        return None
    from .progress import Progress

    bar = Progress(total, "streaming (file passes)", enabled=None if progress is None else bool(progress))
    return bar if bar.enabled else None


def _tick(bar, count):
    if bar is not None:
        bar.done = getattr(bar, "done", 0) + count
        bar.update(bar.done)


def _local_map(fn, args, bar):
    out = []
    for a in args:
        out.append(fn(*a))
        _tick(bar, 1)
    return out


def _dask_map(client):
    def run(fn, args, bar):
        out = client.gather([client.submit(fn, *a, pure=False) for a in args])
        _tick(bar, len(out))
        return out

    return run


@contextlib.contextmanager
def dask_client(scheduler=None):
    """A ``dask.distributed.Client``: the one given, one connected to the address ``scheduler``, or a local cluster."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("backend 'dask' needs dask.distributed: pip install 'ioc[distributed]'") from None
    if isinstance(scheduler, Client):
        yield scheduler
        return
    if scheduler is None:
        import os

        with LocalCluster(n_workers=max(1, min(4, os.cpu_count() or 1)), threads_per_worker=1,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            yield client
        return
    try:
        client = Client(scheduler, timeout="20s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise InputError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there ({exc})") from None
    with client:
        yield client
