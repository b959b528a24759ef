"""Window moments: the sufficient statistics every data-driven method uses (docs/design.md §2).

Each trajectory is split into consecutive windows of ``window`` sample intervals. For a
window ``[t_a, t_b]``::

    dxx = x_b x_b' - x_a x_a'      Ixx = ∫ x x' dτ      Ixu = ∫ x u' dτ

and, for the system check, ``dx = x_b - x_a``, ``Ix = ∫ x``, ``Iu = ∫ u``. Quadrature rules:

- ``boole`` — composite Boole (sixth order), for uniform sampling and a window of a multiple of 8
  intervals (the default there: its error is estimated exactly, by Boole's rule at twice the step);
- ``simpson`` — composite Simpson, for uniform sampling and an even window (the default there otherwise);
- ``cubic`` — each sample interval integrated with the cubic through its four nearest samples
  (fourth order on any grid): the default for irregular sampling or an odd window;
- ``trapezoid`` — available on request;
- ``sum`` — discrete time (digital controllers): ``Σ_{k=a}^{b-1}``, no quadrature error at all,
  and the windows also carry ``Iuu = Σ uu'``;
- ``foh``, ``zoh`` — a held input (:mod:`ioc.statistics.hold`): the signals between samples
  reconstructed from the interval model the samples identify, integrated exactly.

The first five assume a smooth input; the data's hold (``hold=``) picks between them and the held
input's rules. Every smooth rule is a sparse matrix of weights from samples to windows, so the
moments of any rule are one sparse product with the per-sample products ``x x'``, ``x u'``,
``u u'``, and a second, different rule of the same order estimates the first one's error
(:func:`alternative_rule`).

The feature row of a window is ``[svec δxx, svec Ixx, vec Ixu (, svec Iuu)]`` (``svec``: upper
triangle, off-diagonals doubled, so ``<M, A> = svec(M) @ vech(A)``); every window equation of
every method is that row times a coefficient vector (:mod:`ioc.equations`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import qr_reduce, triu, unvech, utility_features, vech_size
from ..core.parallel import one_blas_thread
from ..data.dataset import Dataset
from ..data.model import MIN_WINDOW
from ..errors import InputError
from .hold import Blend, HoldRule, SubSample, SubSampled, dataset_hold

__all__ = ["WindowMoments", "window_moments", "UtilityRows", "utility_rows", "DEFAULT_WINDOW", "RULES",
           "auto_rule", "check_rule", "trajectory_rule", "choose_rule", "alternative_rule", "segment_features",
           "segment_span", "sample_rows", "rule_name", "held_rule"]

#: Default number of sample intervals per window.
DEFAULT_WINDOW = 10
#: The default window shrinks until the record gives at least this many windows per unknown of the
#: policy-iteration regressor (:func:`auto_window`).
WINDOW_ROWS = 2


def auto_window(counts, needed: int, discrete: bool) -> int:
    """The window of a method's ``window`` option left at its default (docs/design.md, "Window moments").

    In discrete time, :data:`DEFAULT_WINDOW` where the trajectories' ``counts`` (samples) give at least
    ``WINDOW_ROWS × needed`` whole windows, else the longest window that does, down to one step: the
    regressor's rank cannot exceed its number of windows, so a short record cut into windows of ten steps
    is refused for want of rows although its samples determine the cost, and discrete-time windows are
    exact at any length. Where not even one-step windows give that many, the record is short whatever the
    window, and the default stays (its refusal says so). In continuous time the default stays: shorter
    windows trade rows for quadrature error, and on the review's coarse records (10–20 samples/s) two of
    the three fits they let answer failed a quadrature-limited check, and hippocampal's Newton did not
    converge on 21 samples of the F-16.
    """
    if not discrete:
        return DEFAULT_WINDOW
    intervals = np.maximum(np.asarray(counts, int) - 1, 0)
    for L in range(DEFAULT_WINDOW, 0, -1):
        if int(np.sum(intervals // L)) >= WINDOW_ROWS * needed:
            return L
    return DEFAULT_WINDOW

RULES = ("auto", "boole", "simpson", "cubic", "trapezoid")

_CHUNK = 1 << 15  # windows per vectorised chunk: bounds temporary memory on long trajectories


def auto_rule(uniform: bool, window: int) -> str:
    """The default rule of a trajectory: the highest order its grid and window allow."""
    if not uniform:
        return "cubic"
    if window % 8 == 0:
        return "boole"
    return "simpson" if window % 2 == 0 else "cubic"


def check_rule(rule: str, window: int) -> str:
    """``rule`` itself, or a clear error when it is unknown or the window does not allow it."""
    if rule not in RULES:
        raise InputError(f"rule must be one of {', '.join(RULES)}, got {rule!r}")
    if rule == "simpson" and window % 2:
        raise InputError(f"Simpson's rule needs an even window, got {window}")
    if rule == "boole" and window % 4:
        raise InputError(f"Boole's rule needs a window of a multiple of 4 intervals, got {window}")
    return rule


def trajectory_rule(name: str, uniform: bool, window: int, rule: str) -> str:
    """The rule of one trajectory (``rule`` checked by :func:`check_rule`): ``auto`` resolved, the grid checked."""
    if rule == "auto":
        return auto_rule(uniform, window)
    if rule in ("simpson", "boole") and not uniform:
        raise InputError(f"trajectory {name!r} is not uniformly sampled; {rule.capitalize()}'s rule needs uniform t")
    return rule


def rule_name(rule) -> str:
    """The name of a rule (a held input's rule is named by its hold)."""
    return rule.name if isinstance(rule, (HoldRule, SubSampled)) else rule


def held_rule(held, base: str):
    """The rule of a trajectory: the hold's (:func:`~ioc.statistics.hold.resolve_hold`), else the smooth ``base``."""
    if held is None:
        return base
    return held.rule(base) if isinstance(held, SubSample) else held


def choose_rule(trajectory, window: int, rule: str, discrete: bool) -> str:
    """The quadrature rule of one trajectory."""
    if discrete:
        return "sum"
    return trajectory_rule(trajectory.name, trajectory.is_uniform, window, rule)


def alternative_rule(rule, window: int) -> tuple[str | None, float, bool]:
    """A second rule and the factor ``f`` with ``f · (alternative − rule) ≈`` the rule's (signed) error.

    Returns ``(alternative, f, exact)``; ``exact`` is False when the estimate is only a bound.
    A held input's rule (:class:`~ioc.statistics.hold.HoldRule`) is exact for its hold up to its
    identified model; its alternative is the rule with the model identified on every second run of
    intervals, whose rows differ from the rule's by about the model's own error (``f = 1``). A
    smooth rule on data with a first-order hold below the sample grid
    (:class:`~ioc.statistics.hold.SubSampled`) adds that hold's share of ``rule − foh`` to its own
    estimate (:class:`~ioc.statistics.hold.Blend`, ``f = 1``).
    For composite Simpson over ``L = 2q`` intervals the error is ``-(q/90) h⁵ f⁗``; Simpson's 3/8
    rule at both ends with Simpson between errs by ``-(3/40 + (q-3)/90) h⁵ f⁗``, so their
    difference is ``q/3.75`` times smaller than Simpson's own error (L ≥ 6); for ``L % 4 == 0``
    Boole's rule (sixth order) gives the error directly. The per-interval cubic errs by
    ``(11/720) h⁵ f⁗`` per interval with the centred stencil and ``-(19/720) h⁵ f⁗`` with the
    stencil shifted back one sample: the difference is ``-30/11`` times the error. Discrete-time
    sums have no quadrature error.
    """
    if isinstance(rule, HoldRule):
        return rule.alternative, 1.0, True
    if isinstance(rule, SubSampled):
        alt, factor, exact = alternative_rule(rule.base, window)
        return Blend(rule, alt, factor), 1.0, exact
    if rule == "sum":
        return None, 0.0, True
    if rule == "boole":
        # composite Boole errs by c h⁶ f⁽⁶⁾ per unit length, so at twice the step by 64 times that
        if window % 8 == 0:
            return "boole2", 1.0 / 63.0, True
        return "simpson", 1.0, False  # Simpson's (far larger) error: a conservative bound
    if rule == "simpson":
        if window % 4 == 0:
            return "boole", -1.0, True
        if window >= 6:
            return "simpson38", window / 7.5, True
        return "trapezoid", -1.0, False  # L = 2: the trapezoid's (larger) error, a conservative bound
    if rule == "cubic":
        return "cubic_shifted", -11.0 / 30.0, True
    return "cubic", -1.0, True  # trapezoid: the fourth-order rule's value is nearly exact


def _cubic_interval_weights(t: np.ndarray, shift: int) -> tuple[np.ndarray, np.ndarray]:
    """Per interval ``[t_j, t_{j+1}]``: the first stencil sample and the 4 weights of ∫ of the cubic.

    The stencil is ``j-1 .. j+2`` (``shift=1``; ``j-2 .. j+1`` for ``shift=2``), moved inwards at
    the ends of the trajectory.
    """
    k = t.size
    j = np.arange(k - 1)
    s = np.clip(j - shift, 0, max(k - 4, 0))
    nodes = t[s[:, None] + np.arange(4)[None, :]] - t[j][:, None]  # relative to t_j
    return s, _cubic_weights(nodes, t[j + 1] - t[j])


def _cubic_weights(nodes: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The 4 weights of ``∫_0^h`` of the cubic through ``nodes`` (relative to the interval's start)."""
    W = np.empty((nodes.shape[0], 4))
    for i in range(4):
        others = [q for q in range(4) if q != i]
        a, b, c = (nodes[:, q] for q in others)
        e1, e2, e3 = a + b + c, a * b + a * c + b * c, a * b * c
        num = h ** 4 / 4 - e1 * h ** 3 / 3 + e2 * h ** 2 / 2 - e3 * h   # ∫_0^h (τ-a)(τ-b)(τ-c) dτ
        den = (nodes[:, i] - a) * (nodes[:, i] - b) * (nodes[:, i] - c)
        W[:, i] = num / den
    return W


def _weights(t: np.ndarray, L: int, w: int, rule: str):
    """Sparse weights ``(rows, cols, vals)``: window ``i`` = Σ over samples of ``vals · f(t_cols)``."""
    if rule in ("simpson", "boole", "boole2", "simpson38"):
        h = np.diff(t[:w * L + 1]).reshape(w, L).mean(axis=1)
        if rule == "simpson":
            c = np.ones(L + 1)
            c[1:-1:2] = 4.0
            c[2:-1:2] = 2.0
            c = c / 3.0
        elif rule == "boole":
            c = np.zeros(L + 1)
            for p in range(0, L, 4):
                c[p:p + 5] += np.array([7.0, 32.0, 12.0, 32.0, 7.0]) * 2.0 / 45.0
        elif rule == "boole2":  # Boole at twice the step (every second sample): the error estimate of Boole's
            c = np.zeros(L + 1)
            for p in range(0, L, 8):
                c[p:p + 9:2] += np.array([7.0, 32.0, 12.0, 32.0, 7.0]) * 4.0 / 45.0
        else:  # 3/8 on the first and last three intervals, Simpson between
            c = np.zeros(L + 1)
            c[0:4] += np.array([1.0, 3.0, 3.0, 1.0]) * 3.0 / 8.0
            c[L - 3:L + 1] += np.array([1.0, 3.0, 3.0, 1.0]) * 3.0 / 8.0
            for p in range(3, L - 3, 2):
                c[p:p + 3] += np.array([1.0, 4.0, 1.0]) / 3.0
        rows = np.repeat(np.arange(w), L + 1)
        cols = (np.arange(w)[:, None] * L + np.arange(L + 1)[None, :]).ravel()
        vals = (h[:, None] * c[None, :]).ravel()
        return rows, cols, vals
    if rule == "sum":
        rows = np.repeat(np.arange(w), L)
        cols = (np.arange(w)[:, None] * L + np.arange(L)[None, :]).ravel()
        return rows, cols, np.ones(rows.size)
    n_int = w * L
    if rule == "trapezoid":
        j = np.arange(n_int)
        h = t[j + 1] - t[j]
        rows = np.concatenate([j // L, j // L])
        cols = np.concatenate([j, j + 1])
        return rows, cols, np.concatenate([h / 2, h / 2])
    if t.size < 4:  # too short for a cubic: the trapezoid
        return _weights(t, L, w, "trapezoid")
    s, W = _cubic_interval_weights(t, 1 if rule == "cubic" else 2)
    j = np.arange(n_int)
    rows = np.repeat(j // L, 4)
    cols = (s[j][:, None] + np.arange(4)[None, :]).ravel()
    return rows, cols, W[j].ravel()


def segment_span(k: int, L: int, first_window: int, windows: int) -> tuple[int, int]:
    """Samples ``lo .. hi-1`` that the windows ``first_window .. +windows`` read (stencils included)."""
    return max(first_window * L - 2, 0), min((first_window + windows) * L + 3, k)


def segment_features(t, X, U, L: int, rules, first_window: int, windows: int, offset: int | None = None,
                     k: int | None = None, weights: dict | None = None, V=None):
    """Feature rows of ``windows`` consecutive windows (from ``first_window``) of one trajectory.

    ``rules`` is a sequence of rule names or the rule objects of :mod:`ioc.statistics.hold` (a held
    input's rules read the probe ``V`` too, None for none); returns ``{rule: (F, linear)}`` with ``F`` the feature
    rows (w, d) and ``linear`` the rows ``[Ix, Iu, dx]`` (w, 2n + m). The cubic stencils reach one
    sample before and two after a window. ``t, X, U`` are the whole trajectory's; or, with
    ``offset`` (and ``k``, the trajectory's sample count) given, a stretch of it that starts at
    sample ``offset`` and holds at least the samples of :func:`segment_span` (a chunk of a
    streamed trajectory). Either way the weights are those of the whole trajectory's grid.
    ``weights``: a dict the windows' quadrature weights of each rule are kept in (and taken from),
    for another call on the same samples and grid (the same windows with fresh noise).
    """
    n, m = X.shape[1], U.shape[1]
    k = t.size if k is None else int(k)
    a, b = first_window * L, (first_window + windows) * L
    lo, hi = segment_span(k, L, first_window, windows)
    o = 0 if offset is None else int(offset)
    Xs, Us = X[lo - o:hi - o], U[lo - o:hi - o]
    Vs = None if V is None else V[lo - o:hi - o]
    Qx = np.empty((hi - lo, vech_size(n)), order="F")  # column by column: contiguous writes (3x faster)
    utility_features(Xs, Qx)
    Qx = np.ascontiguousarray(Qx)  # row-major once: each sparse product would copy it so
    XU = (Xs[:, :, None] * Us[:, None, :]).reshape(hi - lo, n * m)
    ends, starts = np.arange(a + L, b + 1, L) - lo, np.arange(a, b, L) - lo
    dxx = Qx[ends] - Qx[starts]
    dx = Xs[ends] - Xs[starts]
    ts = t[lo - o:hi - o]
    out = {}
    def one(rule):
        if rule in out:
            return out[rule]
        if isinstance(rule, Blend):  # the sub-sample hold's alternative: from its parts' rows
            F, lin = one(rule.rule.base)
            Fh, linh = one(rule.rule.foh)
            Fa, lina = (F, lin) if rule.alt is None else one(rule.alt)
            f, phi = rule.factor, rule.rule.phi
            out[rule] = (F + f * (Fa - F) + phi * (F - Fh), lin + f * (lina - lin) + phi * (lin - linh))
        elif isinstance(rule, SubSampled):
            out[rule] = one(rule.base)
        elif isinstance(rule, HoldRule):
            Ixx, Ixu, Ix, Iu = rule.window_integrals(ts, Xs, Us, Vs, a - lo, windows, L)
            out[rule] = (np.hstack([dxx, Ixx, Ixu]), np.hstack([Ix, Iu, dx]))
        else:
            out[rule] = smooth(rule)
        return out[rule]

    def smooth(rule):
        # weights of these windows only: offset the windows' start, keep the trajectory's grid
        W = None if weights is None else weights.get(rule)
        if W is None:
            W = _window_block_weights(ts, L, first_window, windows, rule, lo, hi, k)
            if weights is not None:
                weights[rule] = W
        parts = [dxx, W @ Qx, W @ XU]
        if rule == "sum":
            Qu = np.empty((hi - lo, vech_size(m)), order="F")
            utility_features(Us, Qu)
            parts.append(W @ Qu)
        return np.hstack(parts), np.hstack([W @ Xs, W @ Us, dx])

    try:
        return {rule: one(rule) for rule in rules}
    finally:
        # ``one`` calls itself, so its closure is a reference cycle that would keep these chunk-sized
        # arrays until the collector runs (rarely: arrays do not count towards its thresholds)
        one = None


def _window_block_weights(ts, L, first, windows, rule, lo, hi, k):
    """Weights of windows ``first .. first+windows-1`` over samples ``lo .. hi-1`` (``ts = t[lo:hi]``).

    ``k`` is the trajectory's sample count: the cubic stencils move inwards at its ends only.
    """
    from scipy.sparse import csr_matrix

    if rule in ("cubic", "cubic_shifted"):
        if k < 4:
            return _window_block_weights(ts, L, first, windows, "trapezoid", lo, hi, k)
        shift = 1 if rule == "cubic" else 2
        j = np.arange(first * L, (first + windows) * L)  # the intervals of these windows (global)
        s = np.clip(j - shift, 0, k - 4)
        nodes = ts[(s - lo)[:, None] + np.arange(4)[None, :]] - ts[j - lo][:, None]  # relative to t_j
        Wint = _cubic_weights(nodes, ts[j + 1 - lo] - ts[j - lo])
        rows = np.repeat((j - first * L) // L, 4)
        cols = (s[:, None] + np.arange(4)[None, :]).ravel() - lo
        return csr_matrix((Wint.ravel(), (rows, cols)), shape=(windows, hi - lo))
    a = first * L
    tt = ts[a - lo:a - lo + windows * L + 1]
    rows, cols, vals = _weights(tt, L, windows, rule)
    return csr_matrix((vals, (rows, cols + a - lo)), shape=(windows, hi - lo))


def sample_rows(X, U, V, xi, gain: bool = True):
    """Per-sample rows: the gain regressor ``[X, U - V]`` and, where ξ is measured, ``[Fx, Fu, -ξ]``.

    With ``gain=False`` the gain regressor is not formed (``None`` in its place): a caller that reads
    it off other rows.
    """
    Z = None if not gain else np.hstack([X, U if V is None else U - V])
    if xi is None:
        return Z, None, None
    mask = np.isfinite(xi)
    q = int(mask.sum())
    sel = slice(None) if q == mask.size else mask  # every sample measured: views, not copies
    n, m = X.shape[1], U.shape[1]
    rows = np.empty((q, vech_size(n) + vech_size(m) + 1), order="F")
    if q:
        utility_features(X[sel], rows[:, :vech_size(n)])
        utility_features(U[sel], rows[:, vech_size(n):-1])
        rows[:, -1] = -xi[sel]
    return Z, rows, mask


def specification_rows(X, U, V, U_rows, mask, blocks: bool = False):
    """Per-sample rows of the two specification tests (docs/design.md §4.5).

    ``policy``: ``[X, V, X∘X∘X, U - V]`` — a linear expert's input owes nothing to the probe (a delay
    lets it through) nor to cubes of the state (saturation); ``utility``: ``[Fx, Fu, X⊗U, X, U, -ξ]``
    of the measured samples — a quadratic cost has no cross term and no linear term (an offset).
    ``blocks=True``: each as the tuple of its column blocks, not stacked (:class:`~ioc.core.qr.Folder`
    folds a tuple as the stacked rows, copying each block once into its buffer).
    """
    W = U if V is None else U - V
    probe = np.zeros_like(U) if V is None else V
    policy = (X, probe, X * X * X, W)  # products: ``X ** 3`` calls libm's pow for every entry (3x the time)
    if U_rows is None:
        return (policy if blocks else np.hstack(policy)), None
    sel = slice(None) if mask.all() else mask
    Xs, Us = X[sel], U[sel]
    cross = (Xs[:, :, None] * Us[:, None, :]).reshape(Xs.shape[0], -1)
    spec = (U_rows[:, :-1], cross, Xs, Us, U_rows[:, -1:])
    return (policy, spec) if blocks else (np.hstack(policy), np.hstack(spec))


@dataclass(frozen=True)
class WindowMoments:
    """Per-window moments of a dataset.

    Attributes
    ----------
    F : ndarray, shape (w, d)
        Feature rows ``[svec δxx, svec Ixx, vec Ixu (, svec Iuu)]``.
    n, m : int
    trajectory : ndarray of int, shape (w,)
        Index of the trajectory each window comes from.
    exploratory : ndarray of bool, shape (w,)
        Whether that trajectory carries a probe.
    rule : str
        ``"boole"``, ``"simpson"``, ``"cubic"``, ``"trapezoid"``, ``"sum"``, a held input's ``"foh"`` or
        ``"zoh"``, or ``"mixed"`` (per trajectory).
    window : int
        Sample intervals per window.

    See Also
    --------
    window_moments : Computes them.
    utility_rows : The utility equations, the other statistic of the data-driven methods.

    Examples
    --------
    >>> import ioc
    >>> moments = ioc.window_moments(ioc.get_scenario("f16-nondiagonal").dataset())
    >>> moments.count, moments.F.shape, moments.rule  # 6 + 6 + 3 columns for n = 3, m = 1
    (200, (200, 15), 'simpson')
    >>> moments.Ixx.shape, moments.reduced().shape
    ((200, 3, 3), (15, 15))
    """

    F: np.ndarray
    n: int
    m: int
    trajectory: np.ndarray
    exploratory: np.ndarray
    rule: str
    window: int

    @property
    def count(self) -> int:
        return self.F.shape[0]

    @property
    def discrete(self) -> bool:
        return self.rule == "sum"

    def _block(self, i):
        p = vech_size(self.n)
        if i < 2:
            return self.F[:, i * p:(i + 1) * p]
        return self.F[:, 2 * p:2 * p + self.n * self.m]

    @staticmethod
    def _unsvec(F, n):
        i, j = triu(n)
        return unvech(F / np.where(i == j, 1.0, 2.0), n)

    @property
    def dxx(self) -> np.ndarray:
        """``x_b x_b' - x_a x_a'`` per window (w, n, n)."""
        return self._unsvec(self._block(0), self.n)

    @property
    def Ixx(self) -> np.ndarray:
        """``∫ x x'`` (``Σ x x'`` in discrete time) per window (w, n, n)."""
        return self._unsvec(self._block(1), self.n)

    @property
    def Ixu(self) -> np.ndarray:
        """``∫ x u'`` per window (w, n, m)."""
        return self._block(2).reshape(-1, self.n, self.m)

    def features(self) -> np.ndarray:
        """Matrix (w, d) of the feature rows (every window equation is ``features() @ c``)."""
        return self.F

    def reduced(self, mask=None) -> np.ndarray:
        """Square triangular ``Rf`` (d, d) with ``Rf'Rf = F'F``, ``F = features()[mask]``.

        ``min ||F c||`` over any linear ``c(θ)`` equals ``min ||Rf c||``: the per-iteration
        cost no longer depends on the number of windows.
        """
        F = self.F if mask is None else self.F[mask]
        return qr_reduce((F[i:i + _CHUNK] for i in range(0, F.shape[0], _CHUNK)), out_cols=F.shape[1])


def _check_window(window, rule):
    if int(window) != window or window < 1:
        raise InputError(f"window must be a positive integer number of sample intervals, got {window!r}")
    check_rule(rule, int(window))
    return int(window)


def window_moments(dataset: Dataset, window: int = DEFAULT_WINDOW, rule: str = "auto",
                   hold: str = "auto") -> WindowMoments:
    """Compute the window moments of every trajectory of ``dataset``.

    Parameters
    ----------
    dataset : Dataset
    window : int, default 10
        Sample intervals per window (continuous time: at least 2; even for Simpson). Samples past
        the last whole window of a trajectory are not used.
    rule : {"auto", "boole", "simpson", "cubic", "trapezoid"}
        ``"auto"`` picks Simpson for uniformly sampled trajectories when ``window`` is even and the
        cubic rule otherwise. Discrete-time data (``dataset.dt``) always use sums.
    hold : {"auto", "smooth", "foh", "zoh"}
        How the input moved between samples (:mod:`ioc.statistics.hold`): a held input (``"foh"``,
        ``"zoh"``) is integrated exactly by its own rule (``rule`` must then be ``"auto"``); ``"auto"``
        decides from the data. Discrete-time data are ``"zoh"``.

    Returns
    -------
    WindowMoments

    Raises
    ------
    InputError
        A window or rule the data's grid does not allow.

    See Also
    --------
    WindowMoments : The result and its reductions.
    utility_rows : The utility equations of the same data.
    scipy.integrate.simpson : The composite rule behind ``"simpson"``.

    Examples
    --------
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()  # two trajectories of 1000 intervals
    >>> moments = ioc.window_moments(data, window=10)
    >>> moments.count, int(moments.exploratory.sum()), moments.rule
    (200, 100, 'simpson')
    >>> ioc.window_moments(data, window=8).rule
    'boole'
    """
    if not isinstance(dataset, Dataset):
        raise InputError(f"window_moments needs an ioc.Dataset, got {type(dataset).__name__}")
    window = _check_window(window, rule)
    if not dataset.is_discrete and window < MIN_WINDOW:
        raise InputError(f"window must be at least {MIN_WINDOW} sample intervals in continuous time, got {window}")
    with one_blas_thread():
        held, _ = dataset_hold(dataset, hold, rule)
    parts, rules, traj, expl = [], set(), [], []
    for idx, tr in enumerate(dataset.trajectories):
        w = (tr.k - 1) // window
        if w == 0:
            raise InputError(
                f"trajectory {tr.name or idx} has {tr.k} samples, fewer than one window of {window} intervals")
        r = held_rule(held, choose_rule(tr, window, rule, dataset.is_discrete))
        rules.add(rule_name(r))
        for start in range(0, w, _CHUNK):
            count = min(w, start + _CHUNK) - start
            parts.append(segment_features(tr.t, tr.X, tr.U, window, (r,), start, count, V=tr.V)[r][0])
        traj.append(np.full(w, idx))
        expl.append(np.full(w, tr.is_exploratory))
    return WindowMoments(np.vstack(parts), dataset.n, dataset.m, np.concatenate(traj), np.concatenate(expl),
                         rules.pop() if len(rules) == 1 else "mixed", window)


@dataclass(frozen=True)
class UtilityRows:
    """The utility equations ``<xx', S> + <uu', R> = ξ`` of every measured sample.

    Attributes
    ----------
    Fx : ndarray (q, n(n+1)/2), Fu : ndarray (q, m(m+1)/2), xi : ndarray (q,)
    exploratory : ndarray of bool (q,)
        Whether each sample comes from a trajectory with a probe.
    """

    Fx: np.ndarray
    Fu: np.ndarray
    xi: np.ndarray
    exploratory: np.ndarray

    @property
    def count(self) -> int:
        return self.xi.shape[0]

    def matrix(self) -> np.ndarray:
        """``[Fx, Fu]`` (q, p_S + p_R)."""
        return np.hstack([self.Fx, self.Fu])

    def reduced(self) -> np.ndarray:
        """Triangular factor of ``[Fx, Fu, -ξ]``: the whole utility block as a square matrix."""
        M = np.hstack([self.Fx, self.Fu, -self.xi[:, None]])
        return qr_reduce((M[i:i + _CHUNK] for i in range(0, M.shape[0], _CHUNK)), out_cols=M.shape[1])


def check_utility(count: int, all_zero: bool, inputs_nonzero: bool) -> None:
    """All-zero utility with non-zero inputs cannot come from a cost with R ≻ 0.

    Takes the running facts (how many utility samples, whether every ξ is zero, whether any
    input is not), so that the rows can be checked block by block.
    """
    if count and all_zero and inputs_nonzero:
        raise InputError(f"all {count} measured utility samples are zero although the inputs are not; no cost with "
                         "R positive definite gives that (is the xi column filled in?)")


def utility_rows(dataset: Dataset) -> UtilityRows:
    """Collect the utility equations of the samples where ``xi`` is measured.

    Parameters
    ----------
    dataset : Dataset

    Returns
    -------
    UtilityRows
        One equation ``<x x', S> + <u u', R> = ξ`` per measured sample: ``matrix()`` is its
        regressor ``[Fx, Fu]``, ``reduced()`` the triangular factor of ``[Fx, Fu, -ξ]``.

    See Also
    --------
    window_moments : The window equations of the same data.
    identifiability_report : The rank these rows reach.

    Examples
    --------
    >>> import ioc
    >>> rows = ioc.utility_rows(ioc.get_scenario("f16-nondiagonal").dataset())
    >>> rows.count, rows.matrix().shape  # every sample measured; 6 + 1 unknowns for n = 3, m = 1
    (2002, (2002, 7))
    >>> rows.reduced().shape
    (8, 8)
    """
    n = dataset.n
    pn = vech_size(n)
    parts = []
    for tr in dataset.trajectories:
        _, rows, _ = sample_rows(tr.X, tr.U, tr.V, tr.xi, gain=False)
        if rows is not None and rows.shape[0]:
            parts.append((rows, tr.is_exploratory))
    if not parts:
        m = dataset.m
        return UtilityRows(np.zeros((0, pn)), np.zeros((0, vech_size(m))), np.zeros(0), np.zeros(0, bool))
    M = np.vstack([p[0] for p in parts])
    expl = np.concatenate([np.full(p[0].shape[0], p[1]) for p in parts])
    Fx, Fu, xi = np.asfortranarray(M[:, :pn]), np.asfortranarray(M[:, pn:-1]), -M[:, -1]
    check_utility(xi.size, not np.any(xi), bool(np.any(Fu)))
    return UtilityRows(Fx, Fu, xi, expl)
