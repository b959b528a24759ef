"""One diagonal change of units, used by the normalisation, the balancing and the trajectory fit.

With ``x = Dx x̃``, ``u = Du ũ`` and costs measured in units of ``c`` (``ξ = c ξ̃``) the problem in
scaled units has (docs/design.md §6)::

    Ã = Dx⁻¹ A Dx          B̃ = Dx⁻¹ B Du          K̃ = Du⁻¹ K Dx
    S̃ = Dx S Dx / c        R̃ = Du R Du / c        P̃ = Dx P Dx / c

Three constructors choose the factors:

- :meth:`Scaling.decades` — powers of ten from the data, so that data in extreme units stay
  within double precision (every registry fit runs in these units and maps the answer back;
  data whose RMS lies within [1e-2, 1e2] are left as they are);
- :meth:`Scaling.balancing` — powers of two from ``(A, B)`` (LAPACK ``gebal`` without
  permutation, then unit-size input columns), exact in floating point, for the model-based
  linear equations;
- :meth:`Scaling.rms` — the exact RMS of every channel, which puts every unknown of the
  trajectory fit near one so that IPOPT's tolerances are relative.

The congruences preserve the PSD cones, so a scaled problem has the same feasible set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import sym, triu
from .dataset import Dataset
from .model import Trajectory

__all__ = ["Scaling"]

_LOW, _HIGH = 1e-2, 1e2


def _rms(arrays):
    """Root mean square over the rows of a sequence of arrays, safe against over- and underflow."""
    arrays = [np.asarray(a, float) for a in arrays]
    k = sum(a.shape[0] for a in arrays)
    ssq = sum(np.einsum("i...,i...->...", a, a) for a in arrays)
    if np.all(np.isfinite(ssq) & (ssq > 1e-280)):  # no square overflowed, none all underflowed
        return np.sqrt(ssq / k)
    big = np.max([np.abs(a).max(axis=0) for a in arrays], axis=0)
    big = np.where(np.isfinite(big) & (big > 0), big, 1.0)
    return big * np.sqrt(sum(np.sum((a / big) ** 2, axis=0) for a in arrays) / k)


def _decade(rms):
    rms = np.asarray(rms, float)
    out = np.ones_like(rms)
    bad = (rms > 0) & ((rms < _LOW) | (rms > _HIGH))
    out[bad] = 10.0 ** np.round(np.log10(rms[bad]))
    return out


def _as_square(M, size):
    """A scalar means scalar·I and a vector a diagonal, as the matrix options read them."""
    M = np.asarray(M, float)
    if M.ndim == 0:
        return M * np.eye(size)
    if M.ndim == 1:
        return np.diag(M)
    return M


@dataclass(frozen=True)
class Scaling:
    """Diagonal state and input scales and a cost unit: ``x = Dx x̃``, ``u = Du ũ``, ``ξ = c ξ̃``."""

    dx: np.ndarray
    du: np.ndarray
    c: float = 1.0

    # ---- constructors ------------------------------------------------------------------------

    @classmethod
    def identity(cls, n: int, m: int) -> Scaling:
        return cls(np.ones(n), np.ones(m), 1.0)

    @classmethod
    def decades(cls, dataset) -> Scaling:
        """Powers of ten that bring every channel's RMS (and the cost unit) near one."""
        util = None
        if dataset.has_utility:
            rows = [(tr, m if not m.all() else slice(None)) for tr in dataset for m in [tr.utility_mask] if m.any()]
            util = (float(_rms([tr.xi[m] for tr, m in rows])),
                    np.concatenate([_rms([tr.X[m] for tr, m in rows]), _rms([tr.U[m] for tr, m in rows])]))
        return cls.from_rms(_rms([tr.X for tr in dataset]), _rms([tr.U for tr in dataset]), util)

    @classmethod
    def from_rms(cls, x_rms, u_rms, utility=None) -> Scaling:
        """:meth:`decades` from the channels' RMS: ``utility`` is ``(rms of ξ, rms of [x, u] where ξ is measured)``.

        A streamed log (:mod:`ioc.statistics`) collects these in its first pass.
        """
        dx, du, c = _decade(x_rms), _decade(u_rms), 1.0
        if utility is not None:
            # The cost unit relative to the (scaled) quadratic forms it weighs, so that the scaled
            # S̃ and R̃ are of order one whatever the units of ξ: c ≈ rms(ξ) / mean(|x̃|² + |ũ|²).
            xi_rms, xu_rms = utility
            size = float(np.sum((np.asarray(xu_rms) / np.concatenate([dx, du])) ** 2))  # mean(|x̃|² + |ũ|²), no overflow
            if size > 0 and xi_rms > 0 and np.isfinite(xi_rms / size):
                c = float(_decade(xi_rms / size))
        return cls(dx, du, c)

    @classmethod
    def balancing(cls, A, B) -> Scaling:
        """Powers of two: ``Dx`` balances ``A``, then ``Du`` gives ``Dx⁻¹ B Du`` unit-size columns."""
        from scipy.linalg import matrix_balance

        A = np.asarray(A, float)
        B = np.asarray(B, float)
        if np.any(A):
            _, (d, _) = matrix_balance(A, permute=False, separate=True)
        else:
            d = np.ones(A.shape[0])
        norms = np.linalg.norm(B / d[:, None], axis=0)
        e = np.where(norms > 0, 2.0 ** -np.round(np.log2(np.where(norms > 0, norms, 1.0))), 1.0)
        return cls(np.asarray(d, float), e, 1.0)

    @classmethod
    def rms(cls, X, U, c: float = 1.0) -> Scaling:
        """The exact RMS of every column of the row-stacked ``X`` and ``U`` (zero columns: 1)."""
        def r(Y):
            v = np.sqrt(np.mean(np.asarray(Y) ** 2, axis=0))
            return np.where(v > 0, v, 1.0)

        return cls(r(X), r(U), float(c))

    # ---- what it acts on -----------------------------------------------------------------------

    @property
    def is_identity(self) -> bool:
        return bool(np.all(self.dx == 1) and np.all(self.du == 1) and self.c == 1)

    def system(self, system):
        """``Ã = Dx⁻¹ A Dx``, ``B̃ = Dx⁻¹ B Du`` (the sampling period, if any, is kept)."""
        if system is None:
            return None
        A, B = self.matrices(system.A, system.B)
        return type(system)(A, B, getattr(system, "dt", None))

    def matrices(self, A, B):
        return (np.asarray(A, float) * self.dx[None, :] / self.dx[:, None],
                np.asarray(B, float) * self.du[None, :] / self.dx[:, None])

    def dataset(self, ds):
        """The dataset in scaled units (``t`` and the time domain unchanged)."""

        trajs = [Trajectory(tr.t, tr.X / self.dx, tr.U / self.du, None if tr.V is None else tr.V / self.du,
                            None if tr.xi is None else tr.xi / self.c, name=tr.name) for tr in ds]
        return Dataset(tuple(trajs), self.system(ds.system), dict(ds.meta), dt=ds.dt)

    def _factor(self, left, right, inverse: bool):
        """``outer(left, right) / c`` (or ``c / outer(left, right)``), each side taking ``√c``, so that data
        in extreme units (say 1e200 with a cost unit near one) neither overflow nor underflow on the way."""
        r = np.sqrt(self.c)
        return np.outer(r / left, r / right) if inverse else np.outer(left / r, right / r)

    def state_weight(self, M, inverse: bool = False):
        """``S̃ = Dx S Dx / c`` (or back, with ``inverse``); also for ``P``."""
        return _as_square(M, self.dx.size) * self._factor(self.dx, self.dx, inverse)

    def input_weight(self, M, inverse: bool = False):
        """``R̃ = Du R Du / c`` (or back)."""
        return _as_square(M, self.du.size) * self._factor(self.du, self.du, inverse)

    def cross_weight(self, N, inverse: bool = False):
        """``Ñ = Dx N Du / c`` (or back): ``x'Nu = c x̃'Ñũ``."""
        return np.asarray(N, float).reshape(self.dx.size, self.du.size) * self._factor(self.dx, self.du, inverse)

    def gain(self, K, inverse: bool = False):
        """``K̃ = Du⁻¹ K Dx`` (or back)."""
        K = np.asarray(K, float)
        if K.ndim == 1 and K.size == self.du.size * self.dx.size:  # a flattened (m, n) gain
            K = K.reshape(self.du.size, self.dx.size)
        if inverse:
            return K * self.du[:, None] / self.dx[None, :]
        return K / self.du[:, None] * self.dx[None, :]

    def cost(self, S, R, P=None, inverse: bool = False):
        """``(S̃, R̃[, P̃])`` symmetrised (or back)."""
        out = [sym(self.state_weight(S, inverse)), sym(self.input_weight(R, inverse))]
        if P is not None:
            out.append(sym(self.state_weight(P, inverse)))
        return tuple(out)

    def theta_factor(self, blocks=("x", "x", "u")) -> np.ndarray:
        """Per-entry factor ``f`` with ``vech-stacked θ = f · θ̃`` for blocks of state (``x``) or input (``u``) weights.

        ``θ = [vech P, vech S, vech R]`` has blocks ``("x", "x", "u")``: ``P = c Dx⁻¹ P̃ Dx⁻¹``.
        """
        parts = []
        for b in blocks:
            d = self.dx if b == "x" else self.du
            parts.append(self._factor(d, d, inverse=True)[triu(d.size)])
        return np.concatenate(parts)

    def result(self, result):
        """Map a result (its S, R, P, K and history) from scaled units back to the user's."""
        result.S = self.state_weight(result.S, inverse=True)
        result.R = self.input_weight(result.R, inverse=True)
        if result.P is not None:
            result.P = self.state_weight(result.P, inverse=True)
        result.K = self.gain(result.K, inverse=True)
        if getattr(result, "N", None) is not None:
            result.N = self.cross_weight(result.N, inverse=True)
        hist = result.history or {}
        maps = {"S": self.state_weight, "P": self.state_weight, "R": self.input_weight, "K": self.gain}
        for key, fn in maps.items():
            if key in hist and hist[key] is not None and len(hist[key]):
                hist[key] = np.stack([fn(h, inverse=True) for h in hist[key]])
            if hist.get(key + "0") is not None:  # single matrices (the episode-0 state)
                hist[key + "0"] = fn(hist[key + "0"], inverse=True)
        return result
