"""Streamed statistics: a log read in record batches, never whole (docs/design.md §6.6).

Two passes over the files: the first surveys them (sizes, time domain, RMS for the scaling, the
noise estimate's sums); the second folds each file's rows into the block statistics of
:mod:`ioc.statistics.blocks`. Each file is one task, in this process or on a Dask cluster.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np

from ..core.linalg import utility_features, vech_size
from ..core.parallel import one_blas_thread
from ..core.progress import Progress
from ..core.qr import Folder, fold
from ..data.formats import expand, read_batches, stem
from ..data.model import MIN_WINDOW, LinearSystem, TrajectorySet
from ..data.scaling import Scaling
from ..errors import InputError
from .blocks import TARGET_BLOCKS, Statistics, StatisticsAccumulator, block_bounds
from .hold import JACKKNIFE_BLOCKS, HoldRegressions, check_hold, resolve_hold
from .moments import DEFAULT_WINDOW, check_rule, held_rule, trajectory_rule
from .noise import NoiseModel, NoiseSamples, resolve, solve_factor

__all__ = ["STATISTICS_METHODS", "StreamedData", "StreamedTrajectory", "stream_statistics", "dask_client"]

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

        n, m = X.shape[1], U.shape[1]
        if self.layout is None:
            self.layout = (n, m)
            self.gain_factor, self.utility_factor = Folder(n + m), Folder(vech_size(n) + vech_size(m) + 1)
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
                F = np.empty((q, vech_size(n) + vech_size(m) + 1), order="F")  # written column by column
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
                    mine.R, mine.rows = fold(mine.R, theirs.R), mine.rows + theirs.rows
        return self

    def scaling(self, rescale: bool):
        """The :class:`~ioc.scaling.Scaling` ``Scaling.decades`` gives the whole data."""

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
        """The noise bounds' regression coefficients in scaled units (``noise.model_bounds``)."""

        n, m = self.layout
        Kt = solve_factor(self.gain_factor.R * np.concatenate([1 / scaling.dx, 1 / scaling.du])[None, :],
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
            theta = solve_factor(self.utility_factor.R * cols[None, :], self.utility_factor.rows, p)
        return Kt, theta


class _NoisePass:
    """Pass two over a log: each trajectory's noise, from the samples :class:`~.noise.NoiseSamples` collects,
    and the input hold's regressions (:class:`~.hold.HoldRegressions`), in scaled units."""

    def __init__(self, survey: _Survey, scaling, Kt, theta, regs=None):
        self.survey, self.scaling, self.Kt, self.theta, self.regs = survey, scaling, Kt, theta, regs
        self.index = {tid: i for i, tid in enumerate(survey.trajs)}
        self.out = {}
        self.tid = self.cur = None

    def add(self, tid, t, X, U, V, xi):

        if self.cur is None or self.tid != tid:
            self._finish()
            s = self.survey.trajs[tid]
            self.tid, self.cur = tid, NoiseSamples(s.k, s.utility)
            if self.regs is not None:
                self.regs.begin(self.index[tid])
        self.cur.add(t, X, U if V is None else U - V, U, xi)
        if self.regs is not None:
            self.regs.add(t, X, U, V if self.survey.trajs[tid].exploratory else None)

    def _finish(self):
        if self.cur is None:
            return
        if self.regs is not None:
            self.regs.end()
        n, m = self.survey.layout
        bu = np.full(m, np.inf) if self.Kt is None else self.cur.input_bound(self.Kt, m)
        bxi = np.inf if self.theta is None else self.cur.utility_bound(self.theta, n, m)
        # the readings, not the levels: the coloured-noise fit shares each channel's φ over all trajectories
        self.out[self.tid] = (self.cur.records(), bu, bxi)
        self.cur = None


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

    files, several = expand(source)
    return [(f, str(f) if several else str(source), stem(f) if several else "0") for f in files]


#: Most bytes of parsed rows a streamed read keeps on disk for its later passes (:class:`_Spill`), and at most
#: half the temporary directory's free space; past it, those passes parse the file again.
SPILL_BYTES = 4 << 30


class _SpillStore:
    """The anonymous temporary file the :class:`_Spill` of every file of a streamed read is written to, in turn."""

    def __init__(self):
        self.file, self.size, self.budget = None, 0, None

    def reserve(self, nbytes: int) -> bool:
        """Whether ``nbytes`` more may be written (the file is made at the first write)."""
        import shutil
        import tempfile

        if self.file is None:
            try:
                self.budget = min(SPILL_BYTES, shutil.disk_usage(tempfile.gettempdir()).free // 2)
                self.file = tempfile.TemporaryFile(prefix="ioc-stream-")  # noqa: SIM115 - closed by close()
            except OSError:
                self.budget = 0
        if self.file is None or self.size + nbytes > self.budget:
            return False
        self.size += nbytes
        return True

    def close(self):
        if self.file is not None:
            self.file.close()


class _Spill:
    """One file's checked rows, written to the :class:`_SpillStore` as the first pass parses them.

    The later passes read these numbers back instead of parsing the text again (a CSV's parse is
    most of a pass). Memory: the index of the runs (a few per record batch). When the disk is full
    or the budget (:data:`SPILL_BYTES`) is spent, :attr:`complete` turns false and the later
    passes read the file itself.
    """

    def __init__(self, store: _SpillStore):
        self.store, self.start, self.runs, self.complete = store, None, [], True

    def write(self, tid, lay, rows):
        if not self.complete:
            return
        rows = np.ascontiguousarray(rows, dtype=float)
        try:
            if not self.store.reserve(rows.nbytes):
                raise OSError("over the budget")
            f = self.store.file
            if self.start is None:
                self.start = f.seek(0, 2)
            f.write(memoryview(rows).cast("B"))
        except OSError:
            self.complete, self.runs = False, []  # the later passes parse the file again
            return
        self.runs.append((tid, lay, rows.shape))

    def read(self):
        """The runs ``(trajectory id, layout, rows)`` as written."""
        if not self.runs:
            return
        f = self.store.file
        f.flush()
        f.seek(self.start)
        for tid, lay, shape in self.runs:
            rows = np.empty(shape)
            if f.readinto(memoryview(rows).cast("B")) != rows.nbytes:
                raise OSError("the streamed read's temporary file was cut short")
            yield tid, lay, rows


def _runs(file, name, default_id, columns, spill=None):
    """``(trajectory id, layout, rows)`` runs of one file, in order; a :class:`_Spill` ``file`` is read back.

    ``spill``: also written there as they are read.
    """
    if isinstance(file, _Spill):
        yield from file.read()
        return
    seen, current = set(), None
    for b in read_batches(file, name, default_id, columns):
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
            if spill is not None:
                spill.write(tid, b.layout, d[a:e])
            yield tid, b.layout, d[a:e]


def _pieces(file, name, default_id, columns, scaling=None, spill=None):
    """``(trajectory id, t, X, U, V, xi)`` runs of one file (or of its :class:`_Spill`), in order (each
    trajectory's rows together)."""

    for tid, lay, rows in _runs(file, name, default_id, columns, spill):
        n, m = lay.n, lay.m
        t, X, U = rows[:, 0], rows[:, 1:1 + n], rows[:, 1 + n:1 + n + m]
        V = rows[:, 1 + n + m:1 + n + 2 * m] if lay.has_v else None
        xi = rows[:, -1] if lay.has_xi else None
        if scaling is not None and not scaling.is_identity:
            X, U = X / scaling.dx, U / scaling.du
            V = None if V is None else V / scaling.du
            xi = None if xi is None else xi / scaling.c
        yield tid, t, X, U, V, xi


def survey_file(file, name, default_id, columns=None, spill=None) -> _Survey:
    """Pass one over one file (a Dask task); ``spill``: a :class:`_Spill` its rows are kept in."""
    sv = _Survey()
    with one_blas_thread():
        for tid, t, X, U, V, xi in _pieces(file, name, default_id, columns, spill=spill):
            sv.add(tid, name, None, t, X, U, V, xi)
    return sv


def noise_file(file, name, default_id, survey, scaling, Kt, theta, columns=None, hold_block=None):
    """Pass two over one file: ``({trajectory: (records, bound u, bound ξ)}, HoldRegressions or None)`` (a Dask
    task); :func:`noise_levels` makes them ``{trajectory: (σx, σu, σξ)}`` once every file is read.

    ``hold_block``: samples per block of the hold's detection (None: no hold regressions).
    """
    n, m = survey.layout
    regs = None if hold_block is None else HoldRegressions(n, m, hold_block)
    np_ = _NoisePass(survey, scaling, Kt, theta, regs)
    with one_blas_thread():
        for tid, t, X, U, V, xi in _pieces(file, name, default_id, columns, scaling):
            np_.add(tid, t, X, U, V, xi)
        np_._finish()
    return np_.out, regs


def noise_levels(parts: dict, names) -> dict:
    """``{trajectory: (σx, σu, σξ)}`` of :func:`noise_file`'s merged ``parts`` (:func:`~.noise.resolve`)."""
    levels = resolve([parts[t][0] for t in names])
    return {t: (sx, np.minimum(su, parts[t][1]), min(sxi, parts[t][2]))
            for t, (sx, su, sxi, *_) in zip(names, levels)}


def statistics_file(file, name, default_id, plan, columns=None) -> StatisticsAccumulator:
    """Pass three over one file: its trajectories' factors, to be merged (a Dask task)."""
    with one_blas_thread():
        acc = StatisticsAccumulator(plan["n"], plan["m"], False, plan["window"], plan["seed"])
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


def _plan(survey: _Survey, noise: dict, scaling, window, rule, seed, target_blocks, held=None):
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
        rules[tid] = held_rule(held, trajectory_rule(tid, s.is_uniform, L, rule))
    counts = np.array([(survey.trajs[t].k - 1) // L for t in names])
    return {"n": survey.layout[0], "m": survey.layout[1], "window": L, "seed": seed, "scaling": scaling,
            "index": {t: i for i, t in enumerate(names)}, "noise": noise, "rule": rules,
            "k": {t: survey.trajs[t].k for t in names}, "edges": block_bounds(counts, target_blocks),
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
                      progress=None, hold: str = "auto") -> StreamedData:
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

    ``hold`` (``"auto"``, ``"smooth"``, ``"foh"``, ``"zoh"``): how the input moved between samples
    (:mod:`ioc.statistics.hold`); its regressions are folded in the second pass, so a held input's
    rule is known before the third (``statistics.hold`` says which hold and how it was decided).

    Returns
    -------
    StreamedData
        Its ``statistics`` (in scaled units) and ``scaling``; pass it to :func:`ioc.fit`.
    """

    hold = check_hold(hold)
    if rule != "auto" and hold in ("foh", "zoh"):
        raise InputError(f"rule={rule!r} integrates a smooth input; hold={hold!r} has its own rule (leave rule "
                         "'auto')")
    if system is not None:
        system = LinearSystem.coerce(system)
        if system.dt is not None:
            raise InputError("the streamed statistics are continuous-time only (for now); read a digital "
                             "controller's log into memory")
    files = _files(source)
    if client is not None:
        return _stream(files, source, _dask_map(client), window, system, columns, rescale, rule, seed, target_blocks,
                       progress, hold)
    # In this process each file is parsed once: its rows are kept on disk for the later passes (_Spill).
    store = _SpillStore()
    try:
        return _stream(files, source, _local_map, window, system, columns, rescale, rule, seed, target_blocks,
                       progress, hold, [_Spill(store) for _ in files])
    finally:
        store.close()


def _stream(files, source, run, window, system, columns, rescale, rule, seed, target_blocks, progress, hold,
            spills=None):
    """:func:`stream_statistics`'s three passes over ``files``, each a ``run`` (in this process or on Dask).

    ``spills``: one :class:`_Spill` per file, written in the first pass and read by the others.
    """
    bar = _bar(progress, 3 * len(files))
    surveys = run(survey_file, [(f, name, default, columns, None if spills is None else spills[i])
                                for i, (f, name, default) in enumerate(files)], bar)
    given = files
    if spills is not None:  # the later passes read a file's spill when it holds all of its rows
        files = [(sp if sp.complete else f, name, default) for sp, (f, name, default) in zip(spills, files)]
    survey = surveys[0]
    for sv in surveys[1:]:
        survey.merge(sv)
    if survey.layout is None:
        raise InputError(f"{source}: no data rows")
    scaling = survey.scaling(rescale)
    Kt, theta = survey.coefficients(scaling)
    detect = rule == "auto" and hold != "smooth"
    samples = sum(s.k for s in survey.trajs.values())
    block = max(samples // JACKKNIFE_BLOCKS, 1) if detect else None
    noise, regs = {}, None
    for part, r in run(noise_file, [(f, name, default, survey, scaling, Kt, theta, columns, block)
                                    for f, name, default in files], bar):
        noise.update(part)
        regs = r if regs is None else regs.merge(r)
    if detect:
        held, hold_info = resolve_hold(regs, hold, None if Kt is None else -Kt.T)
    else:
        held, hold_info = resolve_hold(None, "smooth", None)
        if rule != "auto":
            hold_info = {"hold": "smooth", "requested": hold, "how": f"rule={rule!r} given: a smooth input's rule"}
    names = list(survey.trajs)
    noise = noise_levels(noise, names)
    noise_model = NoiseModel(np.array([noise[t][0] for t in names]), np.array([noise[t][1] for t in names]),
                             np.array([noise[t][2] for t in names], float))
    plan = _plan(survey, noise, scaling, window, rule, seed, target_blocks, held)
    accs = run(statistics_file, [(f, name, default, plan, columns) for f, name, default in files], bar)
    while len(accs) > 1:  # a tree of QR reductions, in file order
        accs = [accs[i].merge(accs[i + 1]) if i + 1 < len(accs) else accs[i] for i in range(0, len(accs), 2)]
    stats = accs[0].finish(None, noise_model, samples, any(s.exploratory for s in survey.trajs.values()), names,
                           hold_info)
    if bar is not None:
        bar.close()
    return _summary(survey, noise_model, stats, scaling, system, source, given)


def _bar(progress, total):
    if progress is False:
        return None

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
        raise InputError("backend 'dask' needs dask.distributed: pip install 'ioc-lqr[distributed]'") from None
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
        raise InputError(f"scheduler={scheduler!r}: cannot connect to a Dask scheduler there ({exc})") from None
    with client:
        yield client
