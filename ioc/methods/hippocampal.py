"""The paper's hippocampal learning algorithm (Perrusquía & Guo 2022; docs/design.md §3.1).

Each episode ``i``:

1. **Policy iteration** (eq. 9–12) for the current cost ``(S_i, R_i)``: off-policy PI on the
   window equations ``<δxx, P> - 2 tr(R_i K⁺ (Ixu + Ixx K')) = -<Ixx, S_i + K'R_i K>``
   gives the kernel ``P_i`` and gain ``K_i`` (started from ``K̂_e`` at the first episode and
   from the previous episode's gain afterwards; both are stabilising).
2. **Kernel gradient step** (eq. 13–16) on the gain error ``E = tr(e'e)``, ``e = K_i - K̂_e``::

       𝒫 = P_i - α (P_i⁻¹ K_i' e + e' K_i P_i⁻¹),      𝒦 = K_i P_i⁻¹ 𝒫

3. **Constrained batch least squares** (eq. 17–21, with the corrections of docs/design.md §3.1: end-point
   differences ``-δxx`` on the right-hand side and ``vech(R)``)::

       <Ixx, S> - 2 tr(R 𝒦 (Ixu + ½ Ixx 𝒦')) = -<δxx, 𝒫>      per window
       <xx', S> + <uu', R> = ξ                                    per measured sample

   stacked (the utility rows times ``utility_weight``) and solved for ``S_{i+1}, R_{i+1}``.

The window equations are posed on the QR-reduced window moments and the utility rows on
the triangular factor of ``[Fx, Fu, -ξ]``, both computed once: an episode costs the same
whatever the length of the data. Within an episode the constant blocks (the ``P`` columns of
policy evaluation, the ``S`` columns of the batch LS) are factored once per fit and the solves
are projections onto their complements (:class:`_Episodes`); policy evaluation works on the
compressed complement held as full-matrix blocks, so a PI step is a few small products with ``K``,
``R``, ``S`` and one least squares for the ``n·m`` gain unknowns (in continuous time ``K`` multiplies only the
blocks of the compressed rows with ``Ixx`` coefficients, about half of them, in one product, and ``P`` comes
from its rows' coefficients).

**Discrete time** (docs/design.md §3.6): PI on the per-sample Bellman equation with unknowns
``(P, G, H)``, ``G = B'P(A - BK)``, ``H = B'PB``, so ``K⁺ = (R + H)⁻¹(G + HK) = H_uu⁻¹ H_ux``; the
kernel step acts on ``H_ux`` along the gradient of eq. 14 (``𝒦 = K - α H_uu⁻² e``, ``𝒫 = P``); the
batch LS has ``H`` as a further unknown.

**Modes.** A number ``alpha`` runs the paper's rule exactly (α = 0.5 is the published
iteration, from the paper's S0 = I, R0 = 0.8). It diverges on many plants of the paper's own
regime (utility on the expert trajectory only): the first episode already makes ``R`` or ``P``
indefinite on the cart-pole, the aircraft-pitch model, every digital scenario and most random
draws with m ≥ 2. The default ``alpha="auto"`` is the **robust mode** (:func:`_fit_robust`): the
fixed point of the episode map ``θ = (vech S, vech R) ↦ θ'`` at α = 0.5, found and certified as follows
(what each piece changes when removed: docs/design.md §3.1, *Ablation*):

- the start is the batch LS at ``K = K̂`` (:func:`_batch_ls_start`): at zero gain error it is the
  fixed point itself, oneshot's least squares. Its first episode verifies it: when the gain of PI at
  that cost is within the gain tolerance ``tol_K`` and the relative fixed-point residual ``|F|/|θ|``,
  ``F = θ' - θ``, within its floor ``GAIN_TOL_FLOOR`` (the quadrature's resolution), it is the answer
  (``S0``, ``R0`` are the fixed step's start only);
- certification: ``tol_K = max(1e-5, 10 · spread)`` (:func:`gain_tolerance`: ``spread`` is the change
  of ``K̂`` on re-noised data); a fixed point whose PI gain misses ``K̂`` by more is spurious and the
  fit raises :class:`~ioc.errors.SolverError` (exit 4);
- otherwise Newton from there (:meth:`_Robust.newton`), with the analytic derivative of the episode map
  (of the two projected least squares and of the kernel step, one factorisation each; no PI at another
  cost): each step solves ``(J - I) d = -F`` matrix-free, by GMRES on Jacobian-vector products
  (:meth:`_Episodes.tangent`), where a flop model says that is cheaper, else by the dense Jacobian batched
  over all directions (:meth:`_Episodes.newton_step`), and an Armijo line search on ``|F|²/|θ|²``; the fixed
  point found is continued by Newton to ``FINAL_ALPHA = 0.05`` (its quadrature bias is proportional
  to α);
- the utility weight (``utility_weight="auto"``, the default in the paper's regime, where no probed
  sample has a utility): the residual-level weight of ``oneshot`` (:func:`residual_weight`), with
  which the zero-gain-error fixed point is oneshot's answer; with utility on probed samples the
  default is the paper's plain stacking (on noisy data the residual-level weight there too).

**Noisy data** (windows' estimated noise above ``COMPENSATION_FLOOR``; docs/design.md §3.1, *Noise*): policy
evaluation is an errors-in-variables regression (every window moment of noisy states and inputs is a noisy
regressor), so it regresses on the window factor less the noise's share of its Gram
(:func:`compensated_factor`, bias compensation). The start is verified against the noise, not the quadrature:
its gain error within ``NOISY_TOL_FACTOR`` times the compensated PI gain's change on re-noised data, its
residual within as many times the change of the whole start's residual there (:func:`residual_tolerance`).
A start that fails is refused: no Newton search, which would trade the PI's noise (far above ``K̂``'s) for a
cost away from the data's least squares. A verified start whose certificate fails is returned flagged, as
oneshot returns the same cost. Where the data's least squares lies outside the cones (no cross term), the
start is the least squares constrained to ``S ⪰ 0``, ``R ≻ 0`` (:func:`ioc.methods.cone.cone_lstsq`), and the
batch LS of its verifying episode and of the tolerances' draws is constrained alike: a converged solve of the
constrained problem, whose stated precision is at least its move from the least squares
(``extras["free_cost"]``, as oneshot's). Noise-free data take none of these paths.

**A cross term** (``cross=True``, docs/design.md §3.7): the cost ``x'Sx + 2x'Nu + u'Ru``. Policy evaluation
takes ``N`` (continuous: ``-2<Ixu, N>`` on the right, the unknown still ``K⁺``; discrete: the stage cost
``S + K'RK - 2 sym(NK)`` and ``K⁺ = (R + H)⁻¹(G + HK + N')``), the kernel step is unchanged, and the batch LS
has ``vec N`` beside ``S`` in its constant block (``2<Ixu, N>``, ``2x'Nu``). Robust mode verifies the start
by one episode; its Newton search (the Jacobian is in ``(S, R)``) is not implemented with ``N`` and a start
that needs it is refused by name. The fixed step iterates ``(S, R, N)``.

**Episodes are counted honestly**: every trial point, accepted or rejected, is one episode
(one PI at the trial cost + kernel step + batch LS) with its own history entry (a rejected one
repeats the current state, with ``history["accepted"]`` False and a NaN step).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..core.linalg import eig_floor, sym, sym_basis, unvech, vech, vech_size
from ..core.riccati import lqr
from ..data.model import matrix_option
from ..equations.bellman import (
    bellman_coefficients,
    fixed_point_utility_system,
    functional,
    gain_basis,
    implied_gain_from_data,
)
from ..equations.identifiability import DATA_RTOL, check_persistent_excitation, combined_rank
from ..equations.likelihood import identified_system
from ..errors import (
    CertificateWarning,
    ConvergenceWarning,
    DivergenceError,
    InputError,
    IOCError,
    NotIdentifiableError,
    PrecisionWarning,
    SolverError,
    warning_text,
)
from ..result import IOCResult
from ..statistics.gain import gain_from_factor
from ..statistics.noise import KAPPA
from . import options as opt
from .cone import cone_lstsq, cones_ok, invalid_cost_note
from .problem import Method

__all__ = ["DEFAULTS", "METHOD"]

NAME = "hippocampal"

#: Option defaults (the paper's S0 = I, R0 = 0.8 I and α = 0.5).
DEFAULTS = {
    "alpha": "auto",
    "episodes": 5000,
    "tol": 1e-10,
    "inner_iterations": 200,
    "inner_tol": 1e-12,
    "utility_weight": None,  # the paper's plain stacking (1); "auto": residual levels, robust mode
    "gain_estimator": "ls",
    "window": opt.WINDOW.default,
    "divergence_factor": 1e3,
    "drift_patience": 20,
}


#: Relative steps below this are rounding noise; the drift rule never compares against less.
DRIFT_NOISE = 1e-12

#: Robust mode: the α of the episode map whose fixed point is solved for (the paper's 0.5).
AUTO_NEWTON_ALPHA = 0.5


class _Diverged(Exception):
    """Internal: an episode produced an invalid iterate (reason in ``args[0]``)."""


#: LAPACK routines of the episode's small solves, looked up once (SciPy's wrappers cost more than the solves)
_LAPACK = {}


def _lapack(name):
    if name not in _LAPACK:
        from scipy.linalg import get_lapack_funcs

        _LAPACK[name] = get_lapack_funcs((name,), dtype=np.float64)[0]
    return _LAPACK[name]


def _solve_tri(Rt, y, trans="N"):
    """``Rt⁻¹ y`` (``trans="T"``: ``Rt⁻ᵀ y``) for the upper-triangular factor of a QR.

    LAPACK's trtrs called as :func:`scipy.linalg.solve_triangular` calls it (the same
    arithmetic), without its wrapper's checks: an episode makes three such solves of a few
    unknowns, where the wrapper cost more than the solve.
    """
    t = 1 if trans == "T" else 0
    if Rt.dtype == np.float64 and y.dtype == np.float64 and y.size:
        trtrs = _lapack("trtrs")
        if Rt.flags.f_contiguous:
            x, info = trtrs(Rt, y, lower=0, trans=t)
        else:  # as SciPy: the transposed system, since trtrs expects Fortran order
            x, info = trtrs(Rt.T, y, lower=1, trans=1 - t)
        if info == 0:
            return x
    from scipy.linalg import solve_triangular  # anything unusual: SciPy's own checks and errors

    return solve_triangular(Rt, y, trans=trans, lower=False, check_finite=False)


def _lstsq(A, b):
    """Minimum-norm least squares by LAPACK's gelsy (pivoted QR; half the time of numpy's SVD-based gelsd on
    the small systems of an episode), with numpy's default rank cutoff ``eps · max(A.shape)``.

    Called as :func:`scipy.linalg.lstsq` calls it (the same arithmetic, its work size cached per shape),
    without the wrapper.
    """
    m, n = A.shape
    cond = np.finfo(float).eps * max(A.shape)
    if A.dtype != np.float64 or b.dtype != np.float64 or m == 0 or n == 0 or b.shape[0] != m:
        from scipy.linalg import lstsq

        return lstsq(A, b, cond=cond, lapack_driver="gelsy", check_finite=False)[0]
    nrhs = b.shape[1] if b.ndim == 2 else 1
    if m < n:  # room for the solution
        b2 = np.zeros((n,) + b.shape[1:])
        b2[:m] = b
        b = b2
    key = (m, n, nrhs, cond)
    if key not in _LAPACK:
        work, info = _lapack("gelsy_lwork")(m, n, nrhs, cond)
        _LAPACK[key] = int(work.real) if info == 0 else None
    if _LAPACK[key] is None:
        from scipy.linalg import lstsq

        return lstsq(A, b[:m], cond=cond, lapack_driver="gelsy", check_finite=False)[0]
    x = _lapack("gelsy")(A, b, np.zeros((n, 1), dtype=np.int32), cond, _LAPACK[key], False, False)[1]
    return x[:n] if m > n else x


def _gmres(matvec, b, rtol, maxiter):
    """GMRES for ``A x = b`` from ``x = 0`` without restarts: ``(x, iterations, converged)``.

    Arnoldi with classical Gram–Schmidt applied twice (vectorised, orthogonal to rounding), the Hessenberg
    matrix reduced by Givens rotations as it grows (its least-squares residual is then the last entry of the
    rotated right-hand side); stops once that residual is at most ``rtol · ‖b‖``, at a breakdown (the Krylov
    space holds the solution), or after ``maxiter`` products (at most ``b.size``: the whole space, where exact
    arithmetic has solved the system).
    """
    maxiter = min(int(maxiter), b.size)
    beta = float(np.linalg.norm(b))
    if beta == 0.0 or maxiter < 1:
        return np.zeros_like(b), 0, beta == 0.0
    V = np.zeros((maxiter + 1, b.size))
    H = np.zeros((maxiter + 1, maxiter))  # rotated to upper triangular, column by column
    cs, sn, g = np.zeros(maxiter), np.zeros(maxiter), np.zeros(maxiter + 1)
    V[0], g[0] = b / beta, beta
    converged, j = False, 0
    for j in range(1, maxiter + 1):
        w = matvec(V[j - 1])
        h = V[:j] @ w
        w = w - h @ V[:j]
        h2 = V[:j] @ w  # the second pass: one pass loses orthogonality on ill-conditioned Krylov spaces
        w = w - h2 @ V[:j]
        col = np.append(h + h2, np.linalg.norm(w))
        for i in range(j - 1):  # the earlier rotations, then the one that zeroes the new subdiagonal entry
            col[i], col[i + 1] = cs[i] * col[i] + sn[i] * col[i + 1], cs[i] * col[i + 1] - sn[i] * col[i]
        hn, r = float(col[j]), float(np.hypot(col[j - 1], col[j]))
        cs[j - 1], sn[j - 1] = (col[j - 1] / r, hn / r) if r > 0.0 else (1.0, 0.0)
        col[j - 1], col[j] = r, 0.0
        H[:j + 1, j - 1] = col
        g[j], g[j - 1] = -sn[j - 1] * g[j - 1], cs[j - 1] * g[j - 1]
        converged = abs(g[j]) <= rtol * beta
        if converged or hn <= np.finfo(float).eps * r:  # or a breakdown
            break
        V[j] = w / hn
    y = _solve_tri(np.asfortranarray(H[:j, :j]), g[:j]) if j else np.zeros(0)
    return y @ V[:j], j, converged

def _tr(M):
    return np.swapaxes(M, -1, -2)


class _Episodes:
    """Everything that stays fixed across episodes, and the three steps of an episode.

    The window equations (B) are ``Rf (C z - c0) = 0`` on the QR-reduced features ``Rf``. In
    policy evaluation the ``P`` columns are constant (``δxx`` enters only through ``<δxx, P>``),
    and in cost extraction so are the ``S`` columns (with their utility rows). Both constant blocks
    are factored once (``Q1 R1``); an episode then solves only for the few unknowns that change
    (``K⁺``, or ``G, H``; ``R`` and ``H``) on the projection onto their orthogonal complement, and
    gets ``P`` (or ``S``) by one triangular back-substitution. Every solve reuses the same two
    factorisations, so an episode costs ``O(d² · (nm + m²))`` flops (``d`` the feature size).
    """

    def __init__(self, Rf, U, u, Ke, weight, inner_iterations, inner_tol, discrete=False, Rpe=None, cross=False):
        self.Rf = Rf
        # a cost with a cross term x'Sx + 2x'Nu + u'Ru (docs/design.md §3.7): U is the factor of
        # [Fx, Fu, 2 X⊗U], and vec N (row-major) joins S in the batch LS's constant block
        self.cross = bool(cross)
        Rpe = Rf if Rpe is None else Rpe  # policy evaluation's factor: the noise-compensated one on noisy data
        self.Rpe = Rpe
        self.U = weight * U
        self.u = weight * u
        self.Ke = Ke
        self.discrete = bool(discrete)
        self.m, self.n = Ke.shape
        n, m = self.n, self.m
        self.p = p = vech_size(n)
        self.pm = vech_size(m)
        self.inner_iterations = inner_iterations
        self.inner_tol = inner_tol
        self.pi_solves = 0
        self.inner_capped = 0
        self.Rx = Rpe[:, p:]  # acts on the coefficients of Ixx, Ixu (, Iuu) in policy evaluation
        self.Rxe = Rf[:, p:]  # ... and in cost extraction
        # policy evaluation: the P block [I; 0] of C is constant
        self.Qp, self.Rp = np.linalg.qr(Rpe[:, :p])
        # cost extraction: the S block (window and utility rows) is constant
        self.rows_w = Rf.shape[0]
        const_w, const_u = Rf[:, p:2 * p], self.U[:, :p]
        if self.cross:  # N enters the window rows as 2 <Ixu, N> and the utility rows as 2 x'Nu, whatever 𝒦
            const_w = np.hstack([const_w, 2.0 * Rf[:, 2 * p:2 * p + n * m]])
            const_u = np.hstack([const_u, self.U[:, p + self.pm:]])
        self.Qs, self.Rs = np.linalg.qr(np.vstack([const_w, const_u]))
        self.Em, self.En = sym_basis(m), sym_basis(n)
        self.Eg = gain_basis(m, n)
        # Policy evaluation on the complement of the P block, compressed once: the projected window
        # rows (I - Qp Qp') Rx have rank <= their column count, so their triangular factor Rc carries
        # the same least squares on fewer rows; Qp' Rx gives P by back-substitution. Both are kept as
        # full-matrix blocks (Ixx as n×n, Ixu as n×m, Iuu as m×m) so that a PI step is a few small
        # matrix products with K, R, S (no coefficient vectors, no projection per step).
        # Both sit in one stack (the compressed rows first) so that a step forms its blocks once.
        Rc = np.linalg.qr(self._project(self.Qp, self.Rx), mode="r")
        self.rows_c = Rc.shape[0]
        self.Mpe = np.vstack([Rc, self.Qp.T @ self.Rx])  # (the Jacobian reads these rows as a matrix)
        self.Xpe = self._full_blocks(self.Mpe)
        # a continuous PI step (evaluate) needs the n×n blocks on the compressed rows only, and there only on the
        # rows whose Ixx coefficients are not zero (Rc is triangular: its first p rows); P's rows take the
        # coefficients as one matrix-vector product. Laid out so that K times every block is one product
        if not self.discrete:
            Xx, Xu = self.Xpe[0], self.Xpe[1]
            nz = np.flatnonzero(np.any(self.Mpe[:self.rows_c, :p] != 0, axis=1))
            self._top = top = int(nz[-1]) + 1 if nz.size else 0
            self._XxT = np.ascontiguousarray(Xx[:top].transpose(1, 0, 2)).reshape(n, top * n)  # (n, top·n)
            self._XuT = np.ascontiguousarray(Xu[:self.rows_c].transpose(2, 0, 1))  # (m, rows_c, n): Xu[r]'
            self._Mx = np.ascontiguousarray(self.Mpe[:top, :p])
            self._Mp = np.ascontiguousarray(self.Mpe[self.rows_c:])
        # the batch least squares: the rows where the P columns of the window factor are not zero
        nzp = np.flatnonzero(np.any(Rf[:, :p] != 0, axis=1))
        self._Rfp = np.ascontiguousarray(Rf[:int(nzp[-1]) + 1 if nzp.size else 0, :p])
        self._extracted = None  # the last batch least squares (its kernel and outputs), which a Newton step reads
        # noisy data (no cross term): the batch LS constrained to S ⪰ 0, R ≻ 0 where its least squares lies outside
        # them (:meth:`episode_map`); robust mode sets it where its start is the constrained least squares
        self.cones = False
        # those compressed paths pay only where they skip enough of the blocks' products: on the paper's F-16
        # (n = 3, 162 flops skipped) their extra calls cost 10 % more an episode; from n = 8 they save 14 % and
        # more (docs/design.md §3.1, *Speed*). A flop count, never a timing
        skipped = 2.0 * m * n * n * (self.Mpe.shape[0] - getattr(self, "_top", 0))
        self._compressed = not self.discrete and skipped >= COMPRESSED_MIN_FLOPS

    # -- helpers ------------------------------------------------------------------------------------
    def _coef(self, A2=None, A3=None, A4=None):
        """Feature coefficients without the δxx block (batched over leading axes)."""
        return functional(self.n, self.m, None, A2, A3, A4, self.discrete)[..., self.p:]

    @staticmethod
    def _project(Q, M):
        """``(I - Q Q') M``: the part of ``M`` the constant block cannot fit."""
        return M - Q @ (Q.T @ M)

    def _full_blocks(self, M):
        """Columns of ``M`` (on the Ixx, Ixu (, Iuu) coefficients) as full-matrix tensors ``(rows, ·, ·)``.

        ``Xx[r]`` is the symmetric n×n matrix with ``<Xx[r], A> = (M @ coef(A2=A))[r]`` for every
        symmetric ``A`` (half the vech column off the diagonal), likewise ``Xuu``; ``Xu[r]`` is n×m.
        """
        n, m, p = self.n, self.m, self.p

        def full(cols, k):
            V = vech(sym(np.eye(k * k).reshape(k * k, k, k)))  # (k², vech): coef of each unit matrix
            return (cols @ V.T).reshape(-1, k, k)

        Xx = full(M[:, :p], n)
        Xu = M[:, p:p + n * m].reshape(-1, n, m)
        Xuu = full(M[:, p + n * m:], m) if self.discrete else None
        return Xx, Xu, Xuu

    @staticmethod
    def _apply(X, A2, A3=None, A4=None):
        """``M @ coef(A2, A3, A4)`` for the blocks ``X`` of :meth:`_full_blocks` (A's unbatched)."""
        Xx, Xu, Xuu = X
        out = Xx.reshape(Xx.shape[0], -1) @ np.ravel(A2)
        if A3 is not None:
            out = out + Xu.reshape(Xu.shape[0], -1) @ np.ravel(A3)
        if A4 is not None:
            out = out + Xuu.reshape(Xuu.shape[0], -1) @ np.ravel(A4)
        return out

    def _pe_blocks(self, X, K, R, S, N=None, with_z=False):
        """Policy evaluation's non-P columns and right-hand side on the blocks ``X``: ``(W, w)``.

        Continuous: with ``G = R K⁺`` the window term is ``-2<Ixx, K'G> - 2<Ixu, G'>``, so the
        column of ``G_bi`` is ``Z_bi = -2 (K Xx + Xu')_bi`` and that of ``K⁺_ai`` is ``(R Z)_ai``.
        Discrete: the G columns are ``Z`` itself and the H columns ``-(K Xx K' + 2 sym(K Xu) + Xuu)``
        on the symmetric basis.

        A cross weight ``N``: continuous, ``B'P = RK⁺ - N'``, whose ``N'`` share of the window term and
        the stage cost's ``-2 sym(NK)`` leave ``-2<Ixu, N>`` on the right (the unknown stays ``K⁺``);
        discrete, the stage cost under ``K`` is ``S + K'RK - 2 sym(NK)`` (``G = B'P(A - BK)`` unchanged).
        ``with_z``: also ``Z`` (rows, m, n), of which a continuous ``W`` is ``R Z``.
        """
        Xx, Xu, Xuu = X
        rows = Xx.shape[0]
        Z = -2.0 * (np.matmul(K, Xx) + _tr(Xu))  # (rows, m, n)
        if self.discrete:
            KXu = np.matmul(K, Xu)
            T = -(np.matmul(np.matmul(K, Xx), K.T) + KXu + _tr(KXu) + Xuu)  # symmetric (rows, m, m)
            W = np.hstack([Z.reshape(rows, -1), T.reshape(rows, -1) @ self.Em.reshape(self.pm, -1).T])
        else:
            W = np.matmul(R, Z).reshape(rows, -1)
        if N is None:
            w = -self._apply(X, S + K.T @ R @ K)
        elif self.discrete:
            w = -self._apply(X, S + K.T @ R @ K - N @ K - K.T @ N.T)
        else:
            w = -self._apply(X, S + K.T @ R @ K, 2.0 * N)
        return (W, w, Z) if with_z else (W, w)

    # -- 1. policy iteration (eq. 11-12; discrete: the Q-function PI of docs/design.md §3.6) -------
    def evaluate(self, K, S, R, N=None):
        """Off-policy policy evaluation at gain ``K`` for ``(S, R)`` (and a cross weight ``N``): ``(P, K⁺, k)``.

        One small least squares on the compressed complement of the P block (:meth:`_pe_blocks`),
        then ``P`` by back-substitution: the least squares of the window rows with the ``P`` block projected out.
        """
        c = self.rows_c
        if not self._compressed or N is not None:
            W, w = self._pe_blocks(self.Xpe, K, R, S, N)
            k = _lstsq(W[:c], w[:c])
            P = unvech(_solve_tri(self.Rp, w[c:] - W[c:] @ k), self.n)
            return P, self._next_gain(k, K, R, N), k
        # the same least squares as _pe_blocks poses, on the compressed rows only: Z = -2 (K Xx + Xu') there, with
        # K Xx one product over the rows that have Ixx coefficients, and w = -<Xx, S> - <K Xx, R K>
        n, m, top = self.n, self.m, self._top
        Y = (K @ self._XxT).reshape(m, top, n)
        Z = -2.0 * self._XuT
        Z[:, :top] -= 2.0 * Y
        W = (R @ Z.reshape(m, -1)).reshape(m, c, n).transpose(1, 0, 2).reshape(c, m * n)
        RK = R @ K
        w = np.zeros(c)
        w[:top] = -(self._Mx @ vech(S)) - np.einsum("ari,ai->r", Y, RK)
        k = _lstsq(W, w)
        # P's rows: w - W k = -M [vech(S + K'RK - 2 sym(K'G)); -2 vec G'], G = R K⁺, on their coefficients
        G = R @ k.reshape(m, n)
        KG = K.T @ G
        coef = np.concatenate([vech(S + K.T @ RK - KG - KG.T), -2.0 * G.T.ravel()])
        P = unvech(_solve_tri(self.Rp, -(self._Mp @ coef)), n)
        return P, self._next_gain(k, K, R, N), k

    def _next_gain(self, k, K, R, N=None):
        n, m = self.n, self.m
        if not self.discrete:
            return k.reshape(m, n)
        G, H = k[:m * n].reshape(m, n), unvech(k[m * n:], m)
        # (R + B'PB)⁻¹(B'PA + N'), B'PA = G + HK
        return np.linalg.solve(R + H, G + H @ K if N is None else G + H @ K + N.T)

    def policy_iteration(self, S, R, K0, N=None):
        """Off-policy PI for ``(S, R)`` (and a cross weight ``N``) from gain ``K0``: ``(P, K, converged, H_uu)``
        (``H_uu = R + B'PB`` in discrete time, else None).

        Stops at ``inner_tol``, or at the data's accuracy floor: once the gain change is below
        1e-8 relative and has stopped shrinking for three iterations (noisy data: the fixed point
        of the data's PI map is reached to what the windows resolve, not to rounding).
        """
        K = K0
        P = Huu = None
        converged = False
        history = []
        for _ in range(self.inner_iterations):
            P, K_next, k = self.evaluate(K, S, R, N)
            if self.discrete:
                Huu = R + unvech(k[self.m * self.n:], self.m)
            if not (np.isfinite(K_next).all() and np.isfinite(P).all()):
                raise _Diverged("policy iteration produced non-finite values")
            delta = np.linalg.norm(K_next - K) / max(1.0, np.linalg.norm(K_next))
            K = K_next
            history.append(delta)
            if delta <= self.inner_tol or (delta < 1e-8 and len(history) > 3 and delta >= min(history[-4:-1])):
                converged = True
                break
        else:  # the budget spent while still contracting: converged if the geometric tail is below the floor
            q = float(np.max(np.divide(history[-3:], np.maximum(history[-4:-1], np.finfo(float).tiny)))) \
                if len(history) > 3 else 1.0
            converged = q < 1.0 and history[-1] * q / (1.0 - q) < 1e-8
        self.pi_solves += 1
        return P, K, converged, Huu

    # -- 2. kernel gradient step (eq. 13-16) --------------------------------------------------------
    def gradient_kernel(self, P, K, alpha, Huu=None):
        """Kernel gradient step on ``E = tr(e'e)``, ``e = K - K̂``: ``(𝒫, 𝒦)``.

        Continuous (eq. 15-16): ``𝒫 = P - α (P⁻¹K'e + e'KP⁻¹)``, ``𝒦 = K P⁻¹ 𝒫``. Discrete: the
        gain is ``H_uu⁻¹ H_ux`` of the Q-kernel (``H_uu = R + B'PB`` kept); the step acts on
        ``H_ux`` along the gradient ``H_uu⁻¹ e`` of ``½E``: ``𝒦 = K - α H_uu⁻² e``, ``𝒫 = P``.
        """
        e = K - self.Ke
        if self.discrete:
            return P, K - alpha * np.linalg.solve(Huu, np.linalg.solve(Huu, e))
        PinvKt = np.linalg.solve(P, K.T)  # P⁻¹ K'  (n, m)
        G = PinvKt @ e
        Pc = sym(P - alpha * (G + G.T))
        return Pc, PinvKt.T @ Pc


    # -- 3. constrained batch least squares (eq. 17-21) ---------------------------------------------
    def _ext_columns(self, Kc):
        """Reduced columns of the ``R`` (and ``H``) unknowns of cost extraction at ``𝒦``: (rows_w + rows_u, k)."""
        cols = [self._coef(*bellman_coefficients(Kc, R=self.Em, G=self.Em @ Kc)[1:])]
        if self.discrete:
            cols.append(self._coef(*bellman_coefficients(Kc, H=self.Em)[1:]))
        Aw = self.Rxe @ np.vstack(cols).T
        Au = np.zeros((self.U.shape[0], Aw.shape[1]))
        Au[:, :self.pm] = self.U[:, self.p:self.p + self.pm]
        return np.vstack([Aw, Au])

    def _ext_rhs(self, Pc):
        b = np.zeros(self.rows_w + self.u.size)
        b[:self._Rfp.shape[0]] = -(self._Rfp @ vech(Pc))  # the rows of Rf's P columns that are not zero
        b[self.rows_w:] = self.u
        return b

    def extract(self, Pc, Kc, full=False):
        """Constrained batch LS for ``(S, R)`` given the kernel ``(𝒫, 𝒦)`` (``full``: also ``(A, b, v, Ã, r, Qs'A)``,
        the columns, right-hand side and solution of the projected system, the projected columns ``Ã`` and
        residual ``r`` it leaves, for the derivatives).

        With a cross term ``(S, R, N)`` (not ``full``): ``N`` in the constant block with ``S``.
        """
        last = self._extracted
        if self._compressed and last is not None and np.array_equal(last[0], Pc) and np.array_equal(last[1], Kc):
            out = last[2]  # the episode's own, which a Newton step's derivative reads again
        else:
            A = self._ext_columns(Kc)
            b = self._ext_rhs(Pc)
            Ab = np.column_stack([A, b])
            QsAb = self.Qs.T @ Ab  # one pass over Qs for the columns and the right-hand side, one to project them
            QsA, Qsb = QsAb[:, :-1], QsAb[:, -1]
            Atb = Ab - self.Qs @ QsAb
            At, bt = Atb[:, :-1], Atb[:, -1]
            v = np.linalg.lstsq(At, bt, rcond=None)[0]
            s = _solve_tri(self.Rs, Qsb - QsA @ v)  # Rs⁻¹ Qs'(b - A v)
            out = (s, v, A, b, At, bt - At @ v, QsA)
            if self._compressed:  # (below that size the comparison and copies cost more than they save)
                self._extracted = (Pc.copy(), Kc.copy(), out)
        s, v, A, b, At, r_e, QsA = out
        if self.cross:
            p = self.p
            return unvech(s[:p], self.n), unvech(v[:self.pm], self.m), s[p:].reshape(self.n, self.m)
        S, R = unvech(s, self.n), unvech(v[:self.pm], self.m)
        return (S, R, A, b, v, At, r_e, QsA) if full else (S, R)

    def extract_constrained(self, Pc, Kc, R0):
        """The batch LS of :meth:`extract` constrained to ``S ⪰ 0``, ``R ≻ 0`` (no cross term): ``(S, R)``, or
        None where the cone program reports no optimum (:func:`ioc.methods.cone.cone_lstsq`). ``R0``: the
        unconstrained least squares' ``R``, whose size sets the floor of ``R ≻ 0``."""
        A = self._ext_columns(Kc)
        const = np.vstack([self.Rxe[:, :self.p], self.U[:, :self.p]])  # the S block, window and utility rows
        M = np.hstack([const, A])
        theta, _ = cone_lstsq(M, self._ext_rhs(Pc), _cone_blocks(0, self.p, self.n, self.m, R0))
        if theta is None:
            return None
        return unvech(theta[:self.p], self.n), unvech(theta[self.p:self.p + self.pm], self.m)

    def episode_map(self, P, K, alpha, Huu=None):
        """Kernel step and batch LS from a PI result: the next ``(vech S, vech R)`` (with ``vec N``: cross term).

        With :attr:`cones` the batch LS is constrained to ``S ⪰ 0``, ``R ≻ 0`` where its least squares lies
        outside them by more than ``NOISY_CONE_TOL`` (:meth:`extract_constrained`).
        """
        Pc, Kc = self.gradient_kernel(P, K, alpha, Huu)
        cost = self.extract(Pc, Kc)
        if self.cones and not self.cross and _cone_violation(*cost) > NOISY_CONE_TOL:
            cost = self.extract_constrained(Pc, Kc, cost[1]) or cost
        return _pack(*cost)

    # -- the derivative of the episode map (robust mode) --------------------------------------------
    def _jacobian_constants(self) -> dict:
        """Products of the fixed factors that every Jacobian reads (computed once per fit, at its first call).

        ``T1 = Rp⁻¹ Qp' Rx`` is the ``vech P`` of a unit change of policy evaluation's right-hand side
        coefficients, ``T2 = Rs⁻¹ Qs' Rf_P`` the ``vech S`` of a unit change of ``vech 𝒫``, and ``T21 = T2 T1``
        (on the Ixx coefficients) chains the two for the S directions. With them a Jacobian applies no ``p × p``
        matrix to all ``dim θ`` directions (docs/design.md §3.1, *Speed*).
        """
        if getattr(self, "_jac", None) is None:
            rw, p = self.rows_w, self.p
            QsRfp, QsRxe = self.Qs[:rw].T @ self.Rf[:, :p], self.Qs[:rw].T @ self.Rxe
            T1, T2 = _solve_tri(self.Rp, self.Mpe[self.rows_c:]), _solve_tri(self.Rs, QsRfp)
            # T21's S columns only: the R directions' share goes through T1 C' (pm columns) in each Jacobian
            self._jac = {"QsRfp": QsRfp, "QsRxe": QsRxe, "T1": T1, "T2": T2, "T21": T2 @ T1[:, :p]}
        return self._jac

    def jacobian(self, S, R, P, K, Huu, alpha):
        """Jacobian ``J = dθ'/dθ`` of the episode map ``θ = (vech S, vech R) ↦ θ'`` at a converged PI.

        Analytic and batched over all ``dim θ`` directions, on the two factorisations of the
        episode (no PI at another cost): the derivative of the policy-evaluation least squares
        at the converged gain (the dependence through that gain vanishes at a Newton–Kleinman
        fixed point), of the kernel step (eq. 15-16) and of the batch least squares (eq. 19-21,
        with the residual term of a least-squares derivative). Returns ``(J, θ')``.

        Every direction's ``d vech S'`` is ``-T21 C'`` (``C`` the mostly zero coefficients of the direction,
        ``T21`` a constant of the fit, :meth:`_jacobian_constants`) plus products of ``p × nm`` matrices with
        the ``nm`` small derivatives of each direction (``dK⁺``, ``Δ' = dK⁺ - X' dP``, ``d𝒦``): ``O(m n⁵)``
        flops, ``n`` times the output's size (a dense ``p × p`` factor times all directions, ``n⁶``, is never
        formed; docs/design.md §3.1, *Speed*).
        """
        n, m, p, pm = self.n, self.m, self.p, self.pm
        D, nm = p + pm, n * m
        c = self._jacobian_constants()
        Eth_R = np.concatenate([np.zeros((p, m, m)), self.Em])   # dR of each direction (D, m, m)
        # 1. policy evaluation at the converged K, on its compressed rows (those of evaluate): the complement
        # of the P block (first rows_c) and Qp' (the rest), so no projection is formed
        rc = self.rows_c
        W, w = self._pe_blocks(self.Xpe, K, R, S)
        k = _lstsq(W[:rc], w[:rc])
        r_c = w[:rc] - W[:rc] @ k
        Wc = W[:rc] if rc >= W.shape[1] else np.vstack([W[:rc], np.zeros((W.shape[1] - rc, W.shape[1]))])
        Qw, Rw = np.linalg.qr(Wc)
        Qw = Qw[:rc]
        # dw = -M C' on the compressed rows, C (D, f) the right-hand side's coefficients of each direction. A unit
        # dS moves its own Ixx coefficient alone (C = [I 0] on the S directions), so M C' is M's first p columns
        # there and a product for the pm R directions only
        CR = self._coef(*bellman_coefficients(K, S=np.zeros((pm, n, n)), R=self.Em)[1:])  # (pm, f)
        T1CR = c["T1"] @ CR.T
        QwM = -np.hstack([Qw.T @ self.Mpe[:rc, :p], Qw.T @ (self.Mpe[:rc] @ CR.T)])  # Qw' (dw - dW k), (k, D)
        dP0 = -np.hstack([c["T1"][:, :p], T1CR])  # Rp⁻¹ Qp' (dw - dW k): dP before the gain's share, (p, D)
        dWr = None
        if not self.discrete:  # W = R Z is linear in R: W(dR) k and W(dR)' r (the R directions: the last pm)
            Zg = -2.0 * (np.matmul(K, self.Xpe[0]) + _tr(self.Xpe[1]))  # (rows, m, n)
            WR = np.matmul(self.Em[:, None], Zg[None]).reshape(pm, Zg.shape[0], nm)  # W(E_j) (pm, rows, nm)
            dWk = (WR @ k).T  # (rows, pm)
            QwM[:, p:] -= Qw.T @ dWk[:rc]
            RpdWk = _solve_tri(self.Rp, dWk[rc:])  # also the kernel step's, below
            dP0[:, p:] -= RpdWk
            dWr = np.zeros((W.shape[1], D))
            dWr[:, p:] = (_tr(WR[:, :rc]) @ r_c).T  # W(dR)' r on the complement: r lies in it
        dk = _solve_tri(Rw, QwM)
        if dWr is not None:  # the residual term of a least-squares derivative
            dk += _solve_tri(Rw, _solve_tri(Rw, dWr, trans="T"))
        RpW = _solve_tri(self.Rp, W[rc:])  # Rp⁻¹ Qp' W (p, k)
        dP = unvech((dP0 - RpW @ dk).T, n)  # (D, n, n)
        if self.discrete:
            dG = dk[:nm].T.reshape(D, m, n)
            dH = unvech(dk[nm:].T, m)
            Kp = self._next_gain(k, K, R)
            dHuu = Eth_R + dH
            dK = np.linalg.solve(Huu, dG + dH @ K - dHuu @ Kp)
        else:
            dK = dk.T.reshape(D, m, n)
        # 2. kernel step; T2 vech(d𝒫) is taken through the small derivatives: dP's share through T21 and
        # T2 Rp⁻¹ Qp' W (times dK⁺), the step's own (linear in dK and Δ = dK' - dP X) through its p × 2nm matrix Psi
        e = K - self.Ke
        T2dPc = -np.hstack([c["T21"], c["T2"] @ T1CR])
        if self.discrete:
            Y = np.linalg.solve(Huu, e)
            Z = np.linalg.solve(Huu, Y)
            dY = np.linalg.solve(Huu, dK - dHuu @ Y)
            dZ = np.linalg.solve(Huu, dY - dHuu @ Z)
            Pc, Kc = P, K - alpha * Z
            dPc, dKc = dP, dK - alpha * dZ
        else:
            X = np.linalg.solve(P, K.T)  # as gradient_kernel computes it: θ' is the episode's to the last bit
            Pinv = np.linalg.solve(P, np.eye(n))
            Gm = X @ e
            Pc = sym(P - alpha * (Gm + Gm.T))
            Kc = X.T @ Pc
            Dt = dK - X.T @ dP  # Δ' (D, m, n)
            dXt = Dt @ Pinv  # dX' = (P⁻¹ Δ)' for every direction, one inverse
            dGm = _tr(dXt) @ e + X @ dK
            dPc = dP - alpha * (dGm + _tr(dGm))
            dKc = dXt @ Pc + X.T @ dPc
            # d𝒫 - dP = -α sym2(P⁻¹ Δ e + X dK), Δ' = dK - X' dP: Psi on the unit m × n matrices of dK and Δ'
            G = np.concatenate([X @ self.Eg, Pinv @ _tr(self.Eg) @ e])  # (2nm, n, n)
            Psi = -alpha * vech(G + _tr(G)).T  # (p, 2nm)
            Psi[:, :nm] -= RpW  # dK = dK⁺ multiplies both dP's share and the step's
            T2dPc[:, p:] -= c["T2"] @ RpdWk
            T2dPc += (c["T2"] @ Psi) @ np.vstack([dk, Dt.reshape(D, nm).T])
        if self.discrete:
            T2dPc -= (c["T2"] @ RpW) @ dk
        # 3. batch least squares: v from the projected system, s by back-substitution
        S1, R1, A, b, v, At, r_e, QsA = self.extract(Pc, Kc, full=True)
        # the extraction columns' coefficients are linear in d𝒦: their change per unit m × n matrix of d𝒦
        dKE = _tr(self.Eg)[:, None] @ self.Em[None]  # E_ai' E_j: (nm, pm, n, m)
        dA2 = dKE @ Kc  # E_ai' E_j Kc; the other term Kc' E_j E_ai is its transpose (E_j symmetric)
        dA2 = -(dA2 + _tr(dA2))
        dCu = self._coef(dA2, -2.0 * dKE, np.zeros((nm, pm, m, m)) if self.discrete else None)  # (nm, pm, f)
        rw = self.rows_w
        # dA (rows, k) per direction is zero on the utility rows, and on the window rows it is dC_j Rxe' (the H
        # columns of discrete time have the R columns' derivative). Only dA v and dA' r_e are needed, both
        # linear in d𝒦 (nm numbers per direction): Phi' vec d𝒦 = dC v, dAu' vec d𝒦 = dA' r_e
        vw = v[:pm] + v[pm:2 * pm] if self.discrete else v[:pm]
        Phi = vw @ dCu  # (nm, f)
        dAu = dCu @ (self.Rxe.T @ r_e[:rw])  # (nm, pm)
        dKcv, dPv = dKc.reshape(D, nm).T, vech(dPc).T  # (nm, D), (p, D)
        Qa, Ra = np.linalg.qr(At)
        QaQs = Qa.T @ self.Qs
        # Qa'(I - Qs Qs')(db - dA v), db - dA v = -[Rf_p dPv + Rxe dCv; 0], from small left factors
        LaP = Qa[:rw].T @ self.Rf[:, :p] - QaQs @ c["QsRfp"]
        LaC = (Qa[:rw].T @ self.Rxe - QaQs @ c["QsRxe"]) @ Phi.T
        dAr = (dKcv.T @ dAu).T  # dA' r_e (pm, D)
        if self.discrete:
            dAr = np.vstack([dAr, dAr])
        dv = _solve_tri(Ra, -(LaP @ dPv + LaC @ dKcv))
        # residual term ((I - Qs Qs') dA)' r_e = dA' r_e, since r_e is orthogonal to Qs
        dv += _solve_tri(Ra, _solve_tri(Ra, dAr, trans="T"))
        # ds = Rs⁻¹ Qs' (db - dA v - A dv) = -T2 dPv - Rs⁻¹ Qs' Rxe Phi' vec d𝒦 - Rs⁻¹ Qs' A dv
        ds = -T2dPc - _solve_tri(self.Rs, c["QsRxe"] @ Phi.T) @ dKcv - _solve_tri(self.Rs, QsA) @ dv
        J = np.vstack([ds, dv[:pm]])
        return J, _pack(S1, R1)

    def tangent(self, S, R, P, K, Huu, alpha):
        """The episode map's derivative as a product: ``(jvp, θ')`` with ``jvp(δθ) = J δθ`` (:meth:`jacobian`'s
        ``J``, never formed; ``δθ`` a vector or a ``(D, q)`` block).

        The same derivative as :meth:`jacobian` (policy evaluation's least squares at the converged gain, the
        kernel step, the batch least squares with its residual term) taken along one direction: what does not
        depend on the direction (the two small QRs, the kernel step's matrices, the extraction's columns and
        residual) is made here once, and a product is a few matrix-vector products with the episode's reduced
        factors, ``O(d²)`` flops (``d ≈ n²`` rows): about an episode's work, no ``p × p`` constant of the fit.
        """
        n, m, p, pm = self.n, self.m, self.p, self.pm
        nm, rc, rw = n * m, self.rows_c, self.rows_w
        # policy evaluation at the converged K on its compressed rows, as jacobian
        W, w, Zg = self._pe_blocks(self.Xpe, K, R, S, with_z=True)
        k = _lstsq(W[:rc], w[:rc])
        r_c = w[:rc] - W[:rc] @ k
        Wc = W[:rc] if rc >= W.shape[1] else np.vstack([W[:rc], np.zeros((W.shape[1] - rc, W.shape[1]))])
        Qw, Rw = np.linalg.qr(Wc)
        QwT, W_p, Mp = Qw[:rc].T, W[rc:], self.Mpe[:, :p]
        if not self.discrete:  # W = R Z is linear in R: W(dR) k = Z vec(dR k), W(dR)' r = vec(dR Σ r Z)
            Zg = Zg.reshape(-1, nm)
            kmat, Zr = k.reshape(m, n), (r_c @ Zg[:rc]).reshape(m, n)
        else:
            Kp = self._next_gain(k, K, R)
        e = K - self.Ke
        if self.discrete:
            Y = np.linalg.solve(Huu, e)
            Z = np.linalg.solve(Huu, Y)
            Pc, Kc = P, K - alpha * Z
        else:
            X = np.linalg.solve(P, K.T)  # as gradient_kernel
            Pinv = np.linalg.solve(P, np.eye(n))
            Gm = X @ e
            Pc = sym(P - alpha * (Gm + Gm.T))
            Kc = X.T @ Pc
        # the batch least squares at (𝒫, 𝒦) and what its derivative reads
        S1, R1, A, b, v, At, r_e, QsA = self.extract(Pc, Kc, full=True)
        Qa, Ra = np.linalg.qr(At)  # Qa' Qs = 0: Ã is the columns' part the constant block cannot fit
        QaT, QsT, QsA = Qa[:rw].T, self.Qs[:rw].T, _solve_tri(self.Rs, QsA)
        Vw = unvech(v[:pm] + v[pm:2 * pm] if self.discrete else v[:pm], m)  # the R (and H) columns' weights
        g = self.Rxe.T @ r_e[:rw]  # the extraction's window residual on the coefficients: dA' r_e = <dC, g>
        g2, g3 = unvech(g[:p], n), g[p:p + nm].reshape(n, m)
        g2 = 0.5 * (g2 + np.diag(np.diag(g2)))  # <vech(sym A), g[:p]> = <A, g2> for symmetric A
        Rf_p, Rxe, zeros_u = self.Rf[:, :p], self.Rxe, np.zeros(pm) if self.discrete else None

        def one(d):
            dS, dR = unvech(d[:p], n), unvech(d[p:], m)
            # 1. policy evaluation: dw = -M coef(dS + K'dR K) on the compressed rows, dW from dR (continuous)
            dw = -(Mp @ vech(dS + K.T @ dR @ K))
            if self.discrete:
                dk = _solve_tri(Rw, QwT @ dw[:rc])
            else:
                dWk = Zg @ (dR @ kmat).ravel()
                dw = dw - dWk
                dk = _solve_tri(Rw, QwT @ dw[:rc]) + _solve_tri(Rw, _solve_tri(Rw, (dR @ Zr).ravel(), trans="T"))
            dP = unvech(_solve_tri(self.Rp, dw[rc:] - W_p @ dk), n)
            # 2. the kernel step
            if self.discrete:
                dH = unvech(dk[nm:], m)
                dHuu = dR + dH
                dK = np.linalg.solve(Huu, dk[:nm].reshape(m, n) + dH @ K - dHuu @ Kp)
                dY = np.linalg.solve(Huu, dK - dHuu @ Y)
                dPc, dKc = dP, dK - alpha * np.linalg.solve(Huu, dY - dHuu @ Z)
            else:
                dK = dk.reshape(m, n)
                dXt = (dK - X.T @ dP) @ Pinv
                dGm = dXt.T @ e + X @ dK
                dPc = dP - alpha * (dGm + dGm.T)
                dKc = dXt @ Pc + X.T @ dPc
            # 3. the batch least squares: db - dA v on the window rows (zero on the utility rows), dA' r_e
            KVd = Kc.T @ Vw @ dKc
            dC = np.concatenate([vech(-(KVd + KVd.T)), (-2.0 * dKc.T @ Vw).ravel()]
                                + ([zeros_u] if self.discrete else []))
            y = -(Rf_p @ vech(dPc) + Rxe @ dC)
            Mr = Kc @ g2 @ dKc.T + dKc @ g3  # dA_j' r_e = -2 <E_j, Mr>
            dAr = -2.0 * vech(Mr + Mr.T - np.diag(np.diag(Mr)))
            Qy = QsT @ y
            dv = _solve_tri(Ra, QaT @ y
                            + _solve_tri(Ra, np.concatenate([dAr, dAr]) if self.discrete else dAr, trans="T"))
            ds = _solve_tri(self.Rs, Qy) - QsA @ dv
            return np.concatenate([ds, dv[:pm]])

        def jvp(d):
            d = np.asarray(d, float)
            return one(d) if d.ndim == 1 else np.column_stack([one(c) for c in d.T])

        return jvp, _pack(S1, R1)

    def _step_costs(self):
        """Modelled flops of a Newton step's parts: ``(dense, setup, product)``.

        ``dense``: :meth:`jacobian` (with the fit's constants while they are not made) and its LU; ``setup``:
        :meth:`tangent`'s direction-free part; ``product``: one Jacobian-vector product with its Arnoldi step.
        Each counts the multiply-adds of its products and solves (twice, as flops; the constants' square products
        at :data:`GEMM_RATE` times the rate) and the fixed cost of its NumPy and LAPACK calls as :data:`CALL_FLOPS`
        each, which dominates below n ≈ 12 (docs/design.md §3.1, *Speed*). A model, never a timing: the same
        data take the same path on any machine.
        """
        n, m, p, pm = self.n, self.m, self.p, self.pm
        nm, rc, rw, D = n * m, self.rows_c, self.rows_w, self.p + self.pm
        rows, f, ru = self.Mpe.shape[0], self.Rxe.shape[1], self.U.shape[0]
        kp, ke = (nm + pm, 2 * pm) if self.discrete else (nm, pm)
        # the extraction at (𝒫, 𝒦) and policy evaluation's blocks, least squares and QR: shared by both paths
        shared = rows * n * n * m + 2 * rc * kp * kp + rw * f * ke + 3 * (rw + ru) * p * ke + (rw + ru) * ke * ke
        dense = shared + 3 * p * nm * (D + p) + nm * rc * p + D ** 3 / 3
        if getattr(self, "_jac", None) is None:  # T1, T2, T21 and Qs'Rf: once per fit, square products
            dense += (p * p * f / 2 + 1.5 * p ** 3 + rw * p * (p + f)) / GEMM_RATE
        product = rows * (p + nm) + rc * kp + 1.5 * kp * kp + p * p + p * kp + rw * (2 * p + f + ke) + p * ke \
            + 12 * m * n * n + 4 * NEWTON_KRYLOV_BASIS * D
        return 2.0 * dense + 280 * CALL_FLOPS, 2.0 * shared + 160 * CALL_FLOPS, 2.0 * product + 40 * CALL_FLOPS

    def newton_step(self, S, R, P, K, Huu, alpha, F):
        """The Newton step ``d`` of the fixed point, ``(J - I) d = -F``, at a converged PI: ``(d, how)``.

        Matrix-free where the model of :meth:`_step_costs` lets a Krylov solve take at least
        :data:`KRYLOV_MIN_ITERATIONS` Jacobian-vector products (:meth:`tangent`) in a dense Jacobian's flops:
        GMRES to a residual of :data:`KRYLOV_RTOL` ``· ‖F‖``, given that many products, its step checked by one
        more. The step is taken when its true residual ``r`` is within :data:`KRYLOV_CHECK` ``· ‖F‖``, or its
        normwise backward error within :data:`KRYLOV_BACKWARD`: ``‖r‖ ≤ KRYLOV_BACKWARD · ν ‖d‖`` with ``ν ≤ ‖J - I‖``
        the largest ``‖(J - I) v‖ / ‖v‖`` seen, a generic ``v`` among them (one product more). That is the
        accuracy of any solve in floating point: rounding ``d`` alone moves its residual by ``eps ‖J - I‖ ‖d‖``,
        which far from a fixed point exceeds ``KRYLOV_CHECK ‖F‖`` (docs/design.md §3.1, *Speed*). Otherwise, or
        where GMRES has not converged within its products, the dense Jacobian (:meth:`jacobian`) and its LU.
        ``how``: ``{"solver": "krylov" | "dense", "products": …}``.
        """
        dense, setup, product = self._step_costs()
        budget = int((dense - setup) // product)
        products = 0
        if budget >= KRYLOV_MIN_ITERATIONS:
            jvp = self.tangent(S, R, P, K, Huu, alpha)[0]
            seen = [0.0, 0]  # the largest ‖(J - I) v‖ / ‖v‖ (a lower bound of ‖J - I‖), the products

            def matvec(x):
                y = jvp(x) - x
                seen[0] = max(seen[0], float(np.linalg.norm(y)) / max(float(np.linalg.norm(x)), np.finfo(float).tiny))
                seen[1] += 1
                return y

            try:
                d, _, ok = _gmres(matvec, -F, KRYLOV_RTOL, budget - 1)
            except np.linalg.LinAlgError:  # a singular Hessenberg factor
                ok = False
            if ok:  # GMRES's residual is a recurrence: the step's own, one product more, decides
                r, nF = float(np.linalg.norm(matvec(d) + F)), float(np.linalg.norm(F))
                if r > KRYLOV_CHECK * nF:
                    # the Krylov vectors see little of J's largest directions, a generic vector (as d's rounding) does
                    matvec(_generic(F.size))
                    ok = r <= KRYLOV_BACKWARD * seen[0] * float(np.linalg.norm(d))
            products = seen[1]
            if ok:
                return d, {"solver": "krylov", "products": products}
        J = self.jacobian(S, R, P, K, Huu, alpha)[0] - np.eye(F.size)
        try:
            d = np.linalg.solve(J, -F)
        except np.linalg.LinAlgError:
            d = np.linalg.lstsq(J, -F, rcond=None)[0]
        return d, {"solver": "dense", "products": products}


def _generic(size):
    """A fixed vector with no structure (a Weyl sequence ``frac(k φ) - ½``): what ``‖A v‖ / ‖v‖`` reads of ``‖A‖``
    on it is what a step's componentwise rounding sees."""
    return np.modf(np.arange(1, size + 1) * 0.6180339887498949)[0] - 0.5


def _pack(S, R, N=None):
    return np.concatenate([vech(S), vech(R)] + ([] if N is None else [np.ravel(N)]))


def _unpack(theta, n, m, cross=False):
    """``(S, R, N)`` from :func:`_pack`'s vector (``N`` None without a cross term)."""
    p, pm = vech_size(n), vech_size(m)
    return unvech(theta[:p], n), unvech(theta[p:p + pm], m), (theta[p + pm:].reshape(n, m) if cross else None)


def gain_scale(problem) -> float:
    """What a gain error is relative to: ``‖K̂‖``, floored at ``DATA_RTOL`` times the data's input per unit state
    (``‖U‖/‖X‖`` over every sample, probe included).

    A deadbeat expert has ``K̂ = 0`` (python-control's ``dlqr(0, 1, ...)``): relative to its norm a gain error
    of rounding size reads 1e292, and a fixed point that reproduces it exactly is called spurious. The floor
    is far below the gain of any expert that acts on its states, whose errors stay relative to ``‖K̂‖``.
    Streamed data hold no samples: there the expert input's size stands in (a streamed deadbeat expert keeps
    the bare ``‖K̂‖``).
    """
    Ke = np.asarray(problem.gain(), float)
    x2 = u2 = 0.0
    for t in () if problem.dataset is None else problem.dataset.trajectories:
        if hasattr(t, "X"):
            x2, u2 = x2 + float(np.sum(np.square(t.X))), u2 + float(np.sum(np.square(t.U)))
        else:  # streamed: the channels' sizes only, and of the expert input U - V (zero for a deadbeat expert)
            x2 += t.k * float(np.sum(np.square(t.channel_rms[0])))
            u2 += t.k * float(np.sum(np.square(t.channel_rms[1])))
    floor = DATA_RTOL * np.sqrt(u2 / x2) if x2 > 0 else 0.0
    return float(max(np.linalg.norm(Ke), floor, np.finfo(float).tiny))


def _gain_error(K, Ke, scale):
    """``‖K - K̂‖ / scale`` (:func:`gain_scale`)."""
    return float(np.linalg.norm(np.asarray(K, float) - Ke) / scale)


def _project(S, R, N=None):
    """S onto the PSD cone, R onto the PD cone (eigenvalues floored at 1e-8·max).

    With a cross weight ``N``: ``(S, R, N)``, the whole block ``[[S, N], [N', R]]`` onto the PSD cone
    (its ``R`` then floored as without ``N``).
    """
    floor = _cone_floor(R)
    if N is None:
        return eig_floor(S)[0], eig_floor(R, floor)[0]
    n = S.shape[0]
    W = eig_floor(sym(np.block([[S, N], [N.T, R]])))[0]
    return W[:n, :n], eig_floor(W[n:, n:], floor)[0], W[:n, n:].copy()


def _identifiability_cross(Rf, Ru, Ke, q, problem):
    """:func:`_identifiability` of a cost with a cross term: the one-shot system with ``vec N`` against the noise.

    With ``N`` free any stabilising gain is optimal for some cost (docs/design.md §3.7): the window equations
    alone leave ``undetermined_with_cross(n, m)`` directions and the scale, which only measured utility fixes.
    """
    from ..equations.identifiability import fixed_point_utility_perturbations, numerical_rank, undetermined_with_cross

    m, n = Ke.shape
    if q == 0:
        family = undetermined_with_cross(n, m)
        raise NotIdentifiableError(
            f"{NAME}: the cost is not identifiable: with the cross weight N free, any stabilising gain is optimal for "
            f"some cost, and no utility ξ is measured: the data leave a {family}-dimensional family and its scale; "
            "measure the stage cost ξ (an xi column) on exploratory samples, or use oneshot with cross='minimal'",
            dimension=family)
    M, _, scales, norms = fixed_point_utility_system(Rf, Ru, Ke, 1.0, True)
    gains = [Kp for kind, _, Kp in problem.perturbations() if kind == "noise"]
    dM = None if problem.keep_weak else fixed_point_utility_perturbations(problem.statistics(), Ke, gains, norms,
                                                                           1.0, True, cross=True)
    rank, sv, cond = numerical_rank(M, rtol=DATA_RTOL, scales=scales, perturbations=dM)
    needed = M.shape[1]
    if rank < needed:
        raise NotIdentifiableError(
            f"{NAME}: the cost is not identifiable: with the cross weight N free, the window equations and the {q} "
            f"utility samples determine {rank} of {needed} unknowns (P, S, R, N), leaving a "
            f"{needed - rank}-dimensional family of costs; measure ξ on more samples, preferably on exploratory "
            "trajectories",
            dimension=needed - rank)
    return {"name": "fixed-point + utility regressor (with N)", "rank": int(rank), "needed": int(needed),
            "condition": float(cond)}


def _identifiability(Rf, Ru, Ke, q, problem=None):
    """Rank of the fixed-point window equations stacked with the utility rows (docs/design.md §4).

    The iteration's limit satisfies the one-shot equations of docs/design.md §3.2 together with
    the utility rows; unless they determine ``(P, S, R)`` the limit is not unique. The rank
    is the shared one of :func:`ioc.identifiability.combined_rank`, so every model-free
    method and the diagnostics agree on what the data determine.
    """
    stats, gains = None, ()
    if problem is not None and not problem.keep_weak:  # decided against the data's noise, as in every method
        stats = problem.statistics()
        gains = [Kp for kind, _, Kp in problem.perturbations() if kind == "noise"]
    report = combined_rank(Rf, Ru if q else None, Ke, stats=stats, gains=gains)
    rank, needed = report.rank, report.needed
    if q == 0:
        # the family's dimension up to scale, as every method counts it (docs/design.md §4.2)
        family = max(needed - rank - 1, 0)
        raise NotIdentifiableError(
            f"{NAME}: the cost is not identifiable: no utility ξ is measured, and the window equations "
            f"alone determine only {rank} of {needed} unknowns (P, S, R), leaving a {family}-dimensional "
            "family of costs with the same expert gain, and its scale; measure the stage cost ξ (an xi column) on "
            "some samples", dimension=family)
    if rank < needed:
        raise NotIdentifiableError(
            f"{NAME}: the cost is not identifiable: the window equations and the {q} utility samples determine "
            f"{rank} of {needed} unknowns (P, S, R), leaving a {needed - rank}-dimensional family of costs; "
            "measure ξ on more samples, preferably on exploratory trajectories", dimension=needed - rank)
    return report.as_dict()


def _weighted_identifiability(problem, Rf, Ru, Ke, weight, cross=False):
    """Oneshot's check after its reweighting: at the residual-level ``weight`` (relative to plain stacking),
    the one-shot system must determine every direction against the data's noise, else
    :class:`~ioc.errors.NotIdentifiableError` (a noisy start on a direction the data leave open is noise)."""
    from ..core.linalg import solve_with_nullspace
    from ..equations.identifiability import DATA_RTOL, fixed_point_utility_perturbations

    _, _, _, (wn, un) = fixed_point_utility_system(Rf, Ru, Ke, 1.0, cross)
    unit = weight * un / wn  # the weight of the unit-scaled blocks
    M, b, scales, _ = fixed_point_utility_system(Rf, Ru, Ke, unit, cross)
    gains = [Kp for kind, _, Kp in problem.perturbations() if kind == "noise"]
    dM = None if problem.keep_weak else fixed_point_utility_perturbations(problem.statistics(), Ke, gains, (wn, un),
                                                                           unit, True, cross=cross)
    open_dirs = solve_with_nullspace(M, b, rtol=DATA_RTOL, col_scales=scales, perturbations=dM).dimension
    if open_dirs:
        raise NotIdentifiableError(
            f"{NAME}: the cost is not identifiable: after weighting the utility rows against the window equations, "
            f"the noise of the data leaves {open_dirs} of {M.shape[1]} directions undetermined; measure the utility "
            "on more (or better-excited) samples, or lower the noise", dimension=int(open_dirs))


#: Robust mode: the gain error of a fixed point must be within this multiple of the gain's noise
#: spread (the change of K̂ when the data are re-noised at their estimated level, ioc.statistics) ...
GAIN_TOL_FACTOR = 10.0
#: ... on noisy data (:func:`is_noisy`) this multiple, of the policy evaluation's noise as well: one re-noised
#: draw measures that spread, and the ratio of two such sizes is heavy-tailed (docs/design.md §3.1, *Noise*).
NOISY_TOL_FACTOR = 20.0
#: ... and never below this (noise-free data: the window quadrature moves the implied gain by ~1e-7) ...
GAIN_TOL_FLOOR = 1e-5
#: ... nor below this multiple of the change of the batch-LS start's PI gain when the windows are corrected by
#: their estimated quadrature error: a probe near the quadrature's resolution moves it by 2e-5 on noise-free
#: data, the same however long the record, while the noise spread shrinks with its length (issue 32).
QUAD_TOL_FACTOR = 3.0
#: Robust mode, noisy data: a batch least squares whose S or R has an eigenvalue below minus this fraction of
#: its largest is outside the cones; its projection is returned not converged when the residual tolerance is
#: at least 1 (the noise then verifies nothing).
NOISY_CONE_TOL = 1e-6
#: Robust mode: Newton iterations, and the shortest line-search step before Newton stalls.
NEWTON_ITERATIONS = 60
LINE_SEARCH_MIN = 1.0 / 64
#: Robust mode's Newton step, matrix-free (:meth:`_Episodes.newton_step`): GMRES stops at this residual relative to
#: ``‖F‖`` (the dense LU's backward error on these systems: the step, and so every iterate, as the dense solve's) ...
KRYLOV_RTOL = 1e-12
#: ... and its step is taken when its true residual ``‖(J - I) d + F‖`` is within this of ``‖F‖`` ...
KRYLOV_CHECK = 1e-9
#: ... or within this of ``‖J - I‖ ‖d‖`` (a normwise backward error, ``‖J - I‖`` bounded below by the products):
#: where ``‖J‖`` is 1e7-1e8 (far from a fixed point at n = 20-24) rounding ``d`` alone leaves 4e-9-2e-8 ``‖F‖``
#: (the dense LU's own residual 2e-10-2e-9), and GMRES's steps are at 2e-15-8e-15 by this measure
KRYLOV_BACKWARD = 1e-13
#: ... and is taken where the dense Jacobian's modelled flops buy at least this many Jacobian-vector products (a
#: step from a start near the fixed point took 4-8 at n = 6-16) ...
KRYLOV_MIN_ITERATIONS = 8
#: ... counting each NumPy or LAPACK call as this many flops (its fixed cost, a few microseconds), and the square
#: products of the dense path's constants at this many times the rate of the thin ones (5.4-5.5x at n = 16-24) ...
CALL_FLOPS = 2e4
#: The compressed policy evaluation and kept batch least squares (:class:`_Episodes`) are taken where the block
#: products they skip come to at least this many flops (n = 3, m = 1: 162; n = 4, m = 2: 1152).
COMPRESSED_MIN_FLOPS = 1e3
GEMM_RATE = 5.0
#: ... and each product's Arnoldi step at this many basis vectors.
NEWTON_KRYLOV_BASIS = 10
#: Robust mode: below this relative residual one that stops shrinking is the windows' floor, not a failure.
RESIDUAL_FLOOR = 1e-7
#: Robust mode: α to which Newton's fixed point is continued (its quadrature bias is proportional to α).
FINAL_ALPHA = 0.05
#: How the robust mode's first episode reports a policy iteration that reached no fixed point at the start.
START_PI_FAILED = "policy iteration at the start failed"
#: Robust mode with a cross term: why a start that one episode does not verify is not searched from.
CROSS_NO_NEWTON = ("with a cross term the robust mode's Newton search is not implemented (its analytic Jacobian of "
                   "the episode map is in (S, R) only)")


def gain_tolerance(problem, weight=1.0, cross=False, cones=False) -> float:
    """Relative gain-error tolerance of a fixed point, and its spread: ``max(1e-5, 10 · spread, 3 · quadrature)``
    (``NOISY_TOL_FACTOR = 20`` in place of 10 on noisy data, :func:`is_noisy`).

    ``spread`` is the larger of two changes one more noise realisation makes (the data re-noised
    at their estimated level, :mod:`ioc.statistics`; each the root mean square over the antithetic
    pair of draws): of the gain regression ``K̂`` (eq. 7), and of
    the policy-iteration gain of the batch-LS cost on the windows. The second is the PI's own
    sensitivity to noise in its regressors (an errors-in-variables regression, compensated for the
    noise's bias on noisy data, :func:`compensated_factor`), which a fixed point's gain error
    inherits; a gain error that many times larger than either is not explained by the noise.
    ``quadrature`` is the change of that PI gain when the windows are corrected by their estimated
    quadrature error (``Statistics.windows_corrected``): the fixed point inherits that bias too.
    ``cones``: the batch-LS start constrained to the cones where it lies outside (:func:`_batch_ls_start`).
    """

    st = problem.statistics()
    Ke = np.asarray(problem.gain(), float)
    spread = quadrature = 0.0
    try:
        # each change's root mean square over the antithetic pair of draws (one draw's size moves with the seed)
        scale = gain_scale(problem)
        pairs = [(st.gain_noise, st.windows_renoised)]
        if st.gain_antithetic is not None and st.windows_antithetic is not None:
            pairs.append((st.gain_antithetic, st.windows_antithetic))
        spread = float(np.sqrt(np.mean([_gain_error(gain_from_factor(g, problem.n, st.samples, "ls"), Ke, scale) ** 2
                                        for g, _ in pairs])))
        if st.utility_count:
            Ru = problem.reduced_cross_utility() if cross else st.utility.total
            S1, R1, *N1 = _batch_ls_start(st.windows.total, Ru, Ke, weight, cross=cross, cones=cones)
            Rf = pe_factor(problem)

            def implied(Rr):  # the PI gain of the start's cost on the windows Rr (with its N: an episode's PI)
                if not cross:
                    return implied_gain_from_data(Rr, Ke, S1, R1, st.discrete)
                pi = _Episodes(Rr, np.zeros((0, Ru.shape[1] - 1)), np.zeros(0), Ke, 1.0, 30, 1e-12, st.discrete)
                return pi.policy_iteration(S1, R1, Ke, N1[0])[1]

            K1 = implied(Rf)
            moves = []
            for _, Rr in pairs:
                # on noisy data both compensated for their noise (the re-noised rows carry twice the data's)
                if is_noisy(problem):
                    Rr = compensated_factor(Rr, st.windows_noise, np.sqrt(2.0))
                K2 = implied(Rr)
                if K1 is not None and K2 is not None:
                    moves.append(_gain_error(K2, K1, scale))
            if moves:
                spread = max(spread, float(np.sqrt(np.mean(np.square(moves)))))
            Rq = st.windows_corrected
            Kq = None if K1 is None or Rq is None or not Rq.size else implied(Rq)
            if Kq is not None:
                quadrature = float(_gain_error(Kq, K1, scale))
    except Exception:  # noqa: BLE001 - a degenerate re-noised factor: fall back to the floor
        pass
    factor = NOISY_TOL_FACTOR if is_noisy(problem) else GAIN_TOL_FACTOR
    return float(max(GAIN_TOL_FLOOR, factor * spread, QUAD_TOL_FACTOR * np.nan_to_num(quadrature))), float(spread)


#: Relative size of the windows' noise (``‖windows_noise‖ / ‖windows‖``) from which policy evaluation is
#: compensated for it; below, the noise's share of the window Gram is rounding, and the data are left as they are.
COMPENSATION_FLOOR = 1e-6


def compensated_factor(Rf, Rn, scale=1.0):
    """A factor ``Rc`` of the window Gram less its noise part: ``Rc'Rc = Rf'(I - W)₊ Rf``.

    ``W = T'T`` with ``T = scale · Rn Rf⁻¹`` is the noise Gram ``scale² Rn'Rn`` whitened by the data's Gram
    ``Rf'Rf``; ``(·)₊`` floors its eigenvalues at zero (directions the noise fills completely, such as the
    window equations' own null space, are left with none). Least squares on ``Rc`` solves the
    bias-compensated normal equations of an errors-in-variables regression (Fuller, *Measurement Error
    Models*): noisy states and inputs make every window moment a noisy regressor, and plain least squares on
    them shrinks the policy-evaluation kernel and gain towards zero. Returns ``Rf`` itself when ``Rf`` is
    singular or has fewer rows than columns.
    """
    if Rn is None or not Rn.size or not np.any(Rn) or Rf.shape[0] < Rf.shape[1]:
        return Rf
    with np.errstate(all="ignore"):
        T = scale * _solve_tri(Rf, Rn.T, trans="T").T  # Rn Rf⁻¹
    if not np.isfinite(T).all():
        return Rf
    _, s, Vt = np.linalg.svd(T, full_matrices=True)
    lam = np.zeros(Rf.shape[1])
    lam[:s.size] = s ** 2
    return (np.sqrt(np.clip(1.0 - lam, 0.0, None))[:, None] * Vt) @ Rf


def is_noisy(problem) -> bool:
    """Whether the windows' estimated noise reaches :data:`COMPENSATION_FLOOR` (relative Frobenius size)."""
    return problem.relative_noise()["windows"] >= COMPENSATION_FLOOR


def pe_factor(problem):
    """The window factor policy evaluation regresses on: noise-compensated (:func:`compensated_factor`) on
    noisy data (:func:`is_noisy`), else the data's own."""
    st = problem.statistics()
    return compensated_factor(st.windows.total, st.windows_noise) if is_noisy(problem) else st.windows.total


def _start_residual(Rf, Rpe, Ru, Ke, weight, alpha, inner, discrete, cross=False, cones=False):
    """The batch LS at ``K = K̂`` and its episode's fixed-point residual: ``(F, θ)``, ``F = θ' - θ`` (``cones``:
    both batch least squares constrained to the cones where theirs lie outside, as the fit's)."""
    S1, R1, *N1 = _batch_ls_start(Rf, Ru, Ke, weight, cross=cross, cones=cones)
    prob = _Episodes(Rf, Ru[:, :-1], -Ru[:, -1], Ke, weight, *inner, discrete, Rpe=Rpe, cross=cross)
    prob.cones = cones
    P, K, ok, H = prob.policy_iteration(S1, R1, Ke, *N1)
    theta = _pack(S1, R1, *N1)
    return prob.episode_map(P, K, alpha, H) - theta, theta


def _fresh_draws(problem) -> list:
    """``[(statistics, K̂)]`` with fresh noise of the estimated level: the draw and, where held, its negation.

    A tolerance scaled by one draw's effect moves with the seed (its size is chi-distributed with few
    degrees of freedom); the root mean square over the antithetic pair halves that spread's variance.
    """
    st = problem.statistics()
    _, ps, Kp = next(p for p in problem.perturbations() if p[0] == "noise")
    out = [(ps, Kp)]
    if st.windows_antithetic is not None:
        pa = st.perturbed("antithetic")
        out.append((pa, problem.with_statistics(pa).gain()))
    return out


def residual_tolerance(problem, prob, weight, alpha=AUTO_NEWTON_ALPHA):
    """Relative fixed-point residual within which the start is the fixed point: ``(tolerance, spread)``.

    ``max(GAIN_TOL_FLOOR, NOISY_TOL_FACTOR · spread)``, ``spread`` the change of the start's residual vector
    ``F = θ' - θ`` (relative to ``|θ|``) when the whole start is recomputed on the data re-noised at their
    estimated level (batch LS, policy evaluation compensated for twice the noise, ``K̂`` re-noised), its root
    mean square over the antithetic pair of draws (:func:`_fresh_draws`). On noisy
    data the start's residual is the policy evaluation's noise: its gain, regressed on the probed windows, is far
    less precise than ``K̂`` (about 10 % at 1 % noise on the F-16's 200 windows, against 0.2 %), and the kernel
    step turns that into a residual. Noise-free (below :data:`COMPENSATION_FLOOR`): ``GAIN_TOL_FLOOR``.
    """
    if not is_noisy(problem):
        return GAIN_TOL_FLOOR, 0.0
    st = problem.statistics()
    inner = (prob.inner_iterations, prob.inner_tol)
    try:
        cross = prob.cross
        F0, th0 = _start_residual(prob.Rf, prob.Rpe, prob.Ru, prob.Ke, weight, alpha, inner, prob.discrete, cross,
                                  prob.cones)
        changes = []
        for ps, Kp in _fresh_draws(problem):
            Rr = ps.windows.total
            Rur = problem.with_statistics(ps).reduced_cross_utility() if cross else ps.utility.total
            Fr, _ = _start_residual(Rr, compensated_factor(Rr, st.windows_noise, np.sqrt(2.0)), Rur, Kp,
                                    weight, alpha, inner, prob.discrete, cross, prob.cones)
            changes.append(float(np.linalg.norm(Fr - F0) / max(np.linalg.norm(th0), 1e-300)))
        spread = float(np.sqrt(np.mean(np.square(changes))))
    except (_Diverged, np.linalg.LinAlgError, StopIteration, ValueError):  # no measure of the noise: the floor
        return GAIN_TOL_FLOOR, float("nan")
    if not np.isfinite(spread):
        return GAIN_TOL_FLOOR, float("nan")
    return float(max(GAIN_TOL_FLOOR, NOISY_TOL_FACTOR * spread)), spread


def _stacked_system(Rf, Ru, Ke, weight=1.0, cross=False):
    """The one-shot system at ``K = K̂`` (:func:`ioc.equations.fixed_point_utility_system`) with the
    utility rows at ``weight`` relative to plain stacking (the episode's batch LS weighting)."""

    M, b, _, (wn, un) = fixed_point_utility_system(Rf, Ru, Ke, 1.0, cross)
    if weight != 1.0 and un:  # its blocks are unit-scaled: a plain-stacking weight w is w · un / wn there
        M, b, _, _ = fixed_point_utility_system(Rf, Ru, Ke, weight * un / wn, cross)
    return M, b, (wn, un)


def residual_weight(Rf, Ru, Ke, windows, samples, cross=False):
    """Robust mode's utility weight (relative to plain stacking): the two-step weighting of ``oneshot``.

    Solve the stacked system at ``K = K̂`` with unit-scaled blocks, then weight each block by the
    inverse of its RMS residual per original row (ratio capped at 1e6). At ``e = 0`` the episode
    map's fixed point is the least squares of exactly that system, so with this weight it is
    oneshot's answer: exact utility rows are not pulled by the window quadrature error, and noisy
    ones do not dominate accurate windows.
    """
    if not samples:
        return 1.0
    M, b, (wn, un) = _stacked_system(Rf, Ru, Ke, cross=cross)
    r = M @ np.linalg.lstsq(M, b, rcond=None)[0] - b
    pw = Rf.shape[0]
    sw = np.linalg.norm(r[:pw]) / np.sqrt(max(windows, 1))
    su = np.linalg.norm(r[pw:]) / np.sqrt(max(samples, 1))
    factor = float(np.clip(sw / su, 1e-6, 1e6)) if su > 0 else 1e6
    return factor * wn / un


def _cone_violation(*mats) -> float:
    """How far symmetric matrices lie outside the PSD cone: the most negative eigenvalue relative to the largest
    (0 inside), the worst of them."""
    eig = [np.linalg.eigvalsh(sym(A)) for A in mats]
    return float(max(max(-e.min(), 0.0) / max(np.abs(e).max(), np.finfo(float).tiny) for e in eig))


def _cone_floor(R) -> float:
    """The floor of ``R ≻ 0`` (:func:`_project`'s): 1e-8 of its largest eigenvalue's size."""
    return 1e-8 * max(float(np.abs(np.linalg.eigvalsh(sym(R))).max()), np.finfo(float).tiny)


def _cone_blocks(offset_S, offset_R, n, m, R):
    """:func:`ioc.methods.cone.cone_lstsq`'s blocks of ``S ⪰ 0``, ``R ⪰ floor·I`` (:func:`_cone_floor`)."""
    return [(offset_S, n, 0.0), (offset_R, m, _cone_floor(R))]


def _batch_ls_start(Rf, Ru, Ke, weight=1.0, violation=False, cross=False, cones=False):
    """A data-derived start: ``(S, R)`` of the batch LS at the fixed point ``K = K̂`` (eq. 19-21 with
    ``P`` unknown, i.e. the utility-consistent member of the family the windows allow; utility rows
    at ``weight`` relative to plain stacking), projected onto ``S ⪰ 0``, ``R ≻ 0``. ``violation``: also
    how far the least squares lies outside the cones (the most negative eigenvalue of ``S`` or ``R``
    relative to its largest, 0 inside) and, where the cone-constrained least squares replaced it, the least
    squares' own ``(S, R)`` (else None).
    ``cross`` (``Ru`` the factor of ``[Fx, Fu, 2 X⊗U, -ξ]``): ``(S, R, N)``, projected onto
    ``[[S, N], [N', R]] ⪰ 0``, the violation the block's.

    ``cones`` (noisy data, no cross term): where the least squares lies outside the cones by more than
    ``NOISY_CONE_TOL``, the least squares of the same system constrained to ``S ⪰ 0``, ``R ≻ 0``
    (:func:`ioc.methods.cone.cone_lstsq`; ``P`` free) instead of the projection: the paper's constrained
    batch LS at ``K = K̂``, the zero-gain-error fixed point of the episode map with its batch LS constrained
    alike (:attr:`_Episodes.cones`). A least squares inside the cones is its own constrained solution.
    """
    M, b, _ = _stacked_system(Rf, Ru, Ke, weight, cross)
    theta = np.linalg.lstsq(M, b, rcond=None)[0]
    m, n = Ke.shape
    p, pm = vech_size(n), vech_size(m)
    S, R = unvech(theta[p:2 * p], n), unvech(theta[2 * p:2 * p + pm], m)
    N = theta[theta.size - n * m:].reshape(n, m) if cross else None
    cost = (S, R) if N is None else (S, R, N)
    if not violation and not cones:
        return _project(*cost)
    out = _cone_violation(*((S, R) if N is None else (np.block([[S, N], [N.T, R]]), R)))
    free = None
    if cones and not cross and out > NOISY_CONE_TOL:
        theta_c, _ = cone_lstsq(M, b, _cone_blocks(p, 2 * p, n, m, R))
        if theta_c is not None:  # else (no optimum reported) the projection, as without cones
            free, cost = cost, (unvech(theta_c[p:2 * p], n), unvech(theta_c[2 * p:2 * p + pm], m))
    start = _project(*cost) if free is None else cost
    return (*start, out, free) if violation else start


class _Robust:
    """Globalised Newton on the fixed point of the episode map.

    ``F(θ) = g_α(θ) - θ`` with ``g_α`` one episode (PI at ``θ``, kernel step, batch LS). The step
    solves ``(J - I) d = -F`` with the analytic derivative (:meth:`_Episodes.newton_step`: matrix-free or by the
    dense Jacobian); a backtracking line search (Armijo) on ``Φ = (|F| / |θ|)²`` accepts it. Every trial point
    is one episode.
    """

    def __init__(self, prob, project, tol, tol_K, budget, hist, progress):
        self.prob, self.project, self.tol, self.tol_K = prob, project, tol, tol_K
        self.budget, self.hist, self.progress = budget, hist, progress
        self.episodes = 0
        self.counts = {"newton": 0, "rejected": 0, "krylov_steps": 0, "dense_steps": 0, "products": 0}
        self.n, self.m, self.p = prob.n, prob.m, prob.p

    def gain_err(self, K):
        return _gain_error(K, self.prob.Ke, self.prob.K_scale)

    def at(self, theta, K0):
        """PI at the cost ``θ`` from ``K0``: the state ``(S, R, P, K, H_uu)`` (with a cross term ``(…, N)``),
        or raise :class:`_Diverged`."""
        S, R, N = _unpack(theta, self.n, self.m, self.prob.cross)
        if self.project:
            S, R, *rest = _project(S, R, N)
            N = rest[0] if rest else None
        if not np.isfinite(R).all() or np.linalg.eigvalsh(R).min() <= 0:
            raise _Diverged("R is not positive definite")
        P, K, ok, H = self.prob.policy_iteration(S, R, K0, N)
        if not ok:
            raise _Diverged("policy iteration did not converge")
        # P ≻ 0 is not required of an iterate: on noisy windows the data's P can be indefinite; the gain certifies
        if not (np.isfinite(P).all() and np.isfinite(K).all()):
            raise _Diverged("non-finite values")
        return (S, R, P, K, H) if N is None else (S, R, P, K, H, N)

    @staticmethod
    def merit(F, theta):
        return float((np.linalg.norm(F) / max(np.linalg.norm(theta), 1e-300)) ** 2)

    def record(self, state, step, alpha, damping, kind, accepted):
        S, R, P, K = state[:4]
        for key, val in (("S", S), ("R", R), ("P", P), ("K", K), ("gain_error", self.gain_err(K)), ("step", step),
                         ("alpha", alpha), ("damping", damping), ("kind", kind), ("accepted", accepted)):
            self.hist[key].append(val)
        self.progress(len(self.hist["S"]), self.budget, f"{kind} {'accepted' if accepted else 'rejected'}")

    def certified(self, state, res):
        return ("converged" if self.gain_err(state[3]) <= self.tol_K else "spurious"), state, res

    def newton(self, theta, alpha, K0, accept=0.0, search=True):
        """Newton from ``θ``: ``(outcome, state, residual)``, outcome ``"converged"``, ``"spurious"`` (a fixed
        point whose PI gain is not ``K̂``) or the reason it stopped; ``θ`` itself is the fixed point when its
        relative residual is at most ``accept``. ``search=False``: the start is verified, not searched from."""
        prob = self.prob
        self.episodes += 1
        try:
            state = self.at(theta, K0)
        except _Diverged as exc:  # still an episode: a history entry of NaNs
            nan = np.full_like
            self.record((nan(prob.En[0], np.nan), nan(prob.Em[0], np.nan), nan(prob.En[0], np.nan),
                         nan(prob.Ke, np.nan)), np.nan, alpha, 1.0, "start", False)
            return f"{START_PI_FAILED} ({exc})", None, np.nan
        # one episode verifies the start; the Jacobian (in (S, R) only) is formed when a Newton step is taken
        theta = _pack(state[0], state[1], state[5]) if prob.cross else _pack(*state[:2])
        F = prob.episode_map(state[2], state[3], alpha, state[4]) - theta
        phi = self.merit(F, theta)
        res = np.linalg.norm(F) / np.linalg.norm(theta)
        self.record(state, np.nan, alpha, 1.0, "start", True)
        if res <= accept:
            return self.certified(state, res)
        if not search:
            return (f"the start's fixed-point residual {res:.1e} exceeds the {accept:.1e} the data's noise explains, "
                    f"with a gain error of {self.gain_err(state[3]):.2e} (tolerance {self.tol_K:.1e})"), state, res
        if prob.cross:
            return (f"{CROSS_NO_NEWTON}: the batch least squares at K = K̂ is not the episode map's fixed point on "
                    f"these data (relative residual {res:.1e} > {accept:.1e})"), state, res
        prev = np.inf
        for _ in range(NEWTON_ITERATIONS):
            if res <= self.tol or (res <= RESIDUAL_FLOOR and res >= 0.5 * prev):
                return self.certified(state, res)
            # only where a step is taken (not at an accepted start, nor at the last iterate): matrix-free where
            # that is cheaper, else the dense Jacobian
            d, how = prob.newton_step(*state, alpha, F)
            self.counts[f"{how['solver']}_steps"] += 1
            self.counts["products"] += how["products"]
            t = 1.0
            while t >= LINE_SEARCH_MIN:
                if self.episodes >= self.budget:
                    return f"episode budget exhausted (residual {res:.1e})", state, res
                self.episodes += 1
                try:
                    new = self.at(theta + t * d, state[3])
                    thn = _pack(*new[:2])
                    Fn = prob.episode_map(new[2], new[3], alpha, new[4]) - thn
                    phin = self.merit(Fn, thn)
                except (_Diverged, np.linalg.LinAlgError):
                    phin = np.inf
                if np.isfinite(phin) and phin <= (1.0 - 1e-4 * t) * phi:
                    self.counts["newton"] += 1
                    self.record(new, np.linalg.norm(thn - theta) / np.linalg.norm(thn), alpha, t, "newton", True)
                    prev, state, theta, F, phi = res, new, thn, Fn, phin
                    res = np.linalg.norm(F) / np.linalg.norm(theta)
                    break
                self.counts["rejected"] += 1
                self.record(state, np.nan, alpha, t, "newton", False)
                t *= 0.5
            else:
                if res <= RESIDUAL_FLOOR:  # no step shrinks the residual any more: the data's floor, as above
                    return self.certified(state, res)
                return f"stalled: no step decreases the residual (fixed-point residual {res:.1e})", state, res
        return f"no convergence in {NEWTON_ITERATIONS} Newton iterations (residual {res:.1e})", state, res


def _fit_robust(problem, prob, S0, R0, opts, tol_, warnings_, base_diag):
    """Robust mode (the default): the episode map's fixed point, started at oneshot's least squares.

    At zero gain error the fixed point of the episode map is the least squares of the one-shot system at
    ``K = K̂`` (:func:`_batch_ls_start`; docs/design.md §3.1). Its first episode verifies it: when the gain of
    PI at that cost is within the gain tolerance (:func:`gain_tolerance`) and the relative fixed-point residual
    within ``GAIN_TOL_FLOOR`` (on noisy data within :func:`residual_tolerance`), it is returned. Otherwise Newton
    (:meth:`_Robust.newton`; not on noisy data) solves for the fixed point at α = 0.5, which must reproduce ``K̂``
    within that tolerance, and continues it to ``FINAL_ALPHA``. Raises :class:`~ioc.errors.SolverError` (exit 4)
    when no fixed point reproduces ``K̂``.
    """
    weight = float(opts["utility_weight"])
    # noisy data whose least squares lies outside the cones: the least squares constrained to them, and so the
    # batch LS of its verifying episode and of the tolerances' draws; inside, the constraints are inactive at
    # the answer and nothing changes. Noise-free data keep the projection and Newton's search
    outside, free, start = 0.0, None, None
    try:
        *start, outside, free = _batch_ls_start(prob.Rf, prob.Ru, prob.Ke, weight, violation=True,
                                                cross=prob.cross, cones=is_noisy(problem) and not prob.cross)
    except np.linalg.LinAlgError:
        pass
    prob.cones = free is not None
    tol_K, spread = gain_tolerance(problem, weight, prob.cross, prob.cones)
    res_tol, res_spread = residual_tolerance(problem, prob, weight)
    hist = {k: [] for k in ("S", "R", "P", "K", "gain_error", "step", "alpha", "damping", "kind", "accepted")}
    budget = int(opts["episodes"])
    rb = _Robust(prob, bool(opts["project"]), tol_, tol_K, budget, hist, problem.progress)
    st = problem.statistics()
    alpha = AUTO_NEWTON_ALPHA
    t_loop = time.perf_counter()
    if start is None:
        outcome, found, res = "the batch least squares at K = K̂ failed", None, np.nan
    else:
        # a fixed point to the quadrature's resolution, or on noisy data to what their noise explains; there a
        # search from it would trade the policy evaluation's noise for a cost away from the data's least squares
        outcome, found, res = rb.newton(_pack(*start), alpha, prob.Ke, accept=res_tol, search=not is_noisy(problem))
        if found is None and is_noisy(problem) and not prob.cross and outcome.startswith(START_PI_FAILED):
            # noisy windows can leave the data's policy iteration without a fixed point at a good cost: its
            # policy evaluation is an errors-in-variables regression (two-mass plant, 1 % proportional noise:
            # a first step 47 % away from K̂ at a cost 1 % from the truth, then a cycle). The start is then
            # judged as an unverified start is, by its certificate; its gain and kernel are those of the cost
            # on the system the data identify, as the certificate's implied gain (design §3.1)
            found = _identified_state(problem, *start[:2])
    verified = outcome == "converged" and rb.episodes == 1
    # noisy data: a projected least squares is only as good as its verification, which is void when the
    # noise lets the residual exceed the cost itself; the constrained least squares is a solve of its own
    # (a convex program to its optimum), as the least squares inside the cones is
    constrained = free is not None and found is not None  # noisy data: no search, the answer is that start
    unverified_projection = verified and is_noisy(problem) and outside > NOISY_CONE_TOL and res_tol >= 1.0 \
        and not constrained
    if constrained:
        warnings_.append(warning_text(
            f"{NAME}: the batch least squares at K = K̂ lies outside the cones S ⪰ 0, R ≻ 0 (an eigenvalue of "
            f"-{outside:.2g} relative to the largest); returned the least squares constrained to them, on their "
            "boundary (its precision, at least its move from the least squares, and its certificate say how well "
            "the data determine it)", PrecisionWarning))
    if unverified_projection:
        warnings_.append(warning_text(
            f"{NAME}: the batch least squares at K = K̂ lies outside the cones "
            f"{'[[S, N], [Nᵀ, R]] ⪰ 0' if prob.cross else 'S ⪰ 0'}, R ≻ 0 (an eigenvalue of "
            f"-{outside:.2g} relative to the largest), and the data's noise moves its fixed-point residual by "
            f"{res_spread:.2g} of the cost, so no policy evaluation verifies its projection; returned the "
            "projection, not converged (oneshot solves the constrained problem instead)", ConvergenceWarning))
    E = rb.gain_err(found[3]) if found is not None else None
    if outcome == "spurious":
        outcome = f"a spurious fixed point (gain error {E:.2e} > tolerance {tol_K:.1e})"
    newton = {"outcome": outcome, "residual": float(res), "gain_error": E, "episodes": rb.episodes}
    # a spent budget is no failure of the data: the last iterate, not converged (docs/design.md §5)
    spent = outcome.startswith("episode budget exhausted") and found is not None
    if spent:
        warnings_.append(warning_text(
            f"{NAME}: the episode budget ({budget}) ran out before Newton reached the fixed point (relative "
            f"fixed-point residual {res:.1e}); returned the last iterate, not converged; pass a larger episodes=",
            ConvergenceWarning))
    # noisy data: the start is the answer (no search from it); a residual or gain error beyond one draw's
    # allowance is the certificate's to judge, whose tolerances come from the groups and an antithetic pair
    # (a one-draw refusal moved with the seed on 4 of 24 noisy F-16 datasets); an unverified start whose
    # certificate fails is refused then (:func:`_refuse_uncertified`)
    unverified = not outcome == "converged" and not spent and found is not None and is_noisy(problem) \
        and rb.episodes == 1
    if unverified:
        newton["unverified_start"] = outcome
    if outcome.startswith(CROSS_NO_NEWTON):
        raise SolverError(f"{NAME}: {outcome}; the paper's fixed-step iteration takes the cross term (alpha=0.5), "
                          "as do oneshot and utility-ls (model-free) and sdp (model-based) with cross=True",
                          status="not-converged")
    if not outcome == "converged" and not spent and not unverified:
        rel = st.noise.relative(problem.dataset)
        noisy = rel["x"] > 1e-4 or rel["u"] > 1e-4  # above 0.01 %: noise, not quadrature, limits the windows
        cond = base_diag.get("persistent_excitation", {}).get("condition")
        excitation = f"the probing excites the policy-iteration regressor only to a condition number of {cond:.1e}" \
            if cond else "the probing is weak"
        if noisy:
            hint = (f"the data are too noisy for the model-free policy iteration (estimated noise "
                    f"{100 * rel['x']:.2g} % on the states, {100 * rel['u']:.2g} % on the inputs; {excitation}): its "
                    "gain is regressed on the probed windows, and at the data's least squares it misses the expert "
                    "gain by more than their noise explains (coloured or misestimated noise, or an expert that is not "
                    "optimal); record longer or more strongly excited trajectories, lower the noise, or use the "
                    "oneshot method, which takes the expert gain from the gain regression")
        else:
            hint = (f"the data determine the policy iteration too weakly ({excitation}; estimated noise "
                    f"{100 * rel['x']:.2g} % on the states): record longer or more strongly excited trajectories, "
                    "or use the oneshot method")
        raise SolverError(f"{NAME}: Newton from the batch least squares at K = K̂ reached no fixed point that "
                          f"reproduces the expert gain ({outcome}; {rb.episodes} episodes): " + hint,
                          status="not-converged")
    if not verified and not spent and not unverified:
        # Newton moved the start: its fixed point's bias is ∝ α, so it is continued to a small α
        out, state, res_a = rb.newton(_pack(*found[:2]), FINAL_ALPHA, found[3])
        if out == "converged":
            found, alpha, res = state, FINAL_ALPHA, res_a
    loop_seconds = time.perf_counter() - t_loop
    S_, R_, P_, K_ = found[:4]
    N_ = found[5] if prob.cross else None
    history = {k: np.array(v) for k, v in hist.items()}
    steps = history["step"][np.isfinite(history["step"])]
    # the Newton steps (the continuation's included) solved matrix-free and by the dense Jacobian, and GMRES's
    # Jacobian-vector products
    newton["steps"] = {k: rb.counts[k] for k in ("krylov_steps", "dense_steps", "products")}
    diagnostics = dict(base_diag)
    diagnostics.update({
        "mode": "robust", "alpha": "auto", "episodes": rb.episodes, "episodes_run": rb.episodes,
        "stop_reason": "budget" if spent else "tolerance",
        "final_step": float(steps[-1]) if steps.size else float("nan"),
        # the certificate takes this as the solve's accuracy: an unverified start's residual is a misfit, not
        # an accuracy, and is allowed no more than a verified start's (the noise's tolerance)
        "fixed_point_residual": float(min(res, res_tol) if np.isfinite(res) else res_tol) if unverified else float(res),
        "fixed_point_alpha": alpha, "newton": newton, "verified_start": verified,
        "tol": tol_, "gain_error": rb.gain_err(K_),
        "gain_tolerance": tol_K, "gain_noise_spread": spread, "residual_tolerance": res_tol,
        "residual_noise_spread": res_spread, "noise_compensated": is_noisy(problem),
        "start_outside_cones": outside, "start_constrained": constrained,
        # a constrained answer is no more precise than its move from the least squares (the certificate reads it)
        "free_cost": free if constrained else None,
        "converged": not (unverified_projection or spent),
        "newton_episodes": rb.counts["newton"], "plain_episodes": 0,
        "rejected_episodes": rb.counts["rejected"], "policy_iteration_solves": prob.pi_solves,
        "S0": S0, "R0": R0, "min_eig_S": float(np.linalg.eigvalsh(S_).min()),
        "min_eig_R": float(np.linalg.eigvalsh(R_).min()),
        "seconds_per_episode": loop_seconds / max(rb.episodes, 1),
    })
    return S_, R_, P_, K_, history, diagnostics, warnings_, N_


def _identified_state(problem, S, R):
    """``(S, R, P, K, H_uu)`` of a cost on the system the data identify (LQR), or None where it has none."""
    system = identified_system(problem.statistics())
    if system is None:
        return None
    try:
        K, P = lqr(system, S, R)
    except (IOCError, np.linalg.LinAlgError, ValueError):
        return None
    Huu = R + system.B.T @ P @ system.B if problem.dt is not None else None
    return S, R, P, K, Huu


def _refuse_uncertified(result) -> str | None:
    """Robust mode: a fixed point whose certificate fails is no answer (the paper's fixed α returns it flagged).

    The certificate is the robust mode's test of success (docs/design.md §3.1): its gain figure is
    the PI gain's, but its other checks (the implied LQR gain, the utility residual, the system and
    linear-policy checks) can still fail at a fixed point that passed it. On noisy data a verified start
    (the batch least squares at ``K = K̂``, a fixed point within what the noise explains) is returned
    flagged instead (``success`` false), as oneshot returns the same cost.
    """
    d = result.diagnostics
    if d.get("mode") != "robust" or d.get("stop_reason") == "budget":  # a spent budget returns its iterate, flagged
        return None
    if d.get("invalid_cost"):  # reported as the other methods report it: the projection, flagged
        return None
    if d.get("noise_compensated") and d.get("verified_start"):
        # noisy data, a fixed point within their noise: the data's least squares, flagged as oneshot returns it
        return None
    failed = "; ".join(result.certificate.failures())
    unverified = (d.get("newton") or {}).get("unverified_start")
    if unverified:
        return (f"{NAME}: the batch least squares at K = K̂ is no fixed point within the data's noise ({unverified}) "
                f"and fails its certificate ({failed}), so it is not returned; the oneshot method returns the same "
                "cost, flagged")
    return (f"{NAME}: the fixed point reached by Newton from the batch least squares at K = K̂ fails its "
            f"certificate ({failed}), so it is not returned ({d.get('episodes')} episodes)")


def _lqr_gain(system, S_, R_, P_, K_, Ke, diagnostics, warnings, scale, N_=None):
    """The result's ``(P, K)``: with a model, the Riccati solution and LQR gain of the recovered cost.

    As oneshot's: the gain the cost implies, which is what the certificate tests and the truth
    holds. The policy iteration's own last ``P``, ``K`` (regressed on the probed windows, biased
    by their noise, so further from the truth: docs/design.md §8) stay in
    ``diagnostics["P_iterate"]``, ``["K_iterate"]``.
    ``diagnostics["lqr_gain_error"]`` is the LQR gain against ``K̂``. Without a model, or when
    the re-solve fails (an indefinite recovered ``S``: reported), the iterate is the result's.
    """
    if system is None:
        diagnostics["K_source"] = "the last policy-iteration gain (no system)"
        return P_, K_
    try:
        K_lqr, P_lqr = lqr(system, S_, R_, N=N_)
    except Exception as exc:  # an indefinite recovered S: report, do not fail the fit
        diagnostics["lqr_gain_error"] = None
        diagnostics["K_source"] = "the last policy-iteration gain (the LQR re-solve failed)"
        warnings.append(f"{NAME}: LQR re-solve of the recovered cost failed ({exc})")
        return P_, K_
    diagnostics["lqr_gain_error"] = _gain_error(K_lqr, Ke, scale)
    diagnostics["P_iterate"], diagnostics["K_iterate"] = P_, K_
    diagnostics["K_source"] = "lqr on the recovered cost (system known; the policy iteration's is K_iterate)"
    return P_lqr, K_lqr


def _valid_cost(problem, prob, S_, R_, P_, K_, diagnostics, warnings, N_=None):
    """The answer inside the model (``S ⪰ 0``, ``R ≻ 0``), as every method checks it.

    The fixed point solves the data's equations without cones: on noise-free data whose expert no valid
    cost explains (an indefinite ``S`` gives a stabilising gain too) it lies outside them. Eigenvalues
    below zero by no more than the data's noise and quadrature error explain are a singular ``S``; a
    larger violation is reported as the other methods report it, and the projection onto the cones is
    returned, for its certificate to judge. Returns ``(S, R, P, K, N)``; with a cross weight ``N`` the cone
    is the whole block's, ``[[S, N], [N', R]] ⪰ 0`` (its smallest eigenvalue ratio reported as ``S``'s).
    """
    rel = problem.relative_noise()
    rtol = max(DATA_RTOL, KAPPA * (rel["windows"] + rel["quadrature"] + rel["utility"]))
    block = S_ if N_ is None else np.block([[S_, N_], [N_.T, R_]])
    _, _, _, ok, eig = cones_ok(None, block, R_, rtol)
    if ok:
        return S_, R_, P_, K_, N_
    diagnostics["invalid_cost"] = {k: v for k, v in eig.items() if v is not None}
    if N_ is None:
        S_, R_ = _project(S_, R_)
    else:
        S_, R_, N_ = _project(S_, R_, N_)
    P_, K_, _, _ = prob.policy_iteration(S_, R_, K_, N_)
    cone = "S ⪰ 0, R ≻ 0" if N_ is None else "[[S, N], [N', R]] ⪰ 0, R ≻ 0"
    warnings.append(warning_text(
        f"{NAME}: {invalid_cost_note('the fixed point of the data', eig)}: K̂ is not optimal for any cost; "
        f"returned its projection onto {cone} (oneshot solves the constrained problem instead)",
        CertificateWarning))
    return S_, R_, P_, K_, N_


def _solve(problem) -> IOCResult:
    """Recover ``(S, R)`` with the paper's hippocampal learning algorithm (docs/design.md §3.1).

    The options are those of :data:`METHOD` (see ``OPTIONS`` below). The result holds ``S, R`` of
    the last (or best, see ``drift_patience``) episode, ``P, K`` from policy iteration at that
    cost; ``history`` holds ``K, P, S, R`` (one entry per episode, the last equal to the result),
    ``gain_error``, ``step``, ``alpha``, ``damping`` (fraction of the step taken), ``kind``
    ("start", "newton" or "plain") and ``accepted`` per episode, and (fixed α) the episode-0 state ``S0, R0, P0, K0``
    (the initial cost and PI at it). ``diagnostics`` counts ``newton_episodes``,
    ``plain_episodes`` and ``rejected_episodes``.

    Raises :class:`~ioc.errors.NotPersistentlyExcitingError` when the policy-iteration regressor
    is rank deficient (no probing signal), :class:`~ioc.errors.NotIdentifiableError` with too few
    (or uninformative) utility samples, :class:`~ioc.errors.DivergenceError` when ``P_i`` is not
    positive definite, values are non-finite or the gain error grows without bound.
    """
    dataset, system = problem.dataset, problem.system
    opts = {k: (DEFAULTS[k] if v is None and k in DEFAULTS else v) for k, v in problem.options.items()}
    alpha = opts["alpha"]
    project, divergence_factor, drift_patience = opts["project"], opts["divergence_factor"], opts["drift_patience"]
    n, m = dataset.n, dataset.m
    S = matrix_option(np.eye(n) if opts["S0"] is None else opts["S0"], "S0", n)
    R = matrix_option(0.8 * np.eye(m) if opts["R0"] is None else opts["R0"], "R0", m)
    S, R = sym(S), sym(R)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise InputError("R0 must be positive definite")
    budget = int(opts["episodes"])
    tol_ = float(opts["tol"])
    cross = opts.get("cross") or False
    if cross == "minimal":
        raise InputError(f"{NAME}: cross='minimal' picks a member of a family the data leave open, and the iteration "
                         "needs the measured utility to fix every direction of (S, R, N); pass cross=True, or use "
                         "oneshot or sdp with cross='minimal'")
    cross = bool(cross)

    # ---- computed once: moments, reductions, K̂_e, data checks -------------------------------
    Rf = problem.reduced_moments()
    Ke = np.asarray(problem.gain(), float)
    ke_source = "given" if opts["gain"] is not None else opts["gain_estimator"]
    pe = check_persistent_excitation(problem.statistics().has_probe, Rf, Ke, NAME,
                                     noise=problem.relative_noise()["windows"])
    st = problem.statistics()
    q = st.utility_count
    Ru = st.utility.total
    if cross:  # the utility of x'Sx + 2x'Nu + u'Ru: the factor of [Fx, Fu, 2 X⊗U, -ξ]
        Ru = problem.reduced_cross_utility() if q else None
        if q and Ru is None:
            raise InputError(f"{NAME}: cross=True needs the utility rows' cross features x⊗u, which these "
                             "statistics do not hold")
        ident = _identifiability_cross(Rf, Ru, Ke, q, problem)
    else:
        ident = _identifiability(Rf, Ru, Ke, q, problem)
    U, u = Ru[:, :-1], -Ru[:, -1]
    discrete = problem.dt is not None
    Rpe = pe_factor(problem)
    weight = opts["utility_weight"]
    if weight is None:
        # The paper's regime (utility only on unprobed samples): there the utility rows alone leave S, R open and
        # the fixed-point equations carry the rest; oneshot's residual-level weight keeps the answer where its
        # solve is. So it does on noisy data, where noisy utility rows must not dominate the windows, nor the
        # reverse. Elsewhere the utility rows determine S, R and the paper's plain stacking is kept.
        # With a cross term (no part of the paper) the robust mode takes that weight everywhere: with the n·m
        # more unknowns the window quadrature pulled the plain stacking's answer to 1.5e-8 on the noise-free
        # F-16 (against 1e-12 at oneshot's weight, docs/design.md §3.7).
        weight = "auto" if alpha == "auto" and (st.exploratory_utility == 0 or is_noisy(problem) or cross) else 1.0
    if weight == "auto":
        weight = residual_weight(Rf, Ru, Ke, st.windows.count, q, cross)
        if is_noisy(problem):
            _weighted_identifiability(problem, Rf, Ru, Ke, weight, cross)
    weight = float(weight)
    opts["utility_weight"] = weight
    prob = _Episodes(Rf, U, u, Ke, weight, int(opts["inner_iterations"]), float(opts["inner_tol"]), discrete,
                     Rpe=Rpe, cross=cross)
    prob.K_scale = gain_scale(problem)
    prob.Ru = Ru
    base = {"persistent_excitation": pe.as_dict(), "identifiability": ident, "utility_samples": q,
            "utility_weight": weight, "window": problem.window,
            "gain_estimator": ke_source, "K_hat": Ke, "projected": bool(project)}
    if alpha == "auto":  # robust mode (the default)
        warnings = [w for w in (pe.warning(NAME),) if w]
        S_, R_, P_, K_, history, diagnostics, warnings, N_ = _fit_robust(problem, prob, S, R, opts, tol_, warnings,
                                                                         base)
        S_, R_, P_, K_, N_ = _valid_cost(problem, prob, S_, R_, P_, K_, diagnostics, warnings, N_)
        P_, K_ = _lqr_gain(system, S_, R_, P_, K_, Ke, diagnostics, warnings, prob.K_scale, N_)
        converged = diagnostics.pop("converged")
        free = diagnostics.pop("free_cost")
        diagnostics["cross"] = cross
        return IOCResult(NAME, S_, R_, P_, K_, converged=converged, iterations=diagnostics["episodes"],
                         warnings=warnings, diagnostics=diagnostics, history=history, N=N_,
                         extras={} if free is None else {"free_cost": free})
    a = float(alpha)  # the paper's fixed step (eq. 15)

    def gain_err(K):
        return _gain_error(K, Ke, prob.K_scale)

    def validate(S_, R_, P_, K_):
        """Reason the iterate is invalid, or None."""
        for name, M in (("S", S_), ("R", R_), ("P", P_), ("K", K_)):
            if not np.isfinite(M).all():
                return f"non-finite values in {name}"
        eP = np.linalg.eigvalsh(P_).min()
        if eP <= 0:
            return f"the kernel P is not positive definite (smallest eigenvalue {eP:.3g})"
        return None

    def check_R(R_):
        if not np.isfinite(R_).all():
            return "non-finite values in R"
        eR = np.linalg.eigvalsh(R_).min()
        if eR <= 0:
            return f"R is not positive definite (smallest eigenvalue {eR:.3g})"
        return None

    def at_cost(S_, R_, K0, N_=None):
        """PI at a cost (with a cross weight ``N_``), or raise _Diverged: the state ``(S, R, P, K, H, N)``."""
        if project:
            S_, R_, *rest = _project(S_, R_, N_)
            N_ = rest[0] if rest else None
        why = check_R(R_)
        if why:
            raise _Diverged(why)
        P_, K_, pi_ok, H_ = prob.policy_iteration(S_, R_, K0, N_)
        if not pi_ok:
            prob.inner_capped += 1
        why = validate(S_, R_, P_, K_)
        if why:
            raise _Diverged(why)
        return S_, R_, P_, K_, H_, N_

    def plain_episode(state, step_alpha):
        S_, R_, P_, K_, H_, _ = state
        Pc, Kc = prob.gradient_kernel(P_, K_, step_alpha, H_)  # unchanged with a cross term (design §3.7)
        if not (np.isfinite(Pc).all() and np.isfinite(Kc).all()):
            raise _Diverged("the gradient step produced non-finite values")
        Sn, Rn, *Nn = prob.extract(Pc, Kc)
        if not (np.isfinite(Sn).all() and np.isfinite(Rn).all() and all(np.isfinite(x).all() for x in Nn)):
            raise _Diverged("the constrained least squares produced non-finite values")
        return at_cost(Sn, Rn, K_, *Nn)

    # ---- episode 0: PI at the initial cost from K̂_e (with a cross term from N = 0) --------------
    try:
        state = at_cost(S, R, Ke, np.zeros((n, m)) if cross else None)
    except _Diverged as exc:
        raise DivergenceError(
            f"{NAME}: policy iteration at the initial cost (S0, R0) failed: {exc}; choose another S0/R0",
            episode=0) from None
    initial = state
    E0 = gain_err(state[3])
    E_limit = divergence_factor * max(E0, 1e-12)

    hist = {k: [] for k in ("S", "R", "P", "K", "gain_error", "step", "alpha", "damping", "kind", "accepted")
            + (("N",) if cross else ())}
    best = {"step": np.inf, "episode": 0}
    converged = False
    stop_reason = "budget"
    t_loop = time.perf_counter()

    def diverge(i, why):
        raise DivergenceError(f"{NAME} diverged at episode {i}: {why}; try a smaller alpha (got {a:g}) or "
                              "alpha='auto'", episode=i)

    for i in range(1, budget + 1):
        S_prev, R_prev, N_prev = state[0], state[1], state[5]
        try:
            state = plain_episode(state, a)
        except _Diverged as exc:
            diverge(i, str(exc))
        E = gain_err(state[3])
        if E > E_limit:
            diverge(i, f"the gain error grew from {E0:.3g} to {E:.3g}")
        S_, R_, P_, K_ = state[:4]
        N_ = state[5]
        moved, size = np.linalg.norm(S_ - S_prev) + np.linalg.norm(R_ - R_prev), np.linalg.norm(S_) + np.linalg.norm(R_)
        if N_ is not None:
            moved, size = moved + np.linalg.norm(N_ - N_prev), size + np.linalg.norm(N_)
        step = moved / max(size, np.finfo(float).tiny)
        for key, val in (("S", S_), ("R", R_), ("P", P_), ("K", K_), ("gain_error", E),
                         ("step", step), ("alpha", a), ("damping", 1.0), ("kind", "plain"), ("accepted", True)):
            hist[key].append(val)
        if N_ is not None:
            hist["N"].append(N_)
        problem.progress(i, budget, f"step {step:.1e}")
        if step < best["step"]:
            best = {"step": step, "episode": i}
        if step < tol_:
            converged = True
            stop_reason = "tolerance"
            break
        recent = hist["step"][-drift_patience:]
        if (best["step"] < max(np.sqrt(tol_), 1e-8) and i - best["episode"] >= drift_patience
                and min(recent) > 10 * max(best["step"], DRIFT_NOISE)):
            stop_reason = "drift"
            break

    loop_seconds = time.perf_counter() - t_loop
    data_error = sum(problem.relative_noise()[k] for k in ("windows", "quadrature"))
    warnings = [w for w in (pe.warning(NAME, data_error=data_error),) if w]
    n_run = len(hist["S"])
    keep = best["episode"] if stop_reason == "drift" else n_run
    history = {k: np.array(v[:keep]) for k, v in hist.items()}
    last_step = float(history["step"][-1]) if keep else float("nan")
    if stop_reason == "drift":
        warnings.append(warning_text(
            f"{NAME}: the iteration reached its accuracy floor (relative step {best['step']:.2e} at episode "
            f"{keep}) and then drifted for {n_run - keep} episodes; stopped and returned episode {keep}, "
            f"not a converged result (tolerance {tol_:.0e}); try a smaller alpha or alpha='auto'",
            ConvergenceWarning))
    elif stop_reason == "budget":
        warnings.append(warning_text(
            f"{NAME}: episode budget of {budget} reached before convergence (relative step "
            f"{last_step:.2e} > tol {tol_:.0e}); the result is the last iterate; pass a larger episodes= or "
            "alpha='auto'",
            ConvergenceWarning))
    if prob.inner_capped:
        warnings.append(f"{NAME}: policy iteration hit its cap of {prob.inner_iterations} iterations in "
                        f"{prob.inner_capped} solve(s)")
    history.update({"S0": initial[0], "R0": initial[1], "P0": initial[2], "K0": initial[3]})
    S_, R_, P_, K_ = (history[k][-1] for k in ("S", "R", "P", "K"))
    N_ = history["N"][-1] if cross else None
    diagnostics = {
        "episodes": keep,
        "episodes_run": n_run,
        "stop_reason": stop_reason,
        "final_step": last_step,
        "tol": tol_,
        "gain_error": float(history["gain_error"][-1]),
        "initial_gain_error": E0,
        "mode": "paper",
        "alpha": a,
        "newton_episodes": 0,
        "plain_episodes": keep,
        "rejected_episodes": 0,
        "policy_iteration_solves": prob.pi_solves,
        "persistent_excitation": pe.as_dict(),
        "identifiability": ident,
        "utility_samples": q,
        "utility_weight": float(opts["utility_weight"]),
        "window": problem.window,
        "gain_estimator": ke_source,
        "K_hat": Ke,
        "S0": S, "R0": R,
        "projected": bool(project),
        "min_eig_S": float(np.linalg.eigvalsh(S_).min()),
        "min_eig_R": float(np.linalg.eigvalsh(R_).min()),
        "cross": cross,
    }
    S_, R_, P_, K_, N_ = _valid_cost(problem, prob, S_, R_, P_, K_, diagnostics, warnings, N_)
    P_, K_ = _lqr_gain(system, S_, R_, P_, K_, Ke, diagnostics, warnings, prob.K_scale, N_)
    diagnostics["seconds_per_episode"] = loop_seconds / max(n_run, 1)
    return IOCResult(NAME, S_, R_, P_, K_, converged=converged, iterations=keep, warnings=warnings,
                     diagnostics=diagnostics, history=history, N=N_)


OPTIONS = (
    opt.S0.default_to(None), opt.R0,
    opt.Option("alpha", DEFAULTS["alpha"], "auto (default): robust mode, Newton on the episode map's fixed point "
               "from oneshot's least squares, certified by the gain error; a number: the paper's fixed-step "
               "iteration (eq. 15; 0.5 is the published one, from S0, R0)", opt.number_or("auto"), metavar="A|auto"),
    opt.Option("episodes", DEFAULTS["episodes"], "episode budget (hitting it gives converged: false)", opt.integer(1),
               metavar="N"),
    opt.TOL.default_to(DEFAULTS["tol"]),
    opt.Option("inner_iterations", DEFAULTS["inner_iterations"], "policy-iteration cap per episode", opt.integer(1),
               metavar="N"),
    opt.Option("inner_tol", DEFAULTS["inner_tol"], "policy iteration stops when ||K+ - K|| <= inner_tol max(1, ||K+||)",
               opt.number(0.0), metavar="TOL"),
    replace(opt.UTILITY_WEIGHT, default=None, help="factor on the utility rows relative to plain stacking with "
            "the window rows (default 1, the paper's batch LS); auto (the robust mode's default when no probed "
            "sample has a utility, or the data are noisy): each block weighted by its residual level, as oneshot"),
    opt.GAIN_ESTIMATOR, opt.GAIN, opt.WINDOW, opt.CROSS,
    opt.Option("project", False, "project S onto S ⪰ 0 and R onto R ≻ 0 every episode", opt.boolean),
    opt.Option("divergence_factor", DEFAULTS["divergence_factor"], "declare divergence when the gain error exceeds "
               "this multiple of its initial value", opt.number(1.0, strict=True), metavar="F"),
    opt.Option("drift_patience", DEFAULTS["drift_patience"], "episodes of drift off the accuracy floor before "
               "stopping (docs/design.md §4)", opt.integer(1), metavar="N"),
)

METHOD = Method(NAME, "the paper's off-policy PI + kernel gradient step + constrained batch LS", model_based=False,
                needs_probe=True, options=OPTIONS, solve=_solve, discrete=True, refuse_uncertified=_refuse_uncertified,
                reads_perturbed=True)
