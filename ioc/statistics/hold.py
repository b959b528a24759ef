"""Input hold: how the recorded input (and probe) moved between samples (docs/design.md §4.7).

Three holds, each with its own window quadrature:

- ``smooth`` — the input is a smooth function of time (continuous feedback, a smooth probe): the
  composite rules of :mod:`ioc.statistics.moments` (Boole, Simpson, the per-interval cubic);
- ``foh`` — the probe is piecewise linear between samples and the expert's feedback acts
  continuously, ``u(t) = -K x(t) + v(t)``: python-control's ``forced_response`` of a closed loop
  given the probe on the sample grid (``scipy.signal.lsim`` likewise);
- ``zoh`` — the whole input is piecewise constant, ``u(t) = u_k`` on ``[t_k, t_k+1)``: a digital
  controller on a continuous plant, recorded in continuous time. Discrete-time data are ``zoh``
  by definition.

**Exact integration of a held input.** Under ``foh`` or ``zoh`` the state between two samples
solves a linear ODE driven by a polynomial, so the samples satisfy an exact one-step relation,
written in Cayley form (its regressor noise barely biases it):

    foh:  x_k+1 - x_k = H (x_k + x_k+1)/2 + G1 v_k + G2 (v_k+1 - v_k)
    zoh:  x_k+1 - x_k = H (x_k + x_k+1)/2 + G u_k

Least squares over every interval identifies it — exactly on noise-free data, without ``A, B``
— and with it the transition ``E = expm(M)`` of the interval's augmented state
``z = [x; v; v_k+1 - v_k]`` (foh) or ``z = [x; u]`` (zoh). ``M = logm(E)`` gives the state
anywhere in the interval, and the window integrals are Gauss–Legendre sums, interval by interval,
of the reconstruction

    x(θ) = (1-θ) x_k + θ x_k+1 + D(θ) z_k,      D(θ) = Ψ(θ) - (1-θ) [I 0] - θ Ψ(1)

(the chord through the recorded samples plus the model's departure from it, zero at both ends)
and ``u(θ) = (1-θ) u_k + θ u_k+1 - K̂ D(θ) z_k`` (foh: the feedback follows the state) or
``u(θ) = u_k`` (zoh). The error left is the identified model's: the alternative rule
(:attr:`HoldRule.alternative`) is the same reconstruction with the model identified from every
second interval only, whose rows differ from the full model's by about the full model's own error.

**Deciding the hold** (``hold="auto"``, :func:`decide_hold`). The samples of a held input are
those of a smooth one; what differs is how the state responds. Over windows of
:data:`DETECT_WINDOW` intervals (every start), ``x_b - x_a`` is regressed on ``∫x`` (trapezoid
with Gregory's end correction), ``∫v`` (trapezoid), ``h (v_b - v_a)`` and the probe's Gregory
correction ``h (v_b+1 - v_b-1 - v_a+1 + v_a-1)``. The probe is known exactly, so only the state
carries noise. Relative to the coefficient of ``∫v`` (``B``), the coefficient of the difference is
``-1/2`` for ``zoh`` (a held input is the trapezoid minus half its end jump) and ``≈ 0``
otherwise; that of the correction is ``-1/24`` for a smooth probe (Euler–Maclaurin) and ``0`` for
``foh``. Standard errors come from a jackknife over contiguous blocks of the data (coloured noise
included). The hold is ``zoh`` or ``foh`` only when the data reject the alternatives by
:data:`DETECT_Z` standard errors; otherwise it is ``smooth`` ("cannot tell"), the rule for which a
wrong call costs least.

**A hold below the sample grid.** A probe linear between points ``r`` times finer than the samples
(python-control's ``forced_response`` on a finer grid) is smooth at the samples' scale, but its
ratio is ``-(1 - 1/r²)/24``: the data show the share ``1/r²`` of a first-order hold's effect
(``diagnostics["hold"]["subsample"]``, the smooth probe's own ``O((hω)²)`` departure removed). The
window rows then lie that share of the way from the smooth rule's to the ``foh`` rule's, so the
smooth rules keep their rows and their error estimate takes in ``share · (smooth − foh)``
(:class:`SubSampled`, :class:`Blend`).
"""

from __future__ import annotations

import copy
import threading
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..core.linalg import utility_features, vech_size
from ..core.qr import Folder, fold, qr_factor
from ..errors import InputError

__all__ = ["HOLDS", "HoldRule", "HoldRegressions", "SubSample", "SubSampled", "Blend", "check_hold", "decide_hold",
           "hold_rules", "resolve_hold", "dataset_hold", "DETECT_WINDOW", "DETECT_Z"]

HOLDS = ("auto", "smooth", "foh", "zoh")

#: Sample intervals of the detection's windows: the zero-order hold's signature grows with the
#: window while the state's noise does not.
DETECT_WINDOW = 10

#: Standard errors (jackknife) by which the data must reject the other holds for ``foh``/``zoh``.
DETECT_Z = 6.0

#: Blocks of the detection's jackknife.
JACKKNIFE_BLOCKS = 32

#: Largest relative step of the probe between samples (``rms Δv / rms v ≈ h ω``) at which the
#: detection's expansions in ``h ω`` still tell the holds apart.
MAX_PROBE_STEP = 0.5

#: Intervals per run of the half of the data the alternative rule's model is identified on
#: (every second run): within a run the one-step rows' noise telescopes as it does over the whole
#: trajectory, which every second interval alone would lose (its model's error would be 5-50 times
#: the full model's).
HALF_BLOCK = 128

#: Samples of an in-memory trajectory fed to the regressions at a time (:func:`dataset_hold`).
PIECE_SAMPLES = 1 << 16

#: The smooth probe's ratio is ``-(1 + SMOOTH_CURVATURE (hω)²)/24`` (Euler–Maclaurin, one frequency).
SMOOTH_CURVATURE = 11 / 60

#: Smallest share of a first-order hold's effect (a hold ``MIN_SUBSAMPLE**-0.5`` times finer than the
#: samples) that the smooth rules' error estimate takes in: smooth probes show at most a few 1e-4.
MIN_SUBSAMPLE = 1e-3

#: Gauss–Legendre nodes per (sub)interval, and the largest ``‖M‖`` a sub-interval may span.
_NODES = 3
_SPAN = 0.05

#: Windows per piece of a hold rule's features: bounds the reconstructed samples held at once.
_PIECE = 256


def check_hold(hold, discrete: bool = False) -> str:
    """``hold`` itself, or an :class:`~ioc.errors.InputError` naming a bad value.

    Discrete-time data hold their input by definition: only ``"auto"`` and ``"zoh"`` apply.
    """
    if not isinstance(hold, str) or hold not in HOLDS:
        raise InputError(f"hold must be one of {', '.join(repr(h) for h in HOLDS)}, got {hold!r}")
    if discrete and hold not in ("auto", "zoh"):
        raise InputError(f"hold={hold!r} does not apply to discrete-time data, whose input holds over each "
                         "sampling period by definition (hold='zoh' or 'auto')")
    return hold


# --------------------------------------------------------------------------------------------
# the regressions, accumulated over trajectories arriving in pieces
# --------------------------------------------------------------------------------------------

class HoldRegressions:
    """Triangular factors of the detection's and the identification's rows over a set of trajectories.

    Trajectories are announced with :meth:`begin` and fed in order, whole or in pieces
    (:meth:`add`); two sets over disjoint trajectories :meth:`merge`. Rows:

    - detection (per block of ``block`` samples of a trajectory):
      ``[∫x, ∫v, h (v_b - v_a), h (v_b+1 - v_b-1 - v_a+1 + v_a-1) | x_b - x_a]`` over every window of
      :data:`DETECT_WINDOW` intervals (see the module notes);
    - identification, in alternate runs of :data:`HALF_BLOCK` intervals:
      ``[x̄, v_k, v_k+1 - v_k, u_k | x_k+1 - x_k]``, ``x̄`` the mean of the interval's end samples
      (foh regresses on the first three blocks, zoh on ``x̄`` and ``u_k``).
    """

    def __init__(self, n: int, m: int, block: int = 1 << 12):
        self.n, self.m, self.block = n, m, max(int(block), 4 * DETECT_WINDOW)
        self.detect = {}  # (trajectory, block) -> Folder
        self.ident = {run: Folder(2 * n + 3 * m) for run in ("even", "odd")}
        self.steps = []  # per trajectory: (smallest, largest) sample step
        self.probe = np.zeros(4)  # Σ |v|², Σ |Δv|², Σ |Δ²v|², Σ |Δ³v|² (the probe's steps and spectrum)
        self.cur = None

    def begin(self, key):
        """Announce the next trajectory (``key``: a stable id, e.g. its index)."""
        self.cur = {"key": key, "buf": None, "g0": 0, "next_j": 0, "next_a": 1, "lo": np.inf, "hi": -np.inf}

    def add(self, t, X, U, V):
        """The next samples of the announced trajectory (``V`` None: no probe)."""
        c = self.cur
        W = np.zeros_like(U) if V is None else V
        parts = (t, X, U, W)
        if c["buf"] is not None:
            parts = tuple(np.concatenate([b, p]) for b, p in zip(c["buf"], parts))
        t, X, U, W = parts
        g0, k = c["g0"], t.size
        if k >= 2:
            steps = np.diff(t)
            c["lo"], c["hi"] = min(c["lo"], float(steps.min())), max(c["hi"], float(steps.max()))
        self._intervals(t, X, U, W, g0, c)
        self._windows(t, X, W, g0, c)
        keep = min(c["next_j"], c["next_a"] - 1) - g0  # the first sample a later row still reads
        keep = int(np.clip(keep, 0, k))
        c["buf"] = tuple(p[keep:] for p in parts)
        c["g0"] = g0 + keep

    def end(self):
        """The announced trajectory is complete."""
        c = self.cur
        if np.isfinite(c["lo"]):
            self.steps.append((c["lo"], c["hi"]))
        self.cur = None

    def _intervals(self, t, X, U, W, g0, c):
        j0, j1 = c["next_j"] - g0, t.size - 1  # intervals j .. j+1 inside the buffer, j0 <= j < j1
        if j1 <= j0:
            return
        # the intervals are consecutive: slices (views), not gathers of every sample (issue 32)
        now, nxt = slice(j0, j1), slice(j0 + 1, j1 + 1)
        Xm = (X[now] + X[nxt]) / 2
        dX = X[nxt] - X[now]
        dW = W[nxt] - W[now]
        rows = np.hstack([Xm, W[now], dW, U[now], dX])
        even = ((np.arange(j0, j1) + g0) // HALF_BLOCK) % 2 == 0  # runs of intervals: their noise telescopes
        # gathered by index: a boolean mask's gather of rows took about three times as long (issue 32)
        self.ident["even"].add(rows.take(np.flatnonzero(even), axis=0))
        self.ident["odd"].add(rows.take(np.flatnonzero(~even), axis=0))
        self.probe[:2] += [float(np.sum(W[now] ** 2)), float(np.sum(dW ** 2))]
        c["next_j"] = g0 + t.size - 1

    def _windows(self, t, X, W, g0, c):
        L = DETECT_WINDOW
        a0, a1 = c["next_a"] - g0, t.size - L - 1  # windows a .. a+L (a0 <= a < a1), stencils a-1 .. a+L+1
        if a1 <= a0:
            return

        def at(shift):  # the samples a + shift of every window: a slice (a view), not a gather (issue 32)
            return slice(a0 + shift, a1 + shift)

        A, B = at(0), at(L)
        h = ((t[B] - t[A]) / L)[:, None]
        XW = np.hstack([X, W])
        trap = np.vstack([np.zeros((1, XW.shape[1])), np.cumsum((XW[1:] + XW[:-1]) / 2, axis=0)])
        n = X.shape[1]
        T = trap[B] - trap[A]
        Ix = h * (T[:, :n] - (X[at(L + 1)] - X[at(L - 1)] - X[at(1)] + X[at(-1)]) / 24)
        # the rows as column blocks: a folder copies each into its buffer once (no stacked copy)
        rows = (Ix, h * T[:, n:], h * (W[B] - W[A]), h * (W[at(L + 1)] - W[at(L - 1)] - W[at(1)] + W[at(-1)]),
                X[B] - X[A])
        d2 = W[at(1)] - 2 * W[A] + W[at(-1)]  # at every start once: the probe's higher differences
        d3 = W[at(2)] - 3 * W[at(1)] + 3 * W[A] - W[at(-1)]
        self.probe[2:] += [float(np.sum(d2 ** 2)), float(np.sum(d3 ** 2))]
        blocks = (np.arange(a0, a1) + g0) // self.block
        cuts = np.flatnonzero(np.diff(blocks)) + 1
        edges = np.r_[0, cuts, blocks.size]
        cols = sum(P.shape[1] for P in rows)
        for r0, r1 in zip(edges[:-1], edges[1:]):
            key = (c["key"], int(blocks[r0]))
            if key not in self.detect:
                self.detect[key] = Folder(cols)
            self.detect[key].add(tuple(P[r0:r1] for P in rows))
        c["next_a"] = g0 + t.size - L - 1

    def merge(self, other: HoldRegressions) -> HoldRegressions:
        """Fold ``other`` (other trajectories) into this set."""
        for key, f in other.detect.items():
            self.detect[key] = f
        for key, f in self.ident.items():
            g = other.ident[key]
            f.R, f.rows = fold(f.R, g.R), f.rows + g.rows
        self.steps += other.steps
        self.probe = self.probe + other.probe
        return self

    def step(self):
        """The one uniform sampling step of every trajectory, or None (irregular or different steps)."""
        if not self.steps:
            return None
        lo, hi = min(s[0] for s in self.steps), max(s[1] for s in self.steps)
        return 0.5 * (lo + hi) if hi - lo <= 1e-9 * hi else None


# --------------------------------------------------------------------------------------------
# the decision
# --------------------------------------------------------------------------------------------

def _ratios(R, n, m):
    """``(zoh ratio, smooth ratio, ρ(A))`` from the factor of the detection rows (``A`` the coefficient of ``∫x``)."""
    p = n + 3 * m
    R = np.vstack([R, np.zeros((max(0, R.shape[1] - R.shape[0]), R.shape[1]))])
    Z, Y = R[:p, :p], R[:p, p:]
    scale = np.linalg.norm(Z, axis=0)
    scale[scale == 0] = 1.0
    theta = np.linalg.lstsq(Z / scale, Y, rcond=None)[0] / scale[:, None]
    H, G1, G2, G3 = theta[:n].T, theta[n:n + m].T, theta[n + m:n + 2 * m].T, theta[n + 2 * m:].T
    d = float(np.sum(G1 * G1))
    if not d > 0:
        return np.nan, np.nan, np.nan
    # the expansions are in h·λ(A): the spectral radius, not the norm (a stiff mode in unbalanced units,
    # a quarter-car's wheel at 70 rad/s, has ‖A‖ ≈ 4600 and would hide every hold at h = 1 ms)
    return float(np.sum(G2 * G1) / d), float(np.sum(G3 * G1) / d), float(np.max(np.abs(np.linalg.eigvals(H))))


def _groups(detect: dict, count: int) -> list:
    """The detection blocks' factors combined into at most ``count`` contiguous groups."""
    keys = sorted(detect)
    cols = detect[keys[0]].R.shape[1]
    out = []
    for part in np.array_split(np.arange(len(keys)), min(count, len(keys))):
        R = np.zeros((0, cols))
        for i in part:
            R = fold(R, detect[keys[i]].R)
        out.append(R)
    return out


def _shows_subsample(info: dict) -> bool:
    """Whether smooth data show a first-order hold below the sample grid (a share of its effect).

    Two standard errors, not :data:`DETECT_Z`: this widens an error estimate, it decides nothing.
    """
    share = info.get("subsample", 0.0)
    return bool(max(2 * info.get("subsample_se", np.inf), MIN_SUBSAMPLE) < share < 0.5)


def decide_hold(regs: HoldRegressions) -> dict:
    """The hold the data show (see the module notes): ``{"hold", "how", ...}`` with the evidence.

    ``zoh_ratio`` and ``smooth_ratio`` are the two coefficient ratios (expected ``-1/2`` under a
    zero-order hold, ``-1/24`` for a smooth probe, ``0`` otherwise), each with its jackknife
    standard error.
    """
    n, m = regs.n, regs.m
    h = regs.step()
    if h is None:
        return {"hold": "smooth", "how": "assumed: the trajectories do not share one uniform sampling step, which "
                                         "the held-input rules need"}
    if not regs.detect or not regs.probe[0] > 0:
        return {"hold": "smooth", "how": "assumed: without a known probe the hold cannot be told from the data"}
    speed = float(np.sqrt(regs.probe[1] / regs.probe[0]))
    if speed > MAX_PROBE_STEP:
        return {"hold": "smooth", "how": f"assumed: the probe moves by {speed:.2g} of its size per sample, too fast "
                                         "for the sampling to tell the holds apart"}
    groups = _groups(regs.detect, JACKKNIFE_BLOCKS)
    cols = groups[0].shape[1]
    total = np.zeros((0, cols))
    for R in groups:
        total = fold(total, R)
    rz, rs, normH = _ratios(total, n, m)
    B = len(groups)
    if not np.isfinite(rz) or B < 3:
        return {"hold": "smooth", "how": "assumed: the data are too short or the probe too weak to tell the hold"}
    # leave one group out: prefix and suffix factors
    prefix, suffix = [np.zeros((0, cols))], [np.zeros((0, cols))] * (B + 1)
    for b in range(B):
        prefix.append(fold(prefix[-1], groups[b]))
    for b in range(B - 1, -1, -1):
        suffix[b] = fold(suffix[b + 1], groups[b])
    jk = np.array([_ratios(qr_factor(np.vstack([prefix[b], suffix[b + 1]]), cols), n, m)[:2] for b in range(B)])
    if not np.all(np.isfinite(jk)):
        return {"hold": "smooth", "how": "assumed: a part of the data alone does not determine the probe's effect"}
    se = np.sqrt((B - 1) / B * np.sum((jk - jk.mean(axis=0)) ** 2, axis=0))
    se = np.maximum(se, 1e3 * np.finfo(float).eps)
    hA = h * normH
    # the continuous inputs' ratio departs from 0, the smooth probe's from -1/24, by O(h‖A‖)
    t_cont = max(abs(rz) - (0.05 + hA), 0.0) / se[0]
    t_smooth = max(abs(rs + 1 / 24) - (0.1 + hA) / 24, 0.0) / se[1]
    # the share of a first-order hold's effect the probe shows: 1/r² for a probe linear between points r
    # times finer than the samples, 0 for a smooth one; Euler–Maclaurin at the probe's frequencies
    # gives the smooth ratio -(1 + 0.1833 (hω)²)/24, (hω)² the probe's Σ|Δ³v|² / Σ|Δ²v|²
    hw2 = regs.probe[3] / regs.probe[2] if regs.probe[2] > 0 else 0.0
    share = 1 + 24 * rs + SMOOTH_CURVATURE * hw2
    evidence = {"zoh_ratio": rz, "zoh_ratio_se": float(se[0]), "smooth_ratio": rs, "smooth_ratio_se": float(se[1]),
                "step_norm": hA, "subsample": float(share), "subsample_se": float(24 * se[1])}
    if rz < -0.25 and t_cont > DETECT_Z:
        how = (f"from the data: the state responds to the input as to a zero-order hold (ratio {rz:.3g} ± "
               f"{se[0]:.2g}, -1/2 for a held input, 0 for a continuous one)")
        return {"hold": "zoh", "how": how, **evidence}
    if abs(rs) < 1 / 48 and t_smooth > DETECT_Z:
        how = (f"from the data: the probe acts as piecewise linear between samples (ratio {rs:.3g} ± {se[1]:.2g}, "
               "0 for a first-order hold, -1/24 for a smooth probe)")
        return {"hold": "foh", "how": how, **evidence}
    how = (f"from the data: no hold shown (ratios {rz:.3g} ± {se[0]:.2g} against -1/2 for a zero-order hold, "
           f"{rs:.3g} ± {se[1]:.2g} against 0 for a first-order one); smooth assumed")
    if _shows_subsample(evidence):
        how += (f"; the probe shows {share:.2g} of a first-order hold's effect (held first-order on a grid about "
                f"{share ** -0.5:.3g} times finer than the samples'), which the quadrature error estimate includes")
    return {"hold": "smooth", "how": how, **evidence}


# --------------------------------------------------------------------------------------------
# the rules
# --------------------------------------------------------------------------------------------

@dataclass(eq=False)
class HoldRule:
    """The exact window quadrature of a held input (see the module notes).

    Attributes
    ----------
    name : {"foh", "zoh"}
    h : float
        Sampling step the model was identified at.
    theta, weights : ndarray (q,)
        Gauss–Legendre nodes on [0, 1] and their weights (summing to 1).
    D : ndarray (q, n, p)
        The model's departure from the chord at each node, acting on ``z_k``.
    C : ndarray (m, n) or None
        ``-K̂`` (foh: the input follows the state between samples), None (zoh).
    rank : int
        Rank of the identification's regressors (``p`` when every direction is identified).
    alternative : HoldRule or None
        The same rule with the model identified on every second interval (the error estimate).
    """

    name: str
    h: float
    theta: np.ndarray
    weights: np.ndarray
    D: np.ndarray
    C: np.ndarray | None
    rank: int
    alternative: HoldRule | None = field(default=None, repr=False)

    def window_integrals(self, t, X, U, V, a: int, windows: int, L: int):
        """``(Ixx svec, Ixu vec, Ix, Iu)`` of ``windows`` windows of ``L`` intervals from sample ``a``."""
        n, m = X.shape[1], U.shape[1]
        out = [np.empty((windows, vech_size(n))), np.empty((windows, n * m)), np.empty((windows, n)),
               np.empty((windows, m))]
        q = self.theta.size
        for w0 in range(0, windows, _PIECE):
            w1 = min(windows, w0 + _PIECE)
            s = slice(a + w0 * L, a + w1 * L)
            e = slice(a + w0 * L + 1, a + w1 * L + 1)
            N = (w1 - w0) * L
            x0, x1, u0, u1 = X[s], X[e], U[s], U[e]
            if self.name == "foh":
                W = np.zeros((N + 1, m)) if V is None else V[a + w0 * L:a + w1 * L + 1]
                Z = np.hstack([x0, W[:-1], W[1:] - W[:-1]])
            else:
                Z = np.hstack([x0, u0])
            th = self.theta[None, :, None]
            dev = np.einsum("jab,kb->kja", self.D, Z)
            xt = (1 - th) * x0[:, None] + th * x1[:, None] + dev  # (N, q, n)
            if self.C is not None:
                ut = (1 - th) * u0[:, None] + th * u1[:, None] + dev @ self.C.T
            else:
                ut = np.broadcast_to(u0[:, None], (N, q, m))
            hw = (np.diff(t[a + w0 * L:a + w1 * L + 1])[:, None] * self.weights[None]).reshape(w1 - w0, L * q)
            Qx = np.empty((N * q, vech_size(n)))
            utility_features(xt.reshape(N * q, n), Qx)
            out[0][w0:w1] = np.einsum("wr,wrp->wp", hw, Qx.reshape(w1 - w0, L * q, -1))
            XU = (xt[..., :, None] * ut[..., None, :]).reshape(w1 - w0, L * q, n * m)
            out[1][w0:w1] = np.einsum("wr,wrp->wp", hw, XU)
            out[2][w0:w1] = np.einsum("wr,wrp->wp", hw, xt.reshape(w1 - w0, L * q, n))
            out[3][w0:w1] = np.einsum("wr,wrp->wp", hw, np.ascontiguousarray(ut).reshape(w1 - w0, L * q, m))
        return out


@dataclass(eq=False)
class SubSample:
    """Smooth-input data whose probe shows a share ``phi`` of a first-order hold's effect.

    A probe held first-order on a grid ``r`` times finer than the samples differs from a smooth one
    by ``1/r²`` of what a hold on the sample grid makes: its window rows are those of the smooth rule
    moved by about ``phi · (foh − smooth)``. The smooth rules keep their rows; their error estimate
    takes in that move (:class:`SubSampled`).
    """

    foh: HoldRule
    phi: float

    def rule(self, base: str) -> SubSampled:
        return SubSampled(base, self.foh, self.phi)


@dataclass(eq=False)
class SubSampled:
    """The smooth rule ``base`` on data with a sub-sample first-order hold (its rows are ``base``'s)."""

    base: str
    foh: HoldRule
    phi: float

    @property
    def name(self) -> str:
        return self.base


@dataclass(eq=False)
class Blend:
    """The alternative of a :class:`SubSampled` rule: rows ``F + f (F_alt − F) + phi (F − F_foh)``.

    ``F`` the base rule's rows, ``F_alt`` its own alternative's (``f`` its factor): the difference
    from ``F`` is the base rule's error estimate plus the sub-sample hold's (signed: the truth is
    nearer ``F + phi (F_foh − F)``).
    """

    rule: SubSampled
    alt: str | None
    factor: float


def _nodes(span: float):
    """Gauss–Legendre nodes and weights on [0, 1], in enough sub-intervals for a model of size ``span``."""
    parts = int(np.clip(np.ceil(span / _SPAN), 1, 64))
    x, w = np.polynomial.legendre.leggauss(_NODES)
    theta = ((np.arange(parts)[:, None] + (x[None] + 1) / 2) / parts).ravel()
    return theta, np.tile(w / (2 * parts), parts)


def _rule(name, R, rows, n, m, h, C):
    """The hold rule of the identification factor ``R`` (None when the rows cannot determine one)."""
    from scipy.linalg import expm, logm

    p = R.shape[1] - n
    if rows <= p:
        return None
    R = np.vstack([R, np.zeros((max(0, R.shape[1] - R.shape[0]), R.shape[1]))])
    Z, Y = R[:p, :p], R[:p, p:]
    scale = np.linalg.norm(Z, axis=0)
    scale[scale == 0] = 1.0
    sol, _, rank, _ = np.linalg.lstsq(Z / scale, Y, rcond=None)
    theta = (sol / scale[:, None]).T  # (n, p): x_k+1 - x_k = H x̄ + G [w]
    H, G = theta[:, :n], theta[:, n:]
    I = np.eye(n)
    left = I - H / 2
    try:
        Phi = np.linalg.solve(left, I + H / 2)
        Gam = np.linalg.solve(left, G)
    except np.linalg.LinAlgError:
        return None
    E = np.eye(p)
    E[:n, :n], E[:n, n:] = Phi, Gam
    if name == "foh":
        E[n:n + m, n + m:] = np.eye(m)  # v_k+1 = v_k + (v_k+1 - v_k)
    with np.errstate(all="ignore"):
        M = logm(E)
    if not np.all(np.isfinite(M)) or np.abs(np.imag(M)).max(initial=0.0) > 1e-8 * max(np.abs(M).max(), 1.0):
        return None
    M = np.real(M)
    theta_q, weights = _nodes(float(np.linalg.norm(M[:n], 2)))  # the probe's block is polynomial: exact
    P0 = np.zeros((n, p))
    P0[:, :n] = I
    Psi = np.array([expm(a * M)[:n] for a in theta_q])
    D = Psi - (1 - theta_q)[:, None, None] * P0 - theta_q[:, None, None] * E[:n]
    return HoldRule(name, h, theta_q, weights, D, C if name == "foh" else None, int(rank))


def hold_rules(regs: HoldRegressions, hold: str, gain):
    """``HoldRule`` of ``hold`` (its :attr:`~HoldRule.alternative` set) identified from ``regs``, or None.

    ``gain``: the expert gain ``K̂`` (m, n), the foh input's feedback between samples.
    """
    n, m = regs.n, regs.m
    h = regs.step()
    if h is None:
        return None
    C = None if gain is None else -np.asarray(gain, float).reshape(m, n)
    if hold == "foh" and C is None:
        return None
    even, odd = regs.ident["even"], regs.ident["odd"]
    cols = np.r_[0:n + 2 * m] if hold == "foh" else np.r_[0:n, n + 2 * m:n + 3 * m]
    cols = np.r_[cols, n + 3 * m:2 * n + 3 * m]

    def factor(R):  # the factor of the hold's columns: R'R restricted to them is their Gram
        return qr_factor(R[:, cols], cols.size)

    full = _rule(hold, factor(fold(even.R, odd.R)), even.rows + odd.rows, n, m, h, C)
    if full is None:
        return None
    full.alternative = _rule(hold, factor(even.R), even.rows, n, m, h, C)
    return full


def resolve_hold(regs: HoldRegressions | None, hold: str, gain, discrete: bool = False):
    """``(rule or None, info)``: the hold's rule (None: the smooth rules) and ``diagnostics["hold"]``.

    For smooth data whose probe shows a sub-sample first-order hold the rule is a
    :class:`SubSample` (the smooth rules, with that hold in their error estimate).

    An explicit ``"foh"``/``"zoh"`` whose rule the data cannot give (irregular sampling, too few
    samples) is an :class:`~ioc.errors.InputError`; ``"auto"`` then falls back to ``"smooth"``.
    """
    if discrete:
        return None, {"hold": "zoh", "requested": hold, "how": "discrete-time data: the input holds over each "
                                                                "sampling period by definition"}
    if hold == "smooth":
        return None, {"hold": "smooth", "requested": hold, "how": "as requested"}
    if hold == "auto":
        info = {**decide_hold(regs), "requested": "auto"}
        if info["hold"] == "smooth":
            if _shows_subsample(info):
                foh = hold_rules(regs, "foh", gain)
                if foh is not None:
                    return SubSample(foh, info["subsample"]), info
            return None, info
    else:
        info = {"hold": hold, "requested": hold, "how": "as requested"}
    rule = hold_rules(regs, info["hold"], gain)
    if rule is None:
        if hold != "auto":
            why = ("the trajectories do not share one uniform sampling step" if regs.step() is None else
                   "the data do not determine the interval's model (too few samples, degenerate data, or a "
                   "sampling step too coarse for the dynamics)")
            raise InputError(f"hold={hold!r} needs uniformly sampled trajectories from which the held input's "
                             f"interval model can be identified: {why}")
        return None, {**info, "hold": "smooth", "how": info["how"] + "; but the interval model could not be "
                                                                     "identified, so smooth is assumed"}
    p = rule.D.shape[2]
    if rule.rank < p:
        info["note"] = (f"the interval model is identified in {rule.rank} of {p} directions (the rest at minimum "
                        "norm): record probed trajectories")
    return rule, info


def dataset_hold(dataset, hold: str = "auto", rule: str = "auto"):
    """``(rule or None, info)`` of an in-memory dataset: :func:`resolve_hold` on its samples.

    ``rule``: the smooth rule asked for; any but ``"auto"`` means a smooth input (a held one is an
    :class:`~ioc.errors.InputError`).
    """
    discrete = dataset.is_discrete
    hold = check_hold(hold, discrete)
    key = (hold, rule)
    with _LAST_LOCK:
        ref, last_key, last = _LAST
    if ref is not None and ref() is dataset and last_key == key:
        return last[0], copy.deepcopy(last[1])
    out = _dataset_hold(dataset, hold, rule, discrete)
    with _LAST_LOCK:  # a dataset and its arrays are immutable: its hold is the same the next time it is asked
        _LAST[:] = [weakref.ref(dataset), key, (out[0], copy.deepcopy(out[1]))]
    return out


#: The last dataset's resolved hold: the statistics and the operating-point check of one fit both ask
#: for it, and at 10⁶ samples its regressions take half a second (issue 32).
_LAST = [None, None, None]
_LAST_LOCK = threading.Lock()


def _dataset_hold(dataset, hold, rule, discrete):
    if rule != "auto" and not discrete:
        if hold in ("foh", "zoh"):
            raise InputError(f"rule={rule!r} integrates a smooth input; hold={hold!r} has its own rule (leave rule "
                             "'auto')")
        return None, {"hold": "smooth", "requested": hold, "how": f"rule={rule!r} given: a smooth input's rule"}
    if discrete or hold == "smooth":
        return resolve_hold(None, hold, None, discrete)
    n, m = dataset.n, dataset.m
    regs = HoldRegressions(n, m, block=max(dataset.n_samples // JACKKNIFE_BLOCKS, 1))
    gain = Folder(n + m)
    for idx, tr in enumerate(dataset):
        V = tr.V if tr.is_exploratory else None
        regs.begin(idx)
        # in pieces, as a streamed log is fed: the rows of a whole 10^6-sample trajectory at once held
        # about 240 MB beside the data
        for a in range(0, tr.k, PIECE_SAMPLES):
            b = a + PIECE_SAMPLES
            # each piece copied once into contiguous arrays: a read CSV's columns are strided views of its table
            t, X, U = (np.ascontiguousarray(v[a:b]) for v in (tr.t, tr.X, tr.U))
            regs.add(t, X, U, None if V is None else np.ascontiguousarray(V[a:b]))
            gain.add((tr.X[a:b], tr.expert_input[a:b]))  # column blocks: folded as stacked, never stacked
        regs.end()
    R = gain.factor
    K = None
    if R.shape[0] >= n:
        K = -np.linalg.lstsq(R[:n, :n], R[:n, n:], rcond=None)[0].T
    return resolve_hold(regs, hold, K)
