"""What the data can and cannot determine (DESIGN §4).

- :func:`policy_iteration_rank` — rank of the off-policy PI regressor against the
  ``n(n+1)/2 + nm`` it needs (persistent excitation); :func:`check_persistent_excitation`
  raises :class:`NotPersistentlyExcitingError` when it falls short.
- :func:`identifiability_report` — every data-driven regressor's rank against the rank it
  needs and, for the model-based map ``(A, B, K̂, utility rows)``, the dimension of the set of
  ``(S, R, P)`` left undetermined (null space with a scale-aware tolerance). From the gain
  alone that is ``(n-m)(n-m+1)/2 + m - 1`` up to scale (3 for the F-16); the expert's utility
  samples make it 0.
- :func:`optimality_map`, :func:`model_based_map`, :func:`solve_with_nullspace` — the
  balanced linear optimality conditions of DESIGN §3.3 and their exact least-squares
  solution with null space, shared by the convex methods.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .equations import policy_evaluation_system
from .errors import NotPersistentlyExcitingError
from .linalg import vech_size

__all__ = ["RankReport", "numerical_rank", "feature_block_scales", "policy_iteration_rank",
           "check_persistent_excitation", "conditioning_warning", "CONDITION_WARN",
           "MODEL_RTOL", "DATA_RTOL", "undetermined_from_gain", "balancing_scales",
           "optimality_map", "theta_scaling", "equilibrate", "NullSpace", "solve_with_nullspace", "model_based_map",
           "model_based_nullity", "solve_model_based", "IdentifiabilityReport", "fixed_point_utility_system",
           "utility_rank", "fixed_point_rank", "identifiability_report", "combined_rank"]

#: Relative singular-value threshold for numerical rank (after column normalisation).
RANK_RTOL = 1e-8


@dataclass(frozen=True)
class RankReport:
    """Rank of a regressor against the rank it needs."""

    name: str
    rank: int
    needed: int
    singular_values: np.ndarray
    condition: float

    @property
    def ok(self) -> bool:
        return self.rank >= self.needed

    def as_dict(self) -> dict:
        return {"rank": self.rank, "needed": self.needed, "condition": self.condition}

    def warning(self, method: str, limit: float | None = None) -> str | None:
        """A warning when the regressor has full rank but is near-singular (condition > ``limit``)."""
        limit = CONDITION_WARN if limit is None else limit
        if not self.ok or not np.isfinite(self.condition) or self.condition <= limit:
            return None
        return (f"{method}: the {self.name} is near-singular (condition number {self.condition:.1e}); the answer "
                "may be inaccurate by up to that factor times the data error — use a larger or richer probe")


def numerical_rank(M: np.ndarray, rtol: float = RANK_RTOL, scales=None):
    """Rank of ``M`` after dividing each column by its scale: ``(rank, singular values, condition)``.

    Column scaling makes the tolerance independent of the units of each unknown. ``scales``
    defaults to the column norms; pass the size a column *would* have without cancellation
    (see :func:`feature_block_scales`) so that a column that cancels to rounding level counts
    as missing rather than being blown up to unit norm.
    """
    M = np.asarray(M, float)
    norms = np.linalg.norm(M, axis=0) if scales is None else np.asarray(scales, float).copy()
    norms[norms == 0] = 1.0
    sv = np.linalg.svd(M / norms, compute_uv=False)
    if sv.size == 0 or sv[0] == 0:
        return 0, sv, float("inf")
    rank = int(np.sum(sv > rtol * sv[0]))
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return rank, sv, cond


#: Condition number of a (column-scaled) least-squares system above which a method warns.
CONDITION_WARN = 1e6


def conditioning_warning(method: str, what: str, sv, rank: int | None = None, limit: float = CONDITION_WARN):
    """A warning string when the retained singular values ``sv[:rank]`` span more than ``limit``.

    Returns ``(condition, message or None)``. Near-singular regressors give answers whose
    error is up to the condition number times the data error; the user must be told.
    """
    sv = np.asarray(sv, float)
    rank = sv.size if rank is None else int(rank)
    if rank == 0 or sv.size == 0 or sv[0] == 0:
        return float("inf"), None
    cond = float(sv[0] / sv[rank - 1])
    if cond <= limit:
        return cond, None
    return cond, (f"{method}: the {what} is ill-conditioned (condition number {cond:.1e}); the answer may be "
                  "inaccurate by up to that factor times the data error — add probing (larger or more varied "
                  "v) or utility samples")


def feature_block_scales(reduced_moments: np.ndarray, C: np.ndarray, n: int) -> np.ndarray:
    """Per column of ``C``, the sum over the δxx/Ixx/Ixu feature blocks of each block's norm.

    On pure expert data ``Ixu + Ixx K'`` cancels: the column is tiny although each block is
    not. Measuring columns against this scale exposes the cancellation.
    """
    p = vech_size(n)
    blocks = (slice(0, p), slice(p, 2 * p), slice(2 * p, C.shape[0]))
    return sum(np.linalg.norm(reduced_moments[:, b] @ C[b], axis=0) for b in blocks)


def policy_iteration_rank(reduced_moments: np.ndarray, K: np.ndarray, R=None) -> RankReport:
    """Rank of the PI regressor (eq. 12) at gain ``K`` from the QR-reduced window moments.

    The rank does not depend on ``R`` (an invertible column transform); ``R = I`` by default.
    """
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    R = np.eye(m) if R is None else R
    C, _ = policy_evaluation_system(K, R, np.zeros((n, n)))
    rank, sv, cond = numerical_rank(reduced_moments @ C, scales=feature_block_scales(reduced_moments, C, n))
    return RankReport("policy-iteration regressor", rank, vech_size(n) + n * m, sv, cond)


def check_persistent_excitation(dataset, reduced_moments, K, method: str) -> RankReport:
    """Raise :class:`NotPersistentlyExcitingError` unless the PI regressor has full rank.

    Data without any known probe are refused even when noise lifts the numerical rank: the
    extra directions then come from noise alone.
    """
    report = policy_iteration_rank(reduced_moments, K)
    remedy = ("record exploratory trajectories with a known probing signal (v columns), "
              "e.g. a sum of sinusoids added to the expert input")
    if not report.ok:
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: the policy-iteration regressor has rank {report.rank} "
            f"of {report.needed} needed; {remedy}", rank=report.rank, needed=report.needed)
    if not dataset.has_probe:
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: no trajectory carries a known probe, so the rank "
            f"{report.rank} of {report.needed} comes from noise alone; {remedy}",
            rank=report.rank, needed=report.needed)
    return report


# --------------------------------------------------------------------------------------------
# Identifiability of the cost (DESIGN §4): what the optimality conditions and data leave open.
# --------------------------------------------------------------------------------------------

#: Relative singular-value threshold for the exact model-based map (coefficients known to rounding).
MODEL_RTOL = 1e-9
#: Relative threshold for regressors built from sampled data: noise-free window equations are
#: quadrature-limited (null directions of the F-16 fixed-point regressor sit at 2e-8 relative,
#: the smallest genuine singular value at 1e-2), so anything below 1e-6 counts as missing.
DATA_RTOL = 1e-6


def undetermined_from_gain(n: int, m: int) -> int:
    """Dimension of the set of costs ``(S, R)`` with the same optimal gain, up to scale.

    ``(n-m)(n-m+1)/2 + m - 1`` for a generic controllable ``(A, B)`` (DESIGN §4): the null
    space of ``(P, R) -> B'P - R K`` less one dimension for the common scale.
    """
    return (n - m) * (n - m + 1) // 2 + m - 1


def balancing_scales(A, B):
    """Power-of-two diagonal scalings ``(d, e)``: ``x = diag(d) z``, ``u = diag(e) w``.

    ``d`` balances ``A`` (LAPACK ``gebal`` without permutation, so ``diag(d)⁻¹ A diag(d)`` has
    rows and columns of comparable norm); ``e`` then gives every column of
    ``diag(d)⁻¹ B diag(e)`` unit size up to a power of two. Both are exact in floating point
    and preserve the PSD cones under the congruences ``P_b = D P D``, ``R_b = E R E``.
    """
    from scipy.linalg import matrix_balance

    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if np.any(A):
        _, (d, _) = matrix_balance(A, permute=False, separate=True)
    else:
        d = np.ones(A.shape[0])
    Bb = B / d[:, None]
    norms = np.linalg.norm(Bb, axis=0)
    e = np.where(norms > 0, 2.0 ** -np.round(np.log2(np.where(norms > 0, norms, 1.0))), 1.0)
    return np.asarray(d, float), e


def _sym_basis(n: int) -> np.ndarray:
    """Symmetric basis matrices ``E_k`` (p, n, n) with ``M = Σ vech(M)_k E_k``."""
    p = vech_size(n)
    i, j = np.triu_indices(n)
    E = np.zeros((p, n, n))
    k = np.arange(p)
    E[k, i, j] = 1.0
    E[k, j, i] = 1.0
    return E


def _svec_rows(M: np.ndarray) -> np.ndarray:
    """Rows ``svec`` (upper triangle, off-diagonal × √2) over the last two axes: an isometry."""
    n = M.shape[-1]
    i, j = np.triu_indices(n)
    return M[..., i, j] * np.where(i == j, 1.0, np.sqrt(2.0))


def optimality_map(A, B, K) -> tuple[np.ndarray, slice, slice]:
    """The linear optimality conditions of DESIGN §3.3 as a matrix on ``θ = [vech P, vech S, vech R]``.

    Rows ``E1``: ``vec(B'P - R K)`` (m·n, row-major); rows ``E2``: ``svec(A'P + PA - K'R K + S)``
    (n(n+1)/2, off-diagonals × √2 so that the row norm is the Frobenius norm).

    Returns
    -------
    H : ndarray, shape (m n + n(n+1)/2, n(n+1) + m(m+1)/2)
    rows_E1, rows_E2 : slice
    """
    A, B, K = (np.asarray(a, float) for a in (A, B, K))
    n, m = B.shape
    En, Em = _sym_basis(n), _sym_basis(m)
    pn, pm = En.shape[0], Em.shape[0]
    # E1 = B'P - R K
    e1_P = np.einsum("ia,kij->kaj", B, En).reshape(pn, -1)
    e1_R = -np.einsum("kab,bj->kaj", Em, K).reshape(pm, -1)
    # E2 = A'P + PA - K'R K + S
    e2_P = _svec_rows(np.einsum("ia,kij->kaj", A, En) + np.einsum("kij,ja->kia", En, A))
    e2_S = _svec_rows(En)
    e2_R = -_svec_rows(np.einsum("ai,kab,bj->kij", K, Em, K))
    H = np.zeros((m * n + pn, 2 * pn + pm))
    H[:m * n, :pn] = e1_P.T
    H[:m * n, 2 * pn:] = e1_R.T
    H[m * n:, :pn] = e2_P.T
    H[m * n:, pn:2 * pn] = e2_S.T
    H[m * n:, 2 * pn:] = e2_R.T
    return H, slice(0, m * n), slice(m * n, m * n + pn)


def theta_scaling(d, e) -> np.ndarray:
    """Per-entry factor ``c`` with ``θ = c · θ_b`` for ``P = D⁻¹P_bD⁻¹``, ``S = D⁻¹S_bD⁻¹``, ``R = E⁻¹R_bE⁻¹``."""
    d, e = np.asarray(d, float), np.asarray(e, float)
    iu, ju = np.triu_indices(d.size)
    ku, lu = np.triu_indices(e.size)
    cx = 1.0 / (d[iu] * d[ju])
    return np.concatenate([cx, cx, 1.0 / (e[ku] * e[lu])])


def equilibrate(M: np.ndarray, iters: int = 8, groups=None):
    """Ruiz row/column equilibration: ``(r, c)`` with ``diag(r) M diag(c)`` of unit row and column ∞-norms.

    Powers of two only, so the scaling is exact; zero rows and columns are left alone.
    ``groups`` lists row slices that share one factor: the rows of a QR-reduced data block
    must not be scaled individually, or rows that are pure rounding (the factor's trailing
    rows when the block is rank deficient) would be blown up to unit size.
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
        r /= np.where(rn > 0, 2.0 ** np.round(np.log2(np.where(rn > 0, rn, 1.0)) / 2), 1.0)
        c /= np.where(cn > 0, 2.0 ** np.round(np.log2(np.where(cn > 0, cn, 1.0)) / 2), 1.0)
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


def solve_with_nullspace(M, b=None, rtol: float = MODEL_RTOL, refine: int = 2, groups=None,
                         col_scales=None) -> NullSpace:
    """Solve ``M θ ≈ b`` exactly where consistent and return the directions the equations leave open.

    Rows and columns are Ruiz-equilibrated first (scale-aware tolerance: a singular value
    counts when above ``rtol`` times the largest of the equilibrated matrix); the truncated
    SVD solution is refined by ``refine`` steps of iterative refinement. ``groups``: row
    slices equilibrated jointly (see :func:`equilibrate`). ``col_scales`` replaces the
    equilibration by dividing each column by the given scale and keeps the rows as they are,
    so that an inconsistent (data) system keeps its own least-squares weighting.
    """
    M = np.asarray(M, float)
    b = np.zeros(M.shape[0]) if b is None else np.asarray(b, float)
    if col_scales is None:
        r, c = equilibrate(M, groups=groups)
    else:
        cs = np.asarray(col_scales, float)
        r, c = np.ones(M.shape[0]), 1.0 / np.where(cs > 0, cs, 1.0)
    Ms = M * r[:, None] * c[None, :]
    bs = b * r
    U, sv, Vt = np.linalg.svd(Ms, full_matrices=Ms.shape[0] < Ms.shape[1])  # Vt is square either way
    if sv.size == 0 or sv[0] == 0:
        rank = 0
    else:
        rank = int(np.sum(sv > rtol * sv[0]))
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


def model_based_map(system, K, utility=None, extra_rows=None):
    """Balanced model-based linear map ``(M, b, scaling)`` on ``θ = [vech P, vech S, vech R]``.

    Parameters
    ----------
    system : LinearSystem or (A, B)
    K : array_like (m, n)
        Expert gain estimate.
    utility : ndarray, optional
        Triangular factor of ``[Fx, Fu, -ξ]`` (``UtilityRows.reduced()``).
    extra_rows : (Mx, bx), optional
        Further linear equations on θ in original units (normalisation rows).

    Returns
    -------
    M, b : ndarray
        Equations on the *balanced* unknowns ``θ_b`` (``θ = theta_scaling(d, e) · θ_b``).
    d, e : ndarray
        State and input scalings of :func:`balancing_scales`.
    groups : list of slice
        Row blocks to equilibrate jointly (the utility factor), for :func:`solve_with_nullspace`.
    """
    from .model import LinearSystem

    system = LinearSystem.coerce(system)
    A, B = system.A, system.B
    K = np.atleast_2d(np.asarray(K, float))
    d, e = balancing_scales(A, B)
    Ab = A * d[None, :] / d[:, None]
    Bb = B * e[None, :] / d[:, None]
    Kb = K * d[None, :] / e[:, None]
    H, _, _ = optimality_map(Ab, Bb, Kb)
    cs = theta_scaling(d, e)
    blocks = [H]
    rhs = [np.zeros(H.shape[0])]
    groups = []
    pn = vech_size(A.shape[0])
    if utility is not None and utility.shape[0]:
        Mu = np.zeros((utility.shape[0], H.shape[1]))
        Mu[:, pn:] = utility[:, :-1]
        groups.append(slice(H.shape[0], H.shape[0] + Mu.shape[0]))
        blocks.append(Mu * cs[None, :])
        rhs.append(-utility[:, -1])
    if extra_rows is not None and extra_rows[0].shape[0]:
        blocks.append(extra_rows[0] * cs[None, :])
        rhs.append(np.asarray(extra_rows[1], float))
    return np.vstack(blocks), np.concatenate(rhs), d, e, groups


def solve_model_based(M, b, n: int, m: int, groups=None, rtol: float = MODEL_RTOL) -> NullSpace:
    """:func:`solve_with_nullspace` for a :func:`model_based_map` system, with ``S`` eliminated.

    Equation (2) only defines ``S = K'RK - A'P - PA``: substituting it exactly leaves a system
    in ``(P, R)`` alone (half the unknowns, a quarter of the SVD's rows and columns), whose
    solution and null space are mapped back to ``θ = [vech P, vech S, vech R]``.
    """
    pn, pm = vech_size(n), vech_size(m)
    r2 = slice(m * n, m * n + pn)
    E2 = M[r2]
    e2s = np.diag(E2[:, pn:2 * pn])
    T = np.zeros((2 * pn + pm, pn + pm))
    T[:pn, :pn] = np.eye(pn)
    T[pn:2 * pn, :pn] = -E2[:, :pn] / e2s[:, None]
    T[pn:2 * pn, pn:] = -E2[:, 2 * pn:] / e2s[:, None]
    T[2 * pn:, pn:] = np.eye(pm)
    keep = np.r_[0:m * n, m * n + pn:M.shape[0]]
    shifted = [slice(g.start - pn, g.stop - pn) for g in (groups or [])]
    red = solve_with_nullspace(M[keep] @ T, b[keep], rtol=rtol, groups=shifted)
    return NullSpace(T @ red.theta, T @ red.basis, red.rank + pn, red.dimension, red.singular_values, red.residual)


def model_based_nullity(system, K, utility=None, rtol: float = MODEL_RTOL) -> int:
    """Dimension of the null space of the model-based map (with the utility rows, if given).

    Without utility the map is homogeneous: the set of ``(S, R, P)`` has this dimension
    including the common scale (subtract one for "up to scale").
    """
    M, _, _, _, groups = model_based_map(system, K, utility)
    if utility is None or utility.shape[0] == 0:
        # (2) only defines S, so the null space is that of (P, R) -> B'P - R K on its own.
        from .model import LinearSystem

        n, m = LinearSystem.coerce(system).B.shape
        pn = vech_size(n)
        cols = np.r_[0:pn, 2 * pn:M.shape[1]]
        return solve_with_nullspace(M[:m * n][:, cols], rtol=rtol).dimension
    return solve_with_nullspace(M, rtol=rtol, groups=groups).dimension


@dataclass
class IdentifiabilityReport:
    """What the data and (optionally) the model determine.

    Attributes
    ----------
    n, m : int
    regressors : dict of str -> RankReport
        Data-driven regressors with their rank and the rank they need.
    undetermined : int or None
        Dimension of the set of costs ``(S, R)`` the data leave open: from the model-based map
        (when a system is known) or from the fixed-point + utility regressor otherwise; scale
        counts as determined only when utility is measured.
    undetermined_from_gain : int
        The same from the gain alone, up to scale (numerical when a system is known, else the
        generic formula).
    formula : int
        ``(n-m)(n-m+1)/2 + m - 1``.
    source : str
        Where ``undetermined`` comes from.
    """

    n: int
    m: int
    regressors: dict
    undetermined: int | None
    undetermined_from_gain: int
    formula: int
    source: str
    has_utility: bool

    @property
    def identifiable(self) -> bool:
        return self.undetermined == 0

    def as_dict(self) -> dict:
        return {"regressors": {k: v.as_dict() for k, v in self.regressors.items()},
                "undetermined": self.undetermined, "undetermined_from_gain": self.undetermined_from_gain,
                "formula": self.formula, "source": self.source, "has_utility": self.has_utility}

    def summary(self) -> str:
        lines = [f"{name}: rank {r.rank} of {r.needed} needed" for name, r in self.regressors.items()]
        lines.append(f"undetermined from the gain alone (up to scale): {self.undetermined_from_gain} "
                     f"(formula (n-m)(n-m+1)/2 + m - 1 = {self.formula})")
        if self.undetermined is not None:
            lines.append(f"undetermined by these data: {self.undetermined} ({self.source})")
        return "\n".join(lines)


def utility_rank(rows, rtol: float = DATA_RTOL, reduced=None) -> RankReport:
    """Rank of the utility regressor ``[vech-features of xx', uu']`` against ``n(n+1)/2 + m(m+1)/2``.

    ``reduced``: ``rows.reduced()`` when the caller already has it (the QR is not repeated).
    """
    needed = rows.Fx.shape[1] + rows.Fu.shape[1]
    if rows.count == 0:
        return RankReport("utility regressor", 0, needed, np.zeros(0), float("inf"))
    Ru = rows.reduced() if reduced is None else reduced
    rank, sv, cond = numerical_rank(Ru[:, :-1], rtol=rtol)
    return RankReport("utility regressor", rank, needed, sv, cond)


def fixed_point_rank(reduced_moments, K, rtol: float = DATA_RTOL) -> RankReport:
    """Rank of the one-shot fixed-point regressor (DESIGN §3.2) against ``n(n+1)/2 + nm``.

    Its null space always contains the ``(n-m)(n-m+1)/2 + m`` directions the optimality
    conditions leave open, so full rank is ``n(n+1) + m(m+1)/2`` less that.
    """
    from .equations import fixed_point_system

    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    C = fixed_point_system(K)
    rank, sv, cond = numerical_rank(reduced_moments @ C, rtol=rtol,
                                    scales=feature_block_scales(reduced_moments, C, n))
    return RankReport("fixed-point regressor", rank, vech_size(n) + n * m, sv, cond)


def identifiability_report(dataset=None, system=None, K=None, *, window: int = 10, moments=None,
                           utility=None) -> IdentifiabilityReport:
    """Report what ``dataset`` (and ``system``, if known) determine about the cost.

    Parameters
    ----------
    dataset : Dataset, optional
        Without it only the gain-alone count is reported (``K`` and ``system`` needed).
    system : LinearSystem, StateSpace or (A, B), optional
        Defaults to ``dataset.system``.
    K : array_like (m, n), optional
        Expert gain; estimated from the data (eq. 7) when omitted.
    window : int
        Moment window for the data-driven regressors.
    moments : ndarray, optional
        Precomputed ``window_moments(dataset).reduced()``.
    utility : UtilityRows, optional
        Precomputed ``utility_rows(dataset)``.

    Returns
    -------
    IdentifiabilityReport
    """
    from .errors import InputError
    from .model import LinearSystem

    system = LinearSystem.coerce(system)
    if system is None and dataset is not None:
        system = dataset.system
    if K is None:
        if dataset is None:
            raise InputError("identifiability_report needs a dataset or a gain K")
        from .gain import estimate_gain

        K = estimate_gain(dataset)
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    formula = undetermined_from_gain(n, m)
    regressors = {}
    Ru = None
    if dataset is not None:
        from .moments import utility_rows, window_moments

        rows = utility_rows(dataset) if utility is None else utility
        if rows.count:
            Ru = rows.reduced()
            regressors["utility"] = utility_rank(rows, reduced=Ru)
        Rf = window_moments(dataset, window).reduced() if moments is None else moments
        regressors["policy-iteration"] = policy_iteration_rank(Rf, K)
        regressors["fixed-point"] = fixed_point_rank(Rf, K)
        if Ru is not None:
            regressors["fixed-point + utility"] = combined_rank(Rf, Ru, K)
    if system is not None:
        from_gain = model_based_nullity(system, K) - 1
        if dataset is None:
            undetermined, source = from_gain, "model-based map, gain alone (up to scale)"
        elif Ru is not None:
            undetermined, source = model_based_nullity(system, K, Ru), "model-based map with the utility rows"
        else:
            undetermined, source = from_gain, "model-based map, no utility measured (up to scale)"
    else:
        from_gain = formula
        if dataset is None:
            undetermined, source = None, "no system, no data"
        elif Ru is not None:
            rep = regressors["fixed-point + utility"]
            undetermined, source = rep.needed - rep.rank, "fixed-point + utility regressor"
        else:
            undetermined, source = formula, "no utility measured: the gain-alone family (generic count, up to scale)"
    return IdentifiabilityReport(n, m, regressors, undetermined, from_gain, formula, source, Ru is not None)


def fixed_point_utility_system(Rf, Ru, K, utility_weight: float = 1.0):
    """The one-shot least squares of DESIGN §3.2 on ``θ = [vech P, vech S, vech R]``.

    Rows: the QR-reduced fixed-point window equations ``Rf C θ = 0`` and, when ``Ru`` (the
    triangular factor of ``[Fx, Fu, -ξ]``) is given, the utility rows ``Ru[:, :-1] θ_SR =
    -Ru[:, -1]``. Each block is divided by its Frobenius scale (the utility block further
    multiplied by ``utility_weight``).

    Returns
    -------
    M, b : ndarray
    scales : ndarray
        Per-column size without cancellation (block-wise, see :func:`feature_block_scales`),
        for a scale-aware rank.
    """
    from .equations import fixed_point_system

    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    pn = vech_size(n)
    C = fixed_point_system(K)
    Mw = Rf @ C
    scale_w = feature_block_scales(Rf, C, n)
    wn = max(np.linalg.norm(scale_w), 1e-300)
    if Ru is None or Ru.shape[0] == 0:
        return Mw / wn, np.zeros(Mw.shape[0]), scale_w / wn
    Mu = np.zeros((Ru.shape[0], C.shape[1]))
    Mu[:, pn:] = Ru[:, :-1]
    un = max(np.linalg.norm(Mu), 1e-300) / utility_weight
    M = np.vstack([Mw / wn, Mu / un])
    b = np.concatenate([np.zeros(Mw.shape[0]), -Ru[:, -1] / un])
    scales = np.sqrt((scale_w / wn) ** 2 + (np.linalg.norm(Mu, axis=0) / un) ** 2)
    return M, b, scales


def combined_rank(Rf, Ru, K, rtol: float = DATA_RTOL) -> RankReport:
    """Rank of the fixed-point regressor stacked with the utility block, against all unknowns."""
    M, _, scales = fixed_point_utility_system(Rf, Ru, K)
    rank, sv, cond = numerical_rank(M, rtol=rtol, scales=scales)
    return RankReport("fixed-point + utility regressor", rank, M.shape[1], sv, cond)
