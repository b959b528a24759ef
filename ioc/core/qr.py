"""Triangular factors of rows: one QR, and a running QR over rows arriving in pieces.

Every statistic is reduced to a small upper-triangular factor ``R`` with ``R'R = M'M``; two sets
of rows merge by one more QR of their stacked factors (docs/design.md §6.6).
"""

from __future__ import annotations

import functools

import numpy as np

from .linalg import canonical_factor

__all__ = ["qr_factor", "fold", "Folder", "FOLD_ROWS"]


def qr_factor(M: np.ndarray, cols: int) -> np.ndarray:
    """Upper-triangular factor of the rows ``M`` (``min(rows, cols) × cols``), with a non-negative diagonal."""
    if M.shape[0] == 0:
        return np.zeros((0, cols))
    from scipy.linalg import lapack

    # LAPACK's dgeqrf on one Fortran copy: numpy's ``qr(mode="r")`` takes about twice as long on the certificate's
    # small factors (a few dozen rows), most of it in its own checks and copies
    qr, _, _, info = lapack.dgeqrf(np.asarray(M, float))
    if info:
        raise np.linalg.LinAlgError(f"QR failed (dgeqrf info {info})")
    return canonical_factor(np.triu(qr[:min(qr.shape[0], qr.shape[1])]))


#: Rows per Householder QR: a few thousand rows of a few dozen columns stay in cache (docs/design.md §6.6).
FOLD_ROWS = 1 << 12


def fold(R: np.ndarray, M) -> np.ndarray:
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
    k = min(qr.shape[0], cols)
    return np.where(_below_diagonal(k, cols), 0.0, qr[:k])  # np.triu's result, its mask made once per shape


@functools.lru_cache(maxsize=64)
def _below_diagonal(rows: int, cols: int) -> np.ndarray:
    """The entries below the diagonal of a ``rows × cols`` matrix (read-only; np.triu builds it on every call)."""
    mask = np.tri(rows, cols, -1, dtype=bool)
    mask.setflags(write=False)
    return mask


class Folder:
    """A running triangular factor of rows arriving in pieces (an array, or a tuple of column blocks)."""

    __slots__ = ("R", "rows")

    def __init__(self, cols: int):
        self.R = np.zeros((0, cols))
        self.rows = 0

    def add(self, M):
        parts = M if isinstance(M, tuple) else (M,)
        R, k = self.R, parts[0].shape[0]
        for i in range(0, k, FOLD_ROWS):
            R = fold(R, tuple(P[i:i + FOLD_ROWS] for P in parts))
        self.R = R
        self.rows += k

    @property
    def factor(self) -> np.ndarray:
        return canonical_factor(self.R)
