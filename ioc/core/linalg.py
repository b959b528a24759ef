"""Small linear-algebra helpers shared by every method.

Symmetric unknowns are parametrised by ``vech`` (upper triangle, row-major). A Frobenius
inner product ``<X, M>`` with a symmetric ``M`` is then ``svec_coeff(X) @ vech(M)``:
diagonal entries count once and off-diagonal entries twice (docs/design.md §2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..errors import InputError

__all__ = [
    "triu", "eig_floor", "sym", "vech", "unvech", "vech_size", "svec_coeff", "sym_basis", "qr_reduce",
    "relative_error", "is_symmetric", "symmetrize_checked", "equilibrate", "NullSpace", "solve_with_nullspace",
    "factor_lstsq", "orthonormalizer", "TRIANGULAR_RCOND", "TRIANGULAR_MIN",
    "zero_order_hold_matrices",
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


def sym_basis(n: int) -> np.ndarray:
    """Symmetric basis matrices ``E_k`` (p, n, n) with ``M = Σ vech(M)_k E_k``."""
    p = vech_size(n)
    i, j = triu(n)
    E = np.zeros((p, n, n))
    k = np.arange(p)
    E[k, i, j] = 1.0
    E[k, j, i] = 1.0
    return E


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
    return canonical_factor(Rf)


def canonical_factor(Rf: np.ndarray) -> np.ndarray:
    """The triangular factor with a non-negative diagonal (unique for full column rank).

    Householder QR fixes each row only up to its sign; with the signs fixed, the factors of two
    nearby row sets are nearby matrices, so their difference measures how the rows moved.
    """
    k = min(Rf.shape)
    d = np.sign(np.diagonal(Rf)[:k])
    d[d == 0] = 1.0
    out = Rf.copy()
    out[:k] *= d[:, None]
    return out


#: Reciprocal condition (LAPACK's estimate) above which :func:`factor_lstsq` solves the triangle: its
#: forward error is then at most about ``eps / rcond``, as the SVD's is, and no singular value is near
#: numpy's rank cutoff ``eps · max(shape)``.
TRIANGULAR_RCOND = 1e-10
#: Columns from which :func:`factor_lstsq` tries the triangle: below, numpy's SVD is faster than the checks
#: (17 µs more per call at 7 columns, 78 µs less at 24 and 0.9 ms less at 84).
TRIANGULAR_MIN = 16


def orthonormalizer(X: np.ndarray, rtol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """``(T, U)``: ``X T = U`` with orthonormal columns, over the singular directions of ``X`` kept above ``rtol``.

    ``X⁺ = T U'`` and ``(X'X)⁺ = T T'``, from the SVD of ``X`` itself (never of its square). No direction is
    kept for a zero ``X``: ``T`` then has no columns.
    """
    U, sv, Vt = np.linalg.svd(X, full_matrices=False)
    keep = sv > rtol * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.size, bool)
    return Vt[keep].T / sv[keep], U[:, keep]


def factor_lstsq(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``numpy.linalg.lstsq(R, b, rcond=None)[0]`` for a QR factor ``R`` (upper triangular, zero below its width).

    A well-conditioned square triangle of :data:`TRIANGULAR_MIN` columns or more is solved by back
    substitution (O(k²); the SVD of the utility factor at n = 12, 85 columns, took 0.6 ms, and the
    certificate makes two per replicate); anything else (fewer rows than columns, a poor condition,
    a matrix that is not a factor, a small one) goes to ``lstsq`` itself.
    """
    k = R.shape[1]
    if R.shape[0] >= k >= TRIANGULAR_MIN and not np.any(R[k:]) and not np.any(np.tril(R[:k], -1)):
        from scipy.linalg import lapack, solve_triangular

        T = R[:k]
        rcond, info = lapack.dtrcon(T, norm="1", uplo="U", diag="N")
        if info == 0 and rcond > TRIANGULAR_RCOND:
            return solve_triangular(T, b[:k], lower=False, check_finite=False)
    return np.linalg.lstsq(R, b, rcond=None)[0]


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

    M = np.asarray(M, dtype=float)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise InputError(f"{name} must be a square matrix, got shape {M.shape}")
    if not is_symmetric(M, rtol):
        asym = np.linalg.norm(M - M.T) / max(np.linalg.norm(M), np.finfo(float).tiny)
        raise InputError(f"{name} is not symmetric (relative asymmetry {asym:.2e} > {rtol:.0e})")
    return sym(M)


#: A row of a capped group (:func:`equilibrate`) is scaled up at most this much beyond its group's strongest.
ROW_CAP = 16.0


def equilibrate(M: np.ndarray, iters: int = 8, groups=None, capped=None):
    """Ruiz row/column equilibration: ``(r, c)`` with ``diag(r) M diag(c)`` of unit row and column ∞-norms.

    Powers of two only, so the scaling is exact; zero rows and columns are left alone.
    ``groups`` lists row slices that share one factor: the rows of a QR-reduced data block
    must not be scaled individually, or rows that are pure rounding (the factor's trailing
    rows when the block is rank deficient) would be blown up to unit size. ``capped`` lists
    row slices scaled individually, but none to more than :data:`ROW_CAP` times its slice's
    strongest row: where a weak row may be noise alone (the gain condition of a gain entry
    that is zero in truth), it stays weak.
    """
    M = np.abs(np.asarray(M, float))
    r = np.ones(M.shape[0])
    c = np.ones(M.shape[1])
    groups = groups or []
    for _ in range(iters):
        W = M * r[:, None] * c[None, :]
        rn = W.max(axis=1) if W.shape[1] else np.zeros(W.shape[0])
        for g in groups:
            rn[g] = rn[g].max() if rn[g].size else 0.0
        cn = W.max(axis=0) if W.shape[0] else np.zeros(W.shape[1])
        fr = np.where(rn > 0, 2.0 ** np.round(np.log2(np.where(rn > 0, rn, 1.0)) / 2), 1.0)
        fc = np.where(cn > 0, 2.0 ** np.round(np.log2(np.where(cn > 0, cn, 1.0)) / 2), 1.0)
        if np.all(fr == 1.0) and np.all(fc == 1.0):
            break  # a fixed point: every further sweep would leave r and c as they are
        r /= fr
        c /= fc
    for g in capped or ():
        if r[g].size:
            r[g] = np.minimum(r[g], ROW_CAP * r[g].min())
    return r, c


@dataclass(frozen=True)
class NullSpace:
    """Least-squares solution and null space of ``M θ = b`` after balancing.

    Attributes
    ----------
    theta : ndarray
        Minimum-norm (in the equilibrated variables) least-squares solution.
    basis : ndarray, shape (len(theta), dimension)
        Null-space directions in θ (columns orthonormal in the equilibrated variables).
    rank, dimension : int
    singular_values : ndarray
        Of the equilibrated matrix, relative to the largest.
    residual : float
        ``||M θ - b||`` relative to ``||b||`` (or to ``||M|| ||θ||`` when ``b = 0``), on equilibrated rows.
    """

    theta: np.ndarray
    basis: np.ndarray
    rank: int
    dimension: int
    singular_values: np.ndarray
    residual: float


def perturbation_sizes(perturbations, V, row_scale=None, col_scale=None) -> np.ndarray:
    """``‖D v_i‖`` summed in squares over ``perturbations`` for every column ``v_i`` of ``V``.

    ``V`` holds directions in the scaled coordinates (``M·diag(col_scale)``, rows times
    ``row_scale``); each perturbation has the columns of the matrix it perturbs, and the row
    scaling applies to those with its rows (a triangular factor of the perturbation rows gives
    the same sizes as the rows themselves, so fewer rows are fine).
    """
    total = np.zeros(V.shape[1])
    for D in perturbations or ():
        D = np.asarray(D, float)
        if D.size == 0:
            continue
        if row_scale is not None and D.shape[0] == np.size(row_scale):
            D = D * np.asarray(row_scale)[:, None]
        if col_scale is not None:
            D = D * np.asarray(col_scale)[None, :]
        total += np.sum((D @ V) ** 2, axis=0)
    return np.sqrt(total)


def determined_count(sv, Vt, rtol, perturbations=None, row_scale=None, col_scale=None) -> int:
    """How many singular directions the data determine: above rounding and above their noise.

    Without perturbations: ``s_i > rtol·s_0``. With them, direction ``i`` counts when
    ``s_i > NOISE_MULTIPLE·‖D v_i‖`` — the signal along it exceeds what the data's noise and
    quadrature error (``D``) put there — and is above rounding.
    """
    if sv.size == 0 or sv[0] == 0:
        return 0
    if not perturbations:
        return int(np.sum(sv > rtol * sv[0]))
    # with the data's own error known, the fixed tolerance gives way to rounding (the SVD's own
    # accuracy, eps times the size) and to the noise along each direction
    V = Vt[:sv.size].T
    floor = 1e2 * np.finfo(float).eps * max(len(V), 1) * sv[0]
    return int(np.sum((sv > floor) & (sv > NOISE_MULTIPLE * perturbation_sizes(perturbations, V, row_scale,
                                                                                  col_scale))))


#: A direction counts as determined when its singular value exceeds this multiple of what the
#: data's noise and quadrature error put along it: beyond it the data constrain the direction at
#: all (relative error below one); how precisely is the certificate's precision statement.
NOISE_MULTIPLE = 1.0


def solve_with_nullspace(M, b=None, rtol: float = 1e-9, refine: int = 2, groups=None,
                         col_scales=None, perturbations=None, capped=None, rank: int | None = None) -> NullSpace:
    """Solve ``M θ ≈ b`` exactly where consistent and return the directions the equations leave open.

    Rows and columns are Ruiz-equilibrated first (scale-aware tolerance: a singular value
    counts when above ``rtol`` times the largest of the equilibrated matrix); the truncated
    SVD solution is refined by ``refine`` steps of iterative refinement. ``groups``: row
    slices equilibrated jointly, ``capped``: row slices kept within a range (see
    :func:`equilibrate`). ``col_scales`` replaces the equilibration by dividing each
    column by the given scale and keeps the rows as they are, so that an inconsistent (data)
    system keeps its own least-squares weighting.
    ``perturbations``: what the data's noise and quadrature error do to ``M`` (matrices with its
    columns); a direction counts only where its singular value exceeds ``NOISE_MULTIPLE`` times
    what they put along it (:func:`determined_count`), so noise cannot make an open direction
    look determined. ``rank``, when given, is that decision taken before (a certificate's refit takes its
    fit's: the same identifiable directions), and ``perturbations`` are not read.
    """
    M = np.asarray(M, float)
    b = np.zeros(M.shape[0]) if b is None else np.asarray(b, float)
    if col_scales is None:
        r, c = equilibrate(M, groups=groups, capped=capped)
    else:
        cs = np.asarray(col_scales, float)
        r, c = np.ones(M.shape[0]), 1.0 / np.where(cs > 0, cs, 1.0)
    Ms = M * r[:, None] * c[None, :]
    bs = b * r
    U, sv, Vt = np.linalg.svd(Ms, full_matrices=Ms.shape[0] < Ms.shape[1])  # Vt is square either way
    rank = determined_count(sv, Vt, rtol, perturbations, r, c) if rank is None else min(int(rank), int(np.sum(sv > 0)))
    Ur, Vr, sr = U[:, :rank], Vt[:rank].T, sv[:rank]

    def lsq(rhs):
        return Vr @ ((Ur.T @ rhs) / sr)

    y = lsq(bs)
    for _ in range(refine):
        y = y + lsq(bs - Ms @ y)
    res = np.linalg.norm(Ms @ y - bs)
    ref = np.linalg.norm(bs) if np.any(bs) else (sv[0] if sv.size else 1.0) * max(np.linalg.norm(y), 1.0)
    rel = float(res / ref) if ref > 0 else float(res)
    basis = Vt[rank:].T * c[:, None]
    svr = sv / sv[0] if sv.size and sv[0] > 0 else sv
    return NullSpace(c * y, basis, rank, M.shape[1] - rank, svr, rel)


def utility_features(Y: np.ndarray, out: np.ndarray) -> None:
    """``out[:, c] = svec coefficient of y y'`` for every row ``y`` of ``Y``, column by column.

    The utility row of a sample is ``[utility_features(x), utility_features(u)] @ [vech S, vech R] = ξ``.
    Column-wise products of contiguous columns: no (k, p) temporaries beyond ``out`` itself.
    """
    YT = np.ascontiguousarray(Y.T)
    for c, (i, j) in enumerate(zip(*triu(Y.shape[1]))):
        np.multiply(YT[i], YT[j], out=out[:, c])
        if i != j:
            out[:, c] *= 2.0


def ar1_whiten(A: np.ndarray, phi: np.ndarray, first: np.ndarray) -> np.ndarray:
    """Rows of ``A`` whitened along time under AR(1) noise of coefficient ``phi`` per row (Prais–Winsten).

    ``A`` (rows, ...) holds records one after another (each a channel's samples in time order),
    ``first`` (rows,) marks each record's first row and ``phi`` (rows,) the coefficient of the row's
    record. Noise ``e_k = φ e_(k-1) + √(1-φ²) w_k`` (stationary) becomes white of the same level:
    the first row is kept, then ``(a_k - φ a_(k-1)) / √(1-φ²)`` (Prais–Winsten's transform over
    ``√(1-φ²)``, so that the level stays the noise's own). Returns ``A`` itself where every ``φ`` is 0.
    """
    phi = np.where(first, 0.0, np.asarray(phi, float))
    if not phi.any():
        return A
    A = np.asarray(A, float)
    shape = (-1,) + (1,) * (A.ndim - 1)
    out = A.copy()
    out[1:] -= phi[1:].reshape(shape) * A[:-1]
    out /= np.sqrt(1.0 - phi ** 2).reshape(shape)
    return out


def zero_order_hold_matrices(A, B, h: float) -> tuple:
    """``(A_d, B_d)`` of ``(A, B)`` with the input held over steps of ``h``: ``expm([[A, B], [0, 0]] h)``'s blocks."""
    from scipy.linalg import expm

    n, m = np.shape(B)
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * h)
    return E[:n, :n], E[:n, n:]
