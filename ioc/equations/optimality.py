"""The model-based optimality conditions of a known gain (docs/design.md §3.3, §3.6).

For a known ``(A, B)`` and expert gain ``K``, the conditions for ``K`` to be the optimal gain of
the cost ``(S, R)`` with value kernel ``P`` are linear in ``θ = (P, S, R)``:

continuous time (CARE, ``K = R⁻¹B'P``)::

    (E1)  B'P - R K = 0
    (E2)  A'P + P A - K'R K + S = 0

discrete time (DARE, ``K = (R + B'PB)⁻¹ B'PA``, with ``A_K = A - B K``)::

    (E1)  B'P A_K - R K = 0
    (E2)  A_K'P A_K - P + K'R K + S = 0

:func:`optimality_conditions` is the one place these equations are written. It works on numpy
arrays (batched over leading axes, so the linear map is built by evaluating it on a basis) and
on CVXPY expressions (the sdp method's cone program), so the residuals, the linear map and the
convex program cannot drift apart.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..core.linalg import NullSpace, solve_with_nullspace, sym_basis, triu, vech, vech_size
from ..data.model import LinearSystem
from ..data.scaling import Scaling

__all__ = ["optimality_conditions", "optimality_map", "OptimalityResiduals", "optimality_residuals",
           "model_based_map", "solve_model_based", "model_based_nullity", "ModelBasedMap",
           "solve_model_based_against_noise", "eliminate_S", "reduced_map"]


def optimality_conditions(A, B, K, P, S, R, dt=None):
    """``(E1, E2)`` of the optimality conditions at ``(P, S, R)`` (zero at an optimal cost).

    ``A, B, K`` are 2-D numpy arrays; ``P, S, R`` may be numpy arrays with leading batch axes or
    CVXPY expressions. ``dt`` is the sampling period (None: continuous time).
    """
    if dt is None:
        E1 = B.T @ P - R @ K                             # (E1) B'P = R K
        E2 = A.T @ P + P @ A - K.T @ R @ K + S           # (E2) A'P + PA - K'RK + S = 0
    else:
        AK = A - B @ K
        E1 = B.T @ P @ AK - R @ K                        # (E1) B'P A_K = R K
        E2 = AK.T @ P @ AK - P + K.T @ R @ K + S         # (E2) A_K'P A_K - P + K'RK + S = 0
    return E1, E2


def _svec_rows(M: np.ndarray) -> np.ndarray:
    """Rows ``svec`` (upper triangle, off-diagonal × √2) over the last two axes: an isometry."""
    i, j = triu(M.shape[-1])
    return M[..., i, j] * np.where(i == j, 1.0, np.sqrt(2.0))


def optimality_map(A, B, K, dt=None) -> np.ndarray:
    """:func:`optimality_conditions` as a matrix ``H`` on ``θ = [vech P, vech S, vech R]``.

    Rows: ``vec(E1)`` (m·n, row-major), then ``svec(E2)`` (n(n+1)/2, off-diagonals × √2 so that
    the row norm is the Frobenius norm).
    """
    A, B, K = (np.asarray(a, float) for a in (A, B, K))
    n, m = B.shape
    En, Em = sym_basis(n), sym_basis(m)
    pn, pm = En.shape[0], Em.shape[0]
    zn, zm = np.zeros((1, n, n)), np.zeros((1, m, m))
    cols = []
    for P, S, R in ((En, zn, zm), (zn, En, zm), (zn, zn, Em)):  # the three blocks of θ
        E1, E2 = optimality_conditions(A, B, K, P, S, R, dt)
        k = max(P.shape[0], S.shape[0], R.shape[0])
        E1 = np.broadcast_to(E1, (k, m, n))
        cols.append(np.hstack([E1.reshape(k, -1), _svec_rows(np.broadcast_to(E2, (k, n, n)))]).T)
    H = np.hstack(cols)
    assert H.shape == (m * n + pn, 2 * pn + pm)
    return H


@dataclass(frozen=True)
class OptimalityResiduals:
    """Relative residuals of (E1), (E2) and, where measured, the utility rows (E3)."""

    E1: float
    E2: float
    E3: float | None = None

    def as_dict(self) -> dict:
        out = {"E1 (gain condition)": self.E1, "E2 (Riccati/Lyapunov condition)": self.E2}
        if self.E3 is not None:
            out["E3 (utility)"] = self.E3
        return out


def optimality_residuals(A, B, K, P, S, R, dt=None, utility=None) -> OptimalityResiduals:
    """Residuals of the conditions at ``(P, S, R)``, each relative to the size of its terms."""
    E1, E2 = optimality_conditions(A, B, K, P, S, R, dt)
    tiny = 1e-300
    if dt is None:
        s1 = np.linalg.norm(B.T @ P) + np.linalg.norm(R @ K)
        s2 = 2 * np.linalg.norm(A.T @ P) + np.linalg.norm(K.T @ R @ K) + np.linalg.norm(S)
    else:
        AK = A - B @ K
        s1 = np.linalg.norm(B.T @ P @ AK) + np.linalg.norm(R @ K)
        s2 = np.linalg.norm(AK.T @ P @ AK) + np.linalg.norm(P) + np.linalg.norm(K.T @ R @ K) + np.linalg.norm(S)
    E3 = None
    if utility is not None:

        th = np.concatenate([vech(S), vech(R), [1.0]])
        E3 = float(np.linalg.norm(utility @ th) / max(np.linalg.norm(utility[:, -1]), tiny))
    return OptimalityResiduals(float(np.linalg.norm(E1) / max(s1, tiny)), float(np.linalg.norm(E2) / max(s2, tiny)), E3)


@dataclass(frozen=True)
class ModelBasedMap:
    """The balanced model-based linear system on ``θ_b`` (``θ = scaling.theta_factor() · θ_b``).

    Attributes
    ----------
    M, b : ndarray
        Rows: (E1), (E2), then the utility rows (E3) and any extra (normalisation) rows.
    scaling : Scaling
        The power-of-two balancing of ``(A, B)``.
    groups : list of slice
        Row blocks to equilibrate jointly (the QR-reduced utility factor).
    """

    M: np.ndarray
    b: np.ndarray
    scaling: object
    groups: list


def model_based_map(system, K, utility=None, extra_rows=None) -> ModelBasedMap:
    """Balanced (E1)–(E3) with optional extra rows, for the convex methods and the diagnostics.

    Parameters
    ----------
    system : LinearSystem
    K : array_like (m, n)
        Expert gain estimate.
    utility : ndarray, optional
        Triangular factor of ``[Fx, Fu, -ξ]`` (QR-reduced utility rows).
    extra_rows : (Mx, bx), optional
        Further linear equations on θ in original units (normalisation rows).
    """

    system = LinearSystem.coerce(system)
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    K = np.atleast_2d(np.asarray(K, float))
    # a certificate refits on one system about twenty times, each against the same re-noised gain: the
    # balancing and the map are functions of (A, B) and of (A, B, K) alone, kept read-only
    bal, cs = _balancing(A.tobytes(), B.tobytes(), B.shape)
    H = _optimality_map(A.tobytes(), B.tobytes(), np.ascontiguousarray(K).tobytes(), B.shape, system.dt)
    blocks, rhs, groups = [H], [np.zeros(H.shape[0])], []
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
    return ModelBasedMap(np.vstack(blocks), np.concatenate(rhs), bal, groups)


@functools.lru_cache(maxsize=16)
def _balancing(A: bytes, B: bytes, shape: tuple):
    """``(Scaling.balancing(A, B), its theta_factor())`` of the arrays' bytes (B of ``shape``)."""
    n, m = shape
    bal = Scaling.balancing(np.frombuffer(A, float).reshape(n, n), np.frombuffer(B, float).reshape(n, m))
    cs = bal.theta_factor()
    cs.flags.writeable = False
    return bal, cs


@functools.lru_cache(maxsize=64)
def _optimality_map(A: bytes, B: bytes, K: bytes, shape: tuple, dt) -> np.ndarray:
    """:func:`optimality_map` of the balanced system and gain (the arrays' bytes; B of ``shape``)."""
    n, m = shape
    A_, B_ = np.frombuffer(A, float).reshape(n, n), np.frombuffer(B, float).reshape(n, m)
    bal = _balancing(A, B, shape)[0]
    Ab, Bb = bal.matrices(A_, B_)
    H = optimality_map(Ab, Bb, bal.gain(np.frombuffer(K, float).reshape(m, n)), dt)
    H.flags.writeable = False
    return H


def eliminate_S(mbm: ModelBasedMap, n: int, m: int):
    """``(T, keep)``: θ = T φ with ``φ = [vech P, vech R]`` solves (E2) for ``S``; ``keep`` the other rows.

    (E2)'s ``S`` coefficient is the identity (up to the balancing's diagonal), so ``S`` follows
    from ``P`` and ``R`` exactly and the remaining rows ``M[keep] @ T`` act on ``φ`` alone.
    """
    M = mbm.M
    pn, pm = vech_size(n), vech_size(m)
    E2 = M[m * n:m * n + pn]
    e2s = np.diag(E2[:, pn:2 * pn])
    T = np.zeros((2 * pn + pm, pn + pm))
    T[:pn, :pn] = np.eye(pn)
    T[pn:2 * pn, :pn] = -E2[:, :pn] / e2s[:, None]
    T[pn:2 * pn, pn:] = -E2[:, 2 * pn:] / e2s[:, None]
    T[2 * pn:, pn:] = np.eye(pm)
    return T, np.r_[0:m * n, m * n + pn:M.shape[0]]


#: Rows of the gain condition (E1) below this multiple of ε times its largest row are rounding (see
#: :func:`_rounding_rows`).
ROUNDING_ROWS = 1e3


def _rounding_rows(E1) -> np.ndarray:
    """Mask of the rows of the gain condition (E1) that are rounding error, not equations.

    A gain entry that is zero in truth (``K₁ = 0``, a deadbeat plant) comes from the estimate as
    ±1e-16; a row of (E1) made only of such entries would otherwise be equilibrated up to unit
    size and fix a direction the gain leaves open (DAREX #5: one direction counted instead of two).
    """
    norms = np.linalg.norm(E1, axis=1)
    top = norms.max() if norms.size else 0.0
    return norms <= ROUNDING_ROWS * np.finfo(float).eps * top


def _without_rounding_rows(M, m: int, n: int):
    """``M`` with the rounding rows among its first ``m·n`` (the gain condition) set to zero."""
    mask = _rounding_rows(M[:m * n])
    if not mask.any():
        return M
    M = M.copy()
    M[:m * n][mask] = 0.0
    return M


def reduced_map(mbm: ModelBasedMap, n: int, m: int):
    """``(Mr, br, T)``: the rows other than (E2) on ``φ = [vech P, vech R]`` (:func:`eliminate_S`).

    Rounding rows of the gain condition are zeroed (:func:`_rounding_rows`).
    """
    T, keep = eliminate_S(mbm, n, m)
    return _without_rounding_rows(mbm.M[keep] @ T, m, n), mbm.b[keep], T


def solve_model_based(mbm: ModelBasedMap, n: int, m: int, rtol: float, perturbations=None,
                      rank: int | None = None) -> NullSpace:
    """:func:`ioc.linalg.solve_with_nullspace` for a :func:`model_based_map` system, with ``S`` eliminated.

    (E2) only defines ``S`` (its ``S`` coefficient is the identity): substituting it exactly
    leaves a system in ``(P, R)`` alone (half the unknowns, a quarter of the SVD's work), whose
    solution and null space are mapped back to ``θ = [vech P, vech S, vech R]``.
    ``perturbations``: changes of ``mbm.M`` under the data's noise (see
    :func:`ioc.linalg.solve_with_nullspace`), transformed the same way. ``rank`` (of the whole map, as
    returned), when given, is that decision taken before.
    """
    M, b = mbm.M, mbm.b
    pn = vech_size(n)
    T, keep = eliminate_S(mbm, n, m)
    shifted = [slice(g.start - pn, g.stop - pn) for g in mbm.groups]
    dM = None if perturbations is None or rank is not None else [D[keep] @ T for D in perturbations]
    red = solve_with_nullspace(_without_rounding_rows(M[keep] @ T, m, n), b[keep], rtol=rtol, groups=shifted,
                               perturbations=dM, capped=[slice(0, m * n)], rank=None if rank is None else rank - pn)
    return NullSpace(T @ red.theta, T @ red.basis, red.rank + pn, red.dimension, red.singular_values, red.residual)


def solve_model_based_against_noise(problem, K_hat, Ru=None, extra=None, rtol: float = 1e-9):
    """``(mbm, lin)``: the model-based map of the problem and its solution, directions decided against the noise.

    A direction counts as determined only where the map's singular value exceeds what the
    noise of ``K̂`` (re-estimated from re-noised data) and of the utility rows put along it
    (:func:`ioc.linalg.determined_count`). The one decision of sdp and the trajectory fit. A certificate's
    refit takes its fit's (``problem.ranks["model_based"]``, the rank of a map of as many unknowns): the same
    identifiable directions, and no re-noised map to build.
    """
    system = problem.system
    n, m = system.n, system.m
    mbm = model_based_map(system, K_hat, Ru, extra)
    decided = problem.ranks if problem.answer_only and problem.ranks is not None else {}
    if decided.get("columns") == mbm.M.shape[1] and "model_based" in decided:
        return mbm, solve_model_based(mbm, n, m, rtol=rtol, rank=decided["model_based"])
    if problem.keep_weak:  # the directions the noise swamps are kept (as for noise-free data)
        return mbm, solve_model_based(mbm, n, m, rtol=rtol)
    dM = [model_based_map(system, Kp, Ru, extra).M - mbm.M for kind, _, Kp in problem.perturbations()
          if kind == "noise"]
    if Ru is not None and mbm.groups and problem.dataset is not None and problem.statistics().utility_noise.size:
        Un = problem.statistics().utility_noise
        D = np.zeros_like(mbm.M)
        g = mbm.groups[0]
        k = min(Un.shape[0], g.stop - g.start)
        D[g.start:g.start + k, vech_size(n):] = Un[:k, :-1] * mbm.scaling.theta_factor()[None, vech_size(n):]
        dM.append(D)
    return mbm, solve_model_based(mbm, n, m, rtol=rtol, perturbations=dM)


def model_based_nullity(system, K, utility=None, rtol: float = 1e-9) -> int:
    """Dimension of the null space of the model-based map (with the utility rows, if given).

    Without utility the map is homogeneous: the set of ``(S, R, P)`` has this dimension
    including the common scale (subtract one for "up to scale"). (E2) only defines ``S``, so
    without utility the null space is that of ``(P, R) ↦ E1`` on its own.
    """

    system = LinearSystem.coerce(system)
    mbm = model_based_map(system, K, utility)
    if utility is None or utility.shape[0] == 0:
        n, m = system.B.shape
        pn = vech_size(n)
        cols = np.r_[0:pn, 2 * pn:mbm.M.shape[1]]
        return solve_with_nullspace(_without_rounding_rows(mbm.M[:m * n][:, cols], m, n), rtol=rtol).dimension
    n, m = system.B.shape
    return solve_with_nullspace(_without_rounding_rows(mbm.M, m, n), rtol=rtol, groups=mbm.groups).dimension
