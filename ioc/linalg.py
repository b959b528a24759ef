"""Small linear-algebra helpers shared by every method.

Symmetric unknowns are parametrised by ``vech`` (upper triangle, row-major). A Frobenius
inner product ``<X, M>`` with a symmetric ``M`` is then ``svec_coeff(X) @ vech(M)``:
diagonal entries count once and off-diagonal entries twice (DESIGN §2).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = [
    "triu", "eig_floor",
    "sym", "vech", "unvech", "vech_size", "svec_coeff", "qr_reduce", "relative_error",
    "is_symmetric", "symmetrize_checked",
]


@lru_cache(maxsize=64)
def triu(n: int):
    """Cached ``np.triu_indices(n)`` (read-only): the vech ordering, used in every inner loop."""
    i, j = np.triu_indices(n)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


def vech_size(n: int) -> int:
    """Length of ``vech`` of an n×n symmetric matrix."""
    return n * (n + 1) // 2


def sym(M):
    """Symmetric part ``(M + M') / 2`` over the last two axes."""
    M = np.asarray(M, dtype=float)
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def vech(M):
    """Upper triangle (row-major) of the last two axes of ``M`` as a vector."""
    M = np.asarray(M, dtype=float)
    i, j = triu(M.shape[-1])
    return M[..., i, j]


def unvech(v, n=None):
    """Inverse of :func:`vech`: the symmetric matrix (over the last axis) with that upper triangle."""
    v = np.asarray(v, dtype=float)
    if n is None:
        n = int(round((np.sqrt(8 * v.shape[-1] + 1) - 1) / 2))
    if vech_size(n) != v.shape[-1]:
        raise ValueError(f"vector of length {v.shape[-1]} is not vech of a square matrix")
    i, j = triu(n)
    M = np.zeros(v.shape[:-1] + (n, n))
    M[..., i, j] = v
    M[..., j, i] = v
    return M


def svec_coeff(X):
    """Row ``c`` with ``c @ vech(M) == <X, M>`` for every symmetric ``M`` (X symmetric).

    Works over leading batch axes: ``X`` of shape (..., n, n) gives (..., n(n+1)/2).
    """
    X = np.asarray(X, dtype=float)
    n = X.shape[-1]
    i, j = triu(n)
    return X[..., i, j] * np.where(i == j, 1.0, 2.0)


def qr_reduce(blocks, out_cols=None):
    """Triangular factor ``Rf`` with ``Rf' Rf == M' M`` for ``M`` the row-stack of ``blocks``.

    ``blocks`` is an iterable of 2-D arrays with equal column counts (chunks of rows). This
    is a tall-skinny QR: the least-squares problem ``min ||M θ - y||`` over any linear
    parametrisation of the columns is the same problem on ``Rf``, so a row count of
    millions reduces to a square matrix once and is never touched again.
    """
    Rf = None
    for block in blocks:
        block = np.asarray(block, dtype=float)
        if block.size == 0:
            continue
        stacked = block if Rf is None else np.vstack([Rf, block])
        Rf = np.linalg.qr(stacked, mode="r")
    if Rf is None:
        if out_cols is None:
            raise ValueError("no rows to reduce")
        return np.zeros((0, out_cols))
    return Rf


def eig_floor(M, floor=0.0):
    """Nearest symmetric matrix (Frobenius) with eigenvalues at least ``floor``; ``(M, clipped?)``.

    ``floor = 0`` projects onto the PSD cone; a positive floor keeps ``M`` positive definite.
    """
    M = sym(M)
    w, V = np.linalg.eigh(M)
    if w.min() >= floor:
        return M, False
    return sym((V * np.maximum(w, floor)) @ V.T), True


def relative_error(estimate, truth) -> float:
    """Frobenius relative error ``||estimate - truth|| / ||truth||``."""
    estimate = np.asarray(estimate, dtype=float)
    truth = np.asarray(truth, dtype=float)
    scale = np.linalg.norm(truth)
    if scale == 0:
        return float(np.linalg.norm(estimate))
    return float(np.linalg.norm(estimate - truth) / scale)


def is_symmetric(M, rtol=1e-8) -> bool:
    """Scale-aware symmetry test: ``||M - M'|| <= rtol * ||M||`` (Frobenius)."""
    M = np.asarray(M, dtype=float)
    return bool(np.linalg.norm(M - M.T) <= rtol * max(np.linalg.norm(M), np.finfo(float).tiny))


def symmetrize_checked(M, name: str, rtol=1e-8):
    """Return ``sym(M)`` if ``M`` is symmetric within a relative tolerance, else raise.

    python-control compares ``M - M'`` against an absolute tolerance, which rejects
    symmetric-in-intent matrices with large entries; here the tolerance scales with ``M``.
    """
    from .errors import InputError

    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise InputError(f"{name} must be a square matrix, got shape {M.shape}")
    if not is_symmetric(M, rtol):
        asym = np.linalg.norm(M - M.T) / max(np.linalg.norm(M), np.finfo(float).tiny)
        raise InputError(f"{name} is not symmetric (relative asymmetry {asym:.2e} > {rtol:.0e})")
    return sym(M)
