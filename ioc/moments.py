"""Window moments: the sufficient statistics every data-driven method uses (docs/design.md §2).

Each trajectory is split into consecutive windows of ``window`` sample intervals. For a
window ``[t_a, t_b]``::

    dxx = x_b x_b' - x_a x_a'      Ixx = ∫ x x' dτ      Ixu = ∫ x u' dτ

by composite Simpson for uniform sampling (``window`` even) and the trapezoid rule
otherwise. Everything is computed once, vectorised; the least-squares systems of the methods
are assembled from these arrays (or from their QR reduction, :meth:`WindowMoments.reduced`),
never from the raw samples again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import utility_features
from .errors import InputError
from .linalg import qr_reduce, svec_coeff, vech_size
from .model import MIN_WINDOW, Dataset

__all__ = ["WindowMoments", "window_moments", "UtilityRows", "utility_rows", "DEFAULT_WINDOW"]

#: Default number of sample intervals per window.
DEFAULT_WINDOW = 10

_CHUNK = 1 << 16  # windows per vectorised chunk: bounds temporary memory on 10⁶-sample data


@dataclass(frozen=True)
class WindowMoments:
    """Per-window moments of a dataset.

    Attributes
    ----------
    dxx, Ixx : ndarray, shape (w, n, n)
    Ixu : ndarray, shape (w, n, m)
    trajectory : ndarray of int, shape (w,)
        Index of the trajectory each window comes from.
    exploratory : ndarray of bool, shape (w,)
        Whether that trajectory carries a probe.
    rule : str
        ``"simpson"``, ``"trapezoid"`` or ``"mixed"`` (per trajectory).
    window : int
        Sample intervals per window.
    """

    dxx: np.ndarray
    Ixx: np.ndarray
    Ixu: np.ndarray
    trajectory: np.ndarray
    exploratory: np.ndarray
    rule: str
    window: int

    @property
    def count(self) -> int:
        return self.dxx.shape[0]

    @property
    def n(self) -> int:
        return self.Ixx.shape[1]

    @property
    def m(self) -> int:
        return self.Ixu.shape[2]

    def features(self) -> np.ndarray:
        """Matrix (w, d) of ``[svec(dxx), svec(Ixx), vec(Ixu)]`` per window.

        Every window equation of every method is ``(feature row) @ c(θ)`` for a coefficient
        vector ``c`` that depends on the unknowns θ and the current iterate, so its
        least-squares problem can be posed on :meth:`reduced` instead.
        """
        w = self.count
        return np.hstack([svec_coeff(self.dxx), svec_coeff(self.Ixx), self.Ixu.reshape(w, -1)])

    def reduced(self, mask=None) -> np.ndarray:
        """Square triangular ``Rf`` (d, d) with ``Rf'Rf = F'F``, ``F = features()[mask]``.

        ``min ||F c||`` over any linear ``c(θ)`` equals ``min ||Rf c||``: the per-iteration
        cost no longer depends on the number of windows.
        """
        F = self.features() if mask is None else self.features()[mask]
        d = F.shape[1]
        return qr_reduce((F[i:i + _CHUNK] for i in range(0, F.shape[0], _CHUNK)), out_cols=d)


def _quadrature_weights(t_win: np.ndarray, rule: str) -> np.ndarray:
    """Weights (w, L+1) of ``∫ f dτ ≈ Σ_j c_j f(t_j)`` over each window's samples."""
    h = np.diff(t_win, axis=1)
    L = h.shape[1]
    if rule == "simpson":
        c = np.ones(L + 1)
        c[1:-1:2] = 4.0
        c[2:-1:2] = 2.0
        return c[None, :] * (h.mean(axis=1, keepdims=True) / 3.0)
    W = np.zeros((t_win.shape[0], L + 1))
    W[:, :-1] += 0.5 * h
    W[:, 1:] += 0.5 * h
    return W


def window_moments(dataset: Dataset, window: int = DEFAULT_WINDOW, rule: str = "auto") -> WindowMoments:
    """Compute the window moments of every trajectory of ``dataset``.

    Parameters
    ----------
    dataset : Dataset
    window : int, default 10
        Sample intervals per window (at least 2; even for Simpson). Samples past the last
        whole window of a trajectory are not used.
    rule : {"auto", "simpson", "trapezoid"}
        ``"auto"`` picks Simpson for uniformly sampled trajectories when ``window`` is even.

    Returns
    -------
    WindowMoments
    """
    if not isinstance(dataset, Dataset):
        raise InputError(f"window_moments needs an ioc.Dataset, got {type(dataset).__name__}")
    if int(window) != window or window < MIN_WINDOW:
        raise InputError(f"window must be an integer of at least {MIN_WINDOW} sample intervals, got {window!r}")
    window = int(window)
    if rule not in ("auto", "simpson", "trapezoid"):
        raise InputError(f"rule must be 'auto', 'simpson' or 'trapezoid', got {rule!r}")
    if rule == "simpson" and window % 2:
        raise InputError(f"Simpson's rule needs an even window, got {window}")
    parts, rules = [], set()
    for idx, tr in enumerate(dataset.trajectories):
        w = (tr.k - 1) // window
        if w == 0:
            raise InputError(
                f"trajectory {tr.name or idx} has {tr.k} samples, fewer than one window of {window} intervals")
        r = rule
        if r == "auto":
            r = "simpson" if (tr.is_uniform and window % 2 == 0) else "trapezoid"
        if r == "simpson" and not tr.is_uniform:
            raise InputError(f"trajectory {tr.name or idx} is not uniformly sampled; Simpson's rule needs uniform t")
        rules.add(r)
        for start in range(0, w, _CHUNK):
            stop = min(w, start + _CHUNK)
            parts.append(_moments_chunk(tr, idx, start, stop, window, r))
    dxx, Ixx, Ixu, traj, expl = (np.concatenate(a) for a in zip(*parts))
    return WindowMoments(dxx, Ixx, Ixu, traj, expl, rules.pop() if len(rules) == 1 else "mixed", window)


def _moments_chunk(tr, idx, start, stop, L, rule):
    """Moments of windows ``start..stop-1`` of one trajectory."""
    a = start * L
    b = stop * L
    w = stop - start
    t = tr.t[a:b + 1]
    X = tr.X[a:b + 1]
    U = tr.U[a:b + 1]
    # Window j spans samples j·L .. (j+1)·L; its last sample is the next one's first.
    t_win = np.lib.stride_tricks.sliding_window_view(t, L + 1)[::L]
    W = _quadrature_weights(t_win, rule)
    body = slice(0, w * L)
    Xb = X[body].reshape(w, L, -1)
    Ub = U[body].reshape(w, L, -1)
    XW = Xb * W[:, :L, None]
    Xe, Ue = X[L::L], U[L::L]
    Ixx = np.matmul(XW.transpose(0, 2, 1), Xb) + W[:, L, None, None] * Xe[:, :, None] * Xe[:, None, :]
    Ixu = np.matmul(XW.transpose(0, 2, 1), Ub) + W[:, L, None, None] * Xe[:, :, None] * Ue[:, None, :]
    Xa = X[0:w * L:L]
    dxx = Xe[:, :, None] * Xe[:, None, :] - Xa[:, :, None] * Xa[:, None, :]
    Ixx = 0.5 * (Ixx + Ixx.transpose(0, 2, 1))
    return dxx, Ixx, Ixu, np.full(w, idx), np.full(w, tr.is_exploratory)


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


def utility_rows(dataset: Dataset) -> UtilityRows:
    """Collect the utility equations of the samples where ``xi`` is measured."""
    n, m = dataset.n, dataset.m
    pn, pm = vech_size(n), vech_size(m)
    masks = [tr.utility_mask for tr in dataset.trajectories]
    q = int(sum(mk.sum() for mk in masks))
    # Fortran order: each feature column is contiguous (fast to fill, and what LAPACK's QR reads).
    Fx, Fu = np.empty((q, pn), order="F"), np.empty((q, pm), order="F")
    xi, expl = np.empty(q), np.empty(q, bool)
    row = 0
    for tr, mask in zip(dataset.trajectories, masks):
        k = int(mask.sum())
        if not k:
            continue
        sl = slice(row, row + k)
        utility_features(tr.X[mask], Fx[sl])
        utility_features(tr.U[mask], Fu[sl])
        xi[sl] = tr.xi[mask]
        expl[sl] = tr.is_exploratory
        row += k
    if q and not np.any(xi) and np.any(Fu):
        raise InputError(f"all {q} measured utility samples are zero although the inputs are not; no cost with "
                         "R positive definite gives that (is the xi column filled in?)")
    return UtilityRows(Fx, Fu, xi, expl)
