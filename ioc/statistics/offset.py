"""The operating point of an expert ``u = u* - K (x - x*)`` (``offset=True``, docs/design.md §3.7).

An expert around an operating point, with the cost in deviations from it, records data that obey
``dx/dt = A (x - x*) + B (u - u*)`` (``x⁺ - x* = A (x - x*) + B (u - u*)`` in discrete time). A
set-point (``A x* + B u* = 0``), a sensor bias (``x*`` alone) and an input bias (``u*`` alone) are
all of this form. Two linear regressions on the data determine ``(x*, u*)``:

- the gain regression with an intercept, ``u - v = c - K x``: ``c = u* + K x*``;
- the window rows with a constant, ``δx = Ā Ix + B Iu + d T`` (``Ā = A``, or ``A - I`` in discrete
  time; ``T`` the window's length): ``d = -(Ā x* + B u*)``.

Together, ``[[Ā, B], [K, I]] [x*; u*] = [-d; c]``, whose Schur complement ``Ā - BK`` is nonsingular
for a stable closed loop: ``x*`` is the recorded closed loop's equilibrium and ``u* = c - K x*``,
determined even from pure expert data (where ``Iu = cT - K Ix`` leaves ``Ā`` and ``B`` apart
undetermined, every solution of the regression gives the same point). What the data do not say
is which physical cause it is: a set-point, a sensor bias and an input bias with the same
``(x*, u*)`` record the same data (only a given system's check ``Ā x* + B u* = 0`` tells a set-point
from a bias). A utility recorded with a constant offset ``ξ = cost + ξ₀`` has ``ξ₀`` estimated
by the regression of ``ξ`` on the quadratic features of the deviations and a constant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import utility_features, vech_size
from ..core.parallel import one_blas_thread
from ..core.qr import Folder
from ..data.dataset import Dataset
from ..data.model import Trajectory
from ..errors import InputError, NotIdentifiableError
from .hold import dataset_hold
from .moments import alternative_rule, choose_rule, held_rule, segment_features

__all__ = ["OperatingPoint", "operating_point", "point_check", "utility_offset", "PointRows", "PointRowsFolder",
           "point_window"]

#: Contiguous groups of the delete-a-group jackknife of the operating point.
GROUPS = 16
#: Windows (and utility samples) whose rows are built at a time.
CHUNK_WINDOWS = 1 << 12
#: Standard errors within which the exact recursion's point must agree with the windows' to replace it.
AGREE = 3.0
#: Relative size (of the data's RMS) below which an operating point counts as rounding.
ROUNDING = 1e-8
#: The exact recursion's point serves data whose point it states to this (relative to the data's RMS) or better.
QUIET = 1e-7


@dataclass(frozen=True)
class OperatingPoint:
    """``x*``, ``u*`` (and the utility's constant ``ξ₀``), with jackknife standard errors.

    Attributes
    ----------
    x, u : ndarray (n,), (m,)
    x_std, u_std : ndarray or None
        Delete-a-group jackknife standard errors (None with too few windows).
    xi_offset : float or None
        The utility's own constant, None without utility.
    intercept : ndarray (m,)
        ``c = u* + K x*`` of the gain regression.
    """

    x: np.ndarray
    u: np.ndarray
    x_std: np.ndarray | None
    u_std: np.ndarray | None
    xi_offset: float | None
    intercept: np.ndarray
    #: RMS of the recorded states and inputs (a point below rounding of them is no point).
    scale: np.ndarray | None = None
    #: Groups of the jackknife behind the standard errors (their degrees of freedom are one less).
    groups: int = 0
    #: Which estimate the point is: the windows' regressions, or the likelihood's joint fit with the cost.
    source: str = "windows"

    def shift(self, dataset: Dataset) -> Dataset:
        """The dataset in deviations ``(x - x*, u - u*, ξ - ξ₀)`` (the probe ``v`` stays)."""
        xi0 = self.xi_offset or 0.0
        trajs = tuple(Trajectory(tr.t, tr.X - self.x, tr.U - self.u, tr.V, None if tr.xi is None else tr.xi - xi0,
                                 name=tr.name) for tr in dataset.trajectories)
        return Dataset(trajs, dataset.system, dict(dataset.meta), dataset.dt)

    def significance(self) -> float:
        """The largest ``|x*|``, ``|u*|`` entry in standard errors (inf without them and a non-zero point)."""
        if self.x_std is None:
            return float("inf") if np.any(self.x) or np.any(self.u) else 0.0
        floor = np.finfo(float).tiny
        if self.scale is not None:  # rounding of the data's size; a degenerate (zero, nan) scale gives none
            scale = ROUNDING * np.asarray(self.scale, float)
            floor = np.where(np.isfinite(scale) & (scale > 0), scale, np.finfo(float).tiny)
        size, std = np.abs(np.concatenate([self.x, self.u])), np.concatenate([self.x_std, self.u_std])
        known = np.isfinite(std)  # an entry without a standard error (a degenerate jackknife): zero or not
        z = np.where(known, size / np.maximum(np.where(known, std, 1.0), floor), np.where(size > floor, np.inf, 0.0))
        return float(np.nan_to_num(z, nan=0.0).max())  # 0/0: a zero point with a zero spread

    def as_dict(self) -> dict:
        return {"x_ref": self.x, "u_ref": self.u, "x_ref_std": self.x_std, "u_ref_std": self.u_std,
                "utility_offset": self.xi_offset, "intercept": self.intercept, "point": self.source,
                "note": "x* is the recorded closed loop's equilibrium and u* = c - K x*; a set-point, a sensor "
                        "bias and an input bias with the same (x*, u*) give the same data"}


def _rows(dataset: Dataset, window: int, hold: str):
    """Per window ``[Ix, Iu, T, δx]`` (with and without the quadrature correction), the per-sample rows
    ``[X, 1, U - V]`` (:class:`_GainRows`, never formed) and the trajectories with a utility."""
    held, _ = dataset_hold(dataset, hold)
    discrete = dataset.is_discrete
    lin, raw, util = [], [], []
    ends = [((tr.k - 1) // window) * window + 1 for tr in dataset.trajectories]
    for tr in dataset.trajectories:
        w = (tr.k - 1) // window
        if w == 0:
            raise InputError(f"trajectory {tr.name} has {tr.k} samples, fewer than one window of {window} intervals")
        r = held_rule(held, choose_rule(tr, window, "auto", discrete))
        alt, factor, exact = alternative_rule(r, window)
        rules = (r,) if alt is None else (r, alt)
        # in chunks of windows: a whole long trajectory's quadratic features at once held hundreds of MB
        parts = {q: [] for q in rules}
        for a in range(0, w, CHUNK_WINDOWS):  # the linear rows kept, each chunk's quadratic ones dropped
            feats = segment_features(tr.t, tr.X, tr.U, window, rules, a, min(CHUNK_WINDOWS, w - a), V=tr.V)
            for q in rules:
                parts[q].append(feats[q][1])
        rows = {q: (None, np.vstack(parts[q])) for q in rules}
        del parts, feats
        Ix_Iu_dx = rows[r][1]
        n, m = tr.n, tr.m
        edges = np.arange(w + 1) * window
        T = np.full(w, float(window)) if discrete else np.diff(tr.t[edges])
        raw.append(np.column_stack([Ix_Iu_dx[:, :n + m], T, Ix_Iu_dx[:, n + m:]]))
        if alt is not None and exact:  # the rule's estimated quadrature error removed (as the statistics do)
            Ix_Iu_dx = Ix_Iu_dx - factor * (rows[alt][1] - Ix_Iu_dx)
        lin.append(np.column_stack([Ix_Iu_dx[:, :n + m], T, Ix_Iu_dx[:, n + m:]]))
        if tr.xi is not None:
            util.append(tr)  # its utility samples, read in chunks (_utility_offset)
    return lin, raw, _GainRows(dataset.trajectories, ends), util


class _GainRows:
    """The per-sample rows ``[X, 1, U - V]`` of the first ``ends[i]`` samples of each trajectory, stacked.

    Only their group factors and column scales are read, so they are built a piece at a time from the
    trajectories' arrays: at 10⁶ samples the stacked rows and their copies held about 120 MB (issue 32).
    """

    def __init__(self, trajectories, ends):
        self.trajectories, self.ends = trajectories, ends
        self.shape = (int(sum(ends)), trajectories[0].n + 1 + trajectories[0].m)

    def pieces(self):
        """``(X, U - V)`` of consecutive pieces of at most ``CHUNK_WINDOWS`` samples, in row order."""
        for tr, e in zip(self.trajectories, self.ends):
            for a in range(0, e, CHUNK_WINDOWS):
                b = min(a + CHUNK_WINDOWS, e)
                yield tr.X[a:b], (tr.U[a:b] if tr.V is None else tr.U[a:b] - tr.V[a:b])

    def factors(self, groups: int) -> list:
        """Triangular factors of the rows in ``groups`` contiguous groups (``np.array_split``'s)."""
        rows, cols = self.shape
        size, extra = divmod(rows, groups)
        stops = np.cumsum([size + (g < extra) for g in range(groups)])
        folders = [Folder(cols) for _ in range(groups)]
        at, g = 0, 0
        for X, W in self.pieces():
            i = 0
            while i < X.shape[0]:
                j = min(X.shape[0], i + int(stops[g]) - at)
                folders[g].add((X[i:j], np.ones((j - i, 1)), W[i:j]))
                at += j - i
                i = j
                if at == stops[g] and g + 1 < groups:
                    g += 1
        return [f.R for f in folders]

    def __array__(self, dtype=None, copy=None):
        """The stacked rows themselves (for a check on a small dataset; the fit reads only the factors)."""
        M = np.vstack([np.hstack([X, np.ones((X.shape[0], 1)), W]) for X, W in self.pieces()])
        return M if dtype is None else M.astype(dtype)

    def scale(self) -> np.ndarray:
        """The root mean square of each column of ``X`` and ``U - V``."""
        total = np.zeros(self.shape[1] - 1)
        for X, W in self.pieces():
            total += np.concatenate([np.einsum("ij,ij->j", X, X), np.einsum("ij,ij->j", W, W)])
        return np.sqrt(total / self.shape[0])


def point_window(discrete: bool, window: int | None) -> int:
    """Sample intervals per window of the operating point's rows: one step in discrete time, else ``window`` (10)."""
    return 1 if discrete else 10 if window is None else int(window)


@dataclass
class PointRows:
    """The operating point's rows reduced to their groups' factors (:class:`PointRowsFolder`).

    ``linear``, ``raw``: per group, the factor of the window rows ``[Ix, Iu, T, δx]`` with and without the
    quadrature correction; ``gain``: of the per-sample rows ``[X, 1, U - V]`` (the first ``ends[i]``
    samples of trajectory ``i``, as :func:`_rows` has them).
    """

    window: int
    groups: int
    linear: list
    raw: list
    gain: list
    ends: list
    samples: int
    n: int

    def scale(self) -> np.ndarray:
        """The root mean square of each column of ``X`` and ``U - V`` (``R'R = M'M``: the columns' norms)."""
        total = sum(np.einsum("ij,ij->j", R, R) for R in self.gain)  # columns: X (n), 1, U - V (m)
        return np.sqrt(np.delete(total, self.n) / self.samples)


class PointRowsFolder:
    """Folds the operating point's rows into their groups' factors as they are built elsewhere.

    The statistics (:func:`ioc.statistics.blocks.compute_statistics`) compute the same window integrals
    ``[Ix, Iu, δx]`` (and their quadrature correction) for their own rows; the certificate's
    operating-point check then reads these factors instead of integrating the windows again (issue 32).
    The groups are those of :func:`_operating_point` (:func:`_groups` contiguous groups of the stacked
    windows, and as many of the stacked samples), so the point and its jackknife are the same to rounding.

    Parameters
    ----------
    windows : sequence of int
        Windows per trajectory.
    window : int
        Sample intervals per window.
    n, m : int
    """

    def __init__(self, windows, window: int, n: int, m: int):
        windows = np.asarray(windows, int)
        self.window, self.n, self.m = int(window), n, m
        self.ends = [int(w) * self.window + 1 for w in windows]
        self.groups = _groups(int(windows.sum()))
        self.win_base = np.concatenate([[0], np.cumsum(windows)[:-1]]).astype(int)
        self.sample_base = np.concatenate([[0], np.cumsum(self.ends)[:-1]]).astype(int)
        self.win_stops = _stops(int(windows.sum()), self.groups)
        self.sample_stops = _stops(int(sum(self.ends)), self.groups)
        self.linear = [Folder(2 * n + m + 1) for _ in range(self.groups)]
        self.raw = [Folder(2 * n + m + 1) for _ in range(self.groups)]
        self.gain = [Folder(n + 1 + m) for _ in range(self.groups)]

    def windows(self, idx: int, first: int, lin, corrected, T) -> None:
        """Windows ``first ..`` of trajectory ``idx``: rows ``[Ix, Iu, δx]`` (raw and corrected), lengths ``T``."""
        k = self.n + self.m
        T = np.asarray(T, float).reshape(-1, 1)
        at = int(self.win_base[idx]) + int(first)
        _split(self.raw, self.win_stops, at, (lin[:, :k], T, lin[:, k:]))
        _split(self.linear, self.win_stops, at, (corrected[:, :k], T, corrected[:, k:]))

    def samples(self, idx: int, first: int, X, W) -> None:
        """Samples ``first ..`` of trajectory ``idx``: ``X`` and ``U - V`` (those past its last window dropped)."""
        keep = max(min(X.shape[0], self.ends[idx] - int(first)), 0)
        if keep:
            X, W = X[:keep], W[:keep]
            _split(self.gain, self.sample_stops, int(self.sample_base[idx]) + int(first),
                   (X, np.ones((keep, 1)), W))

    def result(self) -> PointRows:
        return PointRows(self.window, self.groups, [f.R for f in self.linear], [f.R for f in self.raw],
                         [f.R for f in self.gain], list(self.ends), int(sum(self.ends)), self.n)


def _stops(rows: int, groups: int) -> np.ndarray:
    """The end row of each of ``np.array_split``'s ``groups`` groups of ``rows`` rows."""
    size, extra = divmod(rows, groups)
    return np.cumsum([size + (g < extra) for g in range(groups)])


def _split(folders, stops, at: int, parts: tuple) -> None:
    """Fold the rows ``parts`` (column blocks), global rows ``at ..``, into the folders of their groups."""
    rows = parts[0].shape[0]
    i = 0
    while i < rows:
        g = int(np.searchsorted(stops, at + i, side="right"))
        j = min(rows, int(stops[g]) - at)
        folders[g].add(tuple(P[i:j] for P in parts))
        i = j


def _steps(dataset: Dataset):
    """Per pure expert trajectory on a uniform grid, the rows ``[x_k, 1, x_{k+1}]`` (exact: no quadrature).

    Without a probe the recorded closed loop is autonomous and affine, ``x' = A_K x + f``, so its
    samples obey ``x_{k+1} = Φ x_k + g`` exactly on a uniform grid, in either time domain; ``x*`` is
    its fixed point ``(I - Φ)⁻¹ g``.
    """
    out = {}
    for tr in dataset.trajectories:
        if tr.is_exploratory or tr.k < 3:
            continue
        h = np.diff(tr.t)
        if np.abs(h - h.mean()).max() > 1e-9 * h.mean():
            continue
        key = round(float(h.mean()), 12)
        out.setdefault(key, []).append(np.column_stack([tr.X[:-1], np.ones(tr.k - 1), tr.X[1:]]))
    return [np.vstack(v) for v in out.values()]


def _step_point(steps, n, rows=None):
    """``x*`` from the pure expert trajectories' step rows (None where they do not determine it).

    ``steps``: the rows of one grid, or (with ``rows``, their count) the triangular factors of their groups.
    """
    if rows is None and len(steps) != 1:
        return None
    Z = np.vstack(steps)
    if (Z.shape[0] if rows is None else rows) < 4 * (n + 1):
        return None
    sv = np.linalg.svd(Z[:, :n + 1], compute_uv=False)
    if sv[-1] <= 1e-10 * sv[0]:
        return None
    theta = np.linalg.lstsq(Z[:, :n + 1], Z[:, n + 1:], rcond=None)[0]
    Phi, g = theta[:n].T, theta[n]
    try:
        return np.linalg.solve(np.eye(n) - Phi, g)
    except np.linalg.LinAlgError:
        return None


def _point(lin, gain, n, m, model=None):
    """``(x*, u*, c, K)`` from the stacked rows (``model``: a given ``(Ā, B)``, else estimated with ``d``)."""
    Z = np.vstack(gain)
    coef = np.linalg.lstsq(Z[:, :n + 1], Z[:, n + 1:], rcond=None)[0]  # u - v = c - K x
    K, c = -coef[:n].T, coef[n]
    L = np.vstack(lin)
    if model is None:
        theta = np.linalg.lstsq(L[:, :n + m + 1], L[:, n + m + 1:], rcond=None)[0]  # δx = Ā Ix + B Iu + d T
        Abar, B, d = theta[:n].T, theta[n:n + m].T, theta[n + m]
    else:  # the system given: d alone from the rows' residual, n unknowns instead of n(n + m + 1)
        Abar, B = model
        T = L[:, n + m]
        resid = L[:, n + m + 1:] - L[:, :n] @ Abar.T - L[:, n:n + m] @ B.T
        d = T @ resid / (T @ T)
    M = np.block([[Abar, B], [K, np.eye(m)]])
    sv = np.linalg.svd(M, compute_uv=False)
    if sv[-1] <= 1e-12 * sv[0]:
        raise NotIdentifiableError("offset: the recorded closed loop has no unique equilibrium (A - BK is singular "
                                   "on the data), so the operating point is not determined")
    z = np.linalg.solve(M, np.concatenate([-d, c]))
    return z[:n], z[n:], c, K


def _utility_offset(util, x, u, cross: bool = False):
    """``ξ₀`` of ``ξ = <zz', S> + <vv', R> + ξ₀`` on the deviations (None without utility).

    With ``cross`` the cost's ``2 z'N v`` takes its ``n·m`` features too: left out, the probe's
    share of it is read as part of the constant.
    """
    if not util:
        return None
    n, m = util[0].n, util[0].m
    quad = vech_size(n) + vech_size(m)
    p = quad + (n * m if cross else 0) + 1
    # the rows [features, 1 | ξ] of the utility samples folded in pieces into their triangular factor (the
    # same least squares)
    folder = Folder(p + 1)
    for tr in util:
        for a in range(0, tr.k, CHUNK_WINDOWS):
            sl = slice(a, a + CHUNK_WINDOWS)
            mask = np.isfinite(tr.xi[sl])
            F = np.empty((int(mask.sum()), p + 1), order="F")  # written column by column
            Z, V = tr.X[sl][mask] - x, tr.U[sl][mask] - u
            utility_features(Z, F[:, :vech_size(n)])
            utility_features(V, F[:, vech_size(n):quad])
            if cross:
                F[:, quad:p - 1] = 2.0 * (Z[:, :, None] * V[:, None, :]).reshape(len(Z), n * m)
            F[:, p - 1], F[:, p] = 1.0, tr.xi[sl][mask]
            folder.add(F)
    R = folder.R
    scale = np.linalg.norm(R[:, :p], axis=0)  # the columns' norms, as the rows' (R'R = F'F)
    scale[scale == 0] = 1.0
    return float(np.linalg.lstsq(R[:, :p] / scale, R[:, p], rcond=None)[0][-1] / scale[-1])


def utility_offset(dataset: Dataset, x, u, cross: bool = False) -> float | None:
    """The utility's own constant ``ξ₀`` in deviations from the point ``(x, u)`` (None without utility).

    The regression of ``ξ`` on the deviations' quadratic features (with ``cross``, ``2 z⊗v`` too) and a
    constant, as :func:`operating_point` does at its own point: a point moved afterwards (a refinement)
    needs it again, since the constant absorbs what the point's error leaves of the linear terms.
    """
    util = [tr for tr in dataset.trajectories if tr.xi is not None]
    return _utility_offset(util, np.asarray(x, float), np.asarray(u, float), cross)


def operating_point(dataset: Dataset, window: int | None = None, hold: str = "auto",
                    system=None, cross: bool = False) -> OperatingPoint:
    """Estimate the operating point ``(x*, u*)`` of an expert ``u = u* - K (x - x*)`` from its data.

    Parameters
    ----------
    dataset : Dataset
    window : int, optional
        Sample intervals per window of the dynamics' rows in continuous time (default 10); discrete-time
        data have one row per step.
    hold : {"auto", "smooth", "foh", "zoh"}
        The input's hold, for the window integrals (:mod:`ioc.statistics.hold`).
    system : LinearSystem, optional
        The plant, where the fit is given one (``fit(..., offset=True)`` passes it). The window rows
        then estimate the constant ``d`` alone, not ``A``, ``B`` with it: the point is several times
        more precise on noisy data (docs/design.md §3.7). Without it (the default, also for a dataset
        that carries a system), ``A`` and ``B`` are estimated with ``d``.
    cross : bool
        The cost has a cross term ``2 z'N v`` (``fit(..., cross=True)`` passes it): the utility's
        constant ``ξ₀`` is then estimated beside ``N``'s features too.

    Returns
    -------
    OperatingPoint

    Raises
    ------
    NotIdentifiableError
        The recorded closed loop has no unique equilibrium.

    See Also
    --------
    fit : ``offset=True`` fits the cost on the data shifted by this point.

    Examples
    --------
    A set-point of the F-16 model (``A x* + B u* = 0``), recovered from its data:

    >>> import numpy as np
    >>> import ioc
    >>> from ioc.data.simulate import simulate_dataset
    >>> from ioc.statistics.offset import operating_point
    >>> sc = ioc.get_scenario("f16-nondiagonal")
    >>> A, B = sc.system.A, sc.system.B
    >>> u_ref = np.array([0.5])
    >>> x_ref = -np.linalg.solve(A, B @ u_ref)
    >>> point = operating_point(simulate_dataset(sc.system, sc.cost, sc.specs, x_ref=x_ref, u_ref=u_ref))
    >>> bool(np.allclose(point.x, x_ref, atol=1e-8)), bool(np.allclose(point.u, u_ref, atol=1e-8))
    (True, True)
    """
    if not isinstance(dataset, Dataset):
        raise InputError(f"operating_point needs an ioc.Dataset, got {type(dataset).__name__}")
    # tall, skinny QRs: BLAS threads only contend on them (7-11 s of CPU instead of about 1 s at 10^6 samples)
    with one_blas_thread():
        return _operating_point(dataset, window, hold, system, cross=bool(cross))


def point_check(dataset: Dataset, window: int | None = None, hold: str = "auto",
                rows: PointRows | None = None) -> OperatingPoint:
    """The operating point the certificate's check of a fit without ``offset`` reads (``ξ₀`` left out).

    ``rows``: the statistics' own factors of its rows (``Statistics.point_rows``), read instead of
    integrating the windows again; the point and its standard errors are those of
    :func:`operating_point` to rounding.
    """
    if not isinstance(dataset, Dataset):
        raise InputError(f"point_check needs an ioc.Dataset, got {type(dataset).__name__}")
    with one_blas_thread():
        return _operating_point(dataset, window, hold, None, rows, utility=False)


def _operating_point(dataset, window, hold, system, rows: PointRows | None = None,
                     utility: bool = True, cross: bool = False) -> OperatingPoint:
    """:func:`operating_point`'s work, on one BLAS thread.

    ``rows``: the rows' group factors as the statistics folded them (:class:`PointRows`), instead of
    recomputing the window integrals; ``utility=False`` leaves out the utility's constant (``ξ₀`` None);
    ``cross``: the constant beside the cross term's features (:func:`operating_point`).
    """
    # discrete time: one row per step (sums: exact), whatever the method's window
    window = point_window(dataset.is_discrete, window)
    if rows is None:
        lin, raw, gain, util = _rows(dataset, window, hold)
        L = np.vstack(lin)
        groups = _groups(L.shape[0])
        FL, FR, FZ, scale = _factors(L, groups), _factors(np.vstack(raw), groups), gain.factors(groups), gain.scale()
        del L
    else:
        if rows.window != window:
            raise ValueError(f"the statistics' point rows have windows of {rows.window} intervals, not {window}")
        FL, FR, FZ, scale, groups = rows.linear, rows.raw, rows.gain, rows.scale(), rows.groups
        gain = _GainRows(dataset.trajectories, rows.ends)
        util = [tr for tr in dataset.trajectories if tr.xi is not None]
    steps = _steps(dataset)
    n, m = dataset.n, dataset.m
    model = None
    if system is not None:
        if system.n != n or system.m != m or (system.dt is None) != (not dataset.is_discrete):
            raise InputError(f"operating_point: the system ({system.n} states, {system.m} inputs, "
                             f"{'discrete' if system.dt is not None else 'continuous'} time) does not fit the data")
        model = (system.A - np.eye(n) if dataset.is_discrete else system.A, system.B)
    # Every regression works on the triangular factors of contiguous row groups (R'R = M'M: the same least
    # squares, and the same inner products for the given system's d): a deleted group is a factor left out,
    # not a copy of the per-sample rows (at 10^6 samples the copies took 10 s and 350 MB, issue 32)
    Z = gain
    x, u, c, K = _point(FL, FZ, n, m, model)
    x_raw, u_raw, _, _ = _point(FR, FZ, n, m, model)
    quadrature = np.abs(np.concatenate([x_raw - x, u_raw - u]))  # the correction's size: the rule's error
    std = _jackknife(lambda g: np.concatenate(_point(_without(FL, g), _without(FZ, g), n, m, model)[:2]), groups)
    xs = _step_point(steps, n)
    # noise in x_k biases Φ (errors in the variables), and (I - Φ)⁻¹ magnifies it on a fine grid: the
    # recursion's point serves only data whose noise is below the windows' quadrature error (where its
    # jackknife is at rounding level), and where it agrees with the windows' to within their error
    # (and their quadrature error, which the jackknife does not see); its own jackknife only then
    agree = xs is not None and std is not None and bool(
        np.all(np.abs(np.concatenate([xs, c - K @ xs]) - np.concatenate([x, u])) <= AGREE * std + 2 * quadrature))
    if agree:  # the pure expert's exact recursion, where it is the more precise of the two
        Zs = steps[0]
        gs = _groups(Zs.shape[0])
        FS, FZs = _factors(Zs, gs), (FZ if gs == groups else Z.factors(gs))
        sizes = [len(r) for r in np.array_split(np.arange(Zs.shape[0]), gs)]

        def step_rep(g):
            x_a = _step_point(_without(FS, g), n, rows=Zs.shape[0] - sizes[g])
            if x_a is None:
                raise NotIdentifiableError("offset: a deleted group leaves the recursion undetermined")
            Zg = np.vstack(_without(FZs, g))
            coef = np.linalg.lstsq(Zg[:, :n + 1], Zg[:, n + 1:], rcond=None)[0]
            return np.concatenate([x_a, coef[n] + coef[:n].T @ x_a])

        std_s = _jackknife(step_rep, gs)
        quiet = std_s is not None and bool(np.all(std_s <= QUIET * scale))
        if quiet and std_s.max() < std.max():
            x, u, std = xs, c - K @ xs, std_s
    xi0 = _utility_offset(util, x, u, cross) if utility else None
    x_std, u_std = (None, None) if std is None else (std[:n], std[n:])
    return OperatingPoint(x, u, x_std, u_std, xi0, c, scale, groups if std is not None else 0)


def _groups(rows: int) -> int:
    """Groups of the jackknife over ``rows`` window rows (fewer than 4: no jackknife, one group)."""
    return max(1, min(GROUPS, rows // 4))


def _factors(M: np.ndarray, groups: int) -> list:
    """Triangular factors of ``M``'s rows in ``groups`` contiguous groups (``np.array_split``'s), each folded
    in pieces of :data:`~ioc.core.qr.FOLD_ROWS` rows."""
    out = []
    for P in np.array_split(M, groups):
        f = Folder(M.shape[1])
        f.add(P)
        out.append(f.R)
    return out


def _without(factors: list, g: int) -> list:
    return factors[:g] + factors[g + 1:]


def _jackknife(estimate, groups: int):
    """Delete-a-group jackknife standard errors of ``estimate(deleted group)`` (None: fewer than 4 groups)."""
    if groups < 4:
        return None
    reps = []
    for g in range(groups):
        try:
            reps.append(estimate(g))
        except (NotIdentifiableError, np.linalg.LinAlgError):
            continue
    if len(reps) < 2:
        return None
    R = np.array(reps)
    g = R.shape[0]
    return np.sqrt((g - 1) / g * np.sum((R - R.mean(axis=0)) ** 2, axis=0))
