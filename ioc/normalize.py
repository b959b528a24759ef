"""Internal unit normalisation, so that data in extreme units stay within double precision.

With ``x = Dx x̃``, ``u = Du ũ`` and ``ξ = c ξ̃`` the problem in scaled units has
``S̃ = Dx S Dx / c``, ``R̃ = Du R Du / c``, ``P̃ = Dx P Dx / c``, ``K̃ = Du⁻¹ K Dx`` and
``Ã = Dx⁻¹ A Dx``, ``B̃ = Dx⁻¹ B Du``. :func:`normalized` wraps a method so that it runs in
units where every channel has an RMS near one (and ``c`` makes ``S̃, R̃`` of order one) and
maps the answer back. Scales are powers
of ten, and data already within [1e-2, 1e2] are left as they are, so well-scaled problems
(the paper's F-16 among them) run exactly as written. The convex and trajectory methods then
give the same answer in any units; the hippocampal iteration's default start (S0 = I,
R0 = 0.8 I) and fixed step α are not unit-free, so on the same data in other units it can
need ``alpha="auto"`` or another start.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .errors import SolverError
from .model import Dataset, LinearSystem, Trajectory

__all__ = ["Scaling", "normalized"]

_LOW, _HIGH = 1e-2, 1e2


def _rms(arrays, axis=0):
    """Root mean square over rows of a sequence of arrays, safe against over- and underflow."""
    arrays = [np.asarray(a, float) for a in arrays]
    big = np.max([np.abs(a).max(axis=axis) for a in arrays], axis=0)
    big = np.where(np.isfinite(big) & (big > 0), big, 1.0)
    k = sum(a.shape[0] for a in arrays)
    return big * np.sqrt(sum(np.sum((a / big) ** 2, axis=axis) for a in arrays) / k)


def _decade(rms):
    rms = np.asarray(rms, float)
    out = np.ones_like(rms)
    bad = (rms > 0) & ((rms < _LOW) | (rms > _HIGH))
    out[bad] = 10.0 ** np.round(np.log10(rms[bad]))
    return out


@dataclass(frozen=True)
class Scaling:
    """Diagonal state and input scales and a cost scale (``x = Dx x̃``, ``u = Du ũ``, ``ξ = c ξ̃``)."""

    dx: np.ndarray
    du: np.ndarray
    c: float

    @classmethod
    def from_dataset(cls, dataset: Dataset) -> Scaling:
        dx = _decade(_rms([tr.X for tr in dataset]))
        du = _decade(_rms([tr.U for tr in dataset]))
        c = 1.0
        if dataset.has_utility:
            # The cost unit relative to the (scaled) quadratic forms it weighs, so that the scaled
            # S̃ and R̃ are of order one whatever the units of ξ: c ≈ rms(ξ) / mean(|x̃|² + |ũ|²).
            rows = [(tr.xi[m], tr.X[m] / dx, tr.U[m] / du) for tr in dataset for m in [tr.utility_mask] if m.any()]
            xi_rms = float(_rms([r[0] for r in rows]))
            size = float(np.mean(np.concatenate([np.sum(x ** 2, axis=1) + np.sum(u ** 2, axis=1) for _, x, u in rows])))
            if size > 0 and xi_rms > 0 and np.isfinite(xi_rms / size):
                c = float(_decade(xi_rms / size))
        return cls(dx, du, c)

    @property
    def is_identity(self) -> bool:
        return bool(np.all(self.dx == 1) and np.all(self.du == 1) and self.c == 1)

    def dataset(self, ds: Dataset) -> Dataset:
        trajs = [Trajectory(tr.t, tr.X / self.dx, tr.U / self.du, None if tr.V is None else tr.V / self.du,
                            None if tr.xi is None else tr.xi / self.c, name=tr.name) for tr in ds]
        return Dataset(tuple(trajs), None if ds.system is None else self.system(ds.system), dict(ds.meta))

    def system(self, system: LinearSystem | None) -> LinearSystem | None:
        if system is None:
            return None
        return LinearSystem(system.A * self.dx[None, :] / self.dx[:, None],
                            system.B * self.du[None, :] / self.dx[:, None])

    # cost matrices: to scaled units and back
    def state_weight(self, M, inverse=False):
        """``S̃ = Dx S Dx / c`` (or back, with ``inverse``); also for ``P``."""
        M = np.asarray(M, float)
        if M.ndim == 0:
            M = M * np.eye(self.dx.size)
        elif M.ndim == 1:  # a vector means a diagonal, as the methods read it
            M = np.diag(M)
        d = self.dx if not inverse else 1 / self.dx
        return M * np.outer(d, d) * (self.c if inverse else 1 / self.c)

    def input_weight(self, M, inverse=False):
        M = np.asarray(M, float)
        if M.ndim == 0:
            M = M * np.eye(self.du.size)
        elif M.ndim == 1:
            M = np.diag(M)
        d = self.du if not inverse else 1 / self.du
        return M * np.outer(d, d) * (self.c if inverse else 1 / self.c)

    def gain(self, K, inverse=False):
        """``K̃ = Du⁻¹ K Dx`` (or back)."""
        K = np.asarray(K, float)
        if K.ndim == 1 and K.size == self.du.size * self.dx.size:  # a flattened (m, n) gain
            K = K.reshape(self.du.size, self.dx.size)
        if inverse:
            return K * self.du[:, None] / self.dx[None, :]
        return K / self.du[:, None] * self.dx[None, :]


_STATE_OPTIONS = ("S0",)
_INPUT_OPTIONS = ("R0", "R_fixed")
_GAIN_OPTIONS = ("K", "gain", "gain_estimator")  # gain_estimator: a string or a given K̂ (hippocampal)


_NUMERICAL_FAILURES = (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError, OverflowError)


def _guarded(fit, *args, **options):
    """Run ``fit``; a numerical breakdown inside it becomes a :class:`SolverError` (exit 4)."""
    try:
        return fit(*args, **options)
    except _NUMERICAL_FAILURES as exc:
        raise SolverError(f"{fit.__name__}: numerical failure ({type(exc).__name__}: {exc}); the data may be "
                          "degenerate or badly scaled", status="numerical-failure") from None


def _checked(result):
    """Never hand back a non-finite matrix as a result."""
    for key in ("S", "R", "K") + (("P",) if result.P is not None else ()):
        if not np.all(np.isfinite(getattr(result, key))):
            raise SolverError(f"{result.method}: the result has non-finite entries in {key}; nothing is returned "
                              "(the data may be degenerate or outside the range of double precision)",
                              status="non-finite")
    return result


def normalized(fit):
    """Run ``fit(dataset, system, **options)`` in normalised units and map the result back.

    Matrix options named ``S0`` (state weight), ``R0``/``R_fixed`` (input weight) and
    ``K``/``gain``/``gain_estimator`` (a given expert gain) are mapped into the scaled units
    (scalars mean scalar·I, vectors diagonals); the result's ``S``, ``R``, ``P``, ``K``, the
    per-iteration history of the same names and the history's episode-0 ``S0``, ``R0``,
    ``P0``, ``K0`` are mapped back. ``rescale=False`` turns it off.
    """

    @functools.wraps(fit)
    def wrapper(dataset, system=None, *args, rescale: bool = True, **options):
        system = LinearSystem.coerce(system) if system is not None else None
        if not rescale or not isinstance(dataset, Dataset):  # e.g. sdp from a given gain alone
            return fit(dataset, system, *args, **options)
        sc = Scaling.from_dataset(dataset)
        if sc.is_identity:
            return _checked(_guarded(fit, dataset, system, *args, **options))
        opts = dict(options)
        for key in _STATE_OPTIONS:
            if isinstance(opts.get(key), (np.ndarray, list, tuple, float, int)):
                opts[key] = sc.state_weight(opts[key])
        for key in _INPUT_OPTIONS:
            if isinstance(opts.get(key), (np.ndarray, list, tuple, float, int)):
                opts[key] = sc.input_weight(opts[key])
        for key in _GAIN_OPTIONS:
            if isinstance(opts.get(key), (np.ndarray, list, tuple)):
                opts[key] = sc.gain(opts[key])
        result = _guarded(fit, sc.dataset(dataset), sc.system(system), *args, **opts)
        result.S = sc.state_weight(result.S, inverse=True)
        result.R = sc.input_weight(result.R, inverse=True)
        if result.P is not None:
            result.P = sc.state_weight(result.P, inverse=True)
        result.K = sc.gain(result.K, inverse=True)
        hist = result.history or {}
        for key, fn in (("S", sc.state_weight), ("P", sc.state_weight), ("R", sc.input_weight), ("K", sc.gain)):
            if key in hist and hist[key] is not None and len(hist[key]):
                hist[key] = np.stack([fn(h, inverse=True) for h in hist[key]])
        for key, fn in (("S0", sc.state_weight), ("P0", sc.state_weight), ("R0", sc.input_weight), ("K0", sc.gain)):
            if hist.get(key) is not None:  # single matrices (the episode-0 state)
                hist[key] = fn(hist[key], inverse=True)
        result.diagnostics["scaling"] = {"dx": sc.dx, "du": sc.du, "cost": sc.c,
                                         "note": "residuals and tolerances are in the scaled units"}
        return _checked(result)

    wrapper._ioc_normalized = True
    return wrapper
