"""SDP-constrained inverse LQR (docs/design.md §3.3): model-based and convex.

Given ``A, B`` and the expert gain ``K̂``, the optimality conditions of :mod:`ioc.optimality`
are linear in ``θ = (P, S, R)``::

    (1)  E1(P, R) = 0                      B'P = R K̂   (continuous)  |  B'P(A - BK̂) = R K̂   (discrete)
    (2)  E2(P, S, R) = 0                   A'P + PA - K̂'RK̂ + S = 0  |  A_K'P A_K - P + K̂'RK̂ + S = 0
    (3)  <xx', S> + <uu', R> = ξ          for every sample with a measured utility
    (4)  S ⪰ 0,  R ⪰ εI,  P ⪰ 0
    (5)  without utility, a scale normalisation: trace(R) = 1  |  R ⪰ I (Priess)  |  R = R_fixed

(Boyd et al. 1994 §10.6; Priess et al., IEEE TCST 2015). An interior-point solution of
(1)–(5) as one cone program is only as accurate as the solver's tolerances: on a stiff model
or with a singular true ``S`` (on the boundary of the cone) it stops far from the answer the
data determine (docs/design.md §4). So the method works in this order:

1. balance the model (power-of-two diagonal state and input scalings, exact in floating
   point and congruences on the cones) and solve the linear equations (1)–(3) (and the linear
   normalisations) by an equilibrated, refined SVD least squares, which also gives their
   null space with a scale-aware tolerance;
2. consistent with a unique solution that satisfies (4): that is the answer (exact mode,
   no cone program at all);
3. consistent but with directions left open: the cone program runs over those directions
   only (``θ = θ₀ + N z``), choosing one member by the normalisation's objective — only when
   the user asked for a normalisation; otherwise :class:`NotIdentifiableError` names the
   dimension of the family;
4. inconsistent (noisy ``K̂`` or ``ξ``) or no member inside the cones: residual mode, which
   minimises the residuals of (1)–(3) under (4)–(5), each weighted by the inverse square of the
   noise the data put into it (:func:`_residual_weights`; (2), which only defines ``S``, has
   almost none and is in effect imposed).

The returned gain is recomputed from the recovered cost with python-control's ``lqr`` (``dlqr``).
"""

from __future__ import annotations

import numpy as np

from ..core.linalg import equilibrate, orthonormalizer, triu, unvech, vech, vech_size
from ..core.riccati import gain_error, lqr
from ..data.model import matrix_option
from ..equations.identifiability import undetermined_from_gain
from ..equations.optimality import (
    model_based_map,
    model_based_nullity,
    optimality_conditions,
    optimality_residuals,
    reduced_map,
    solve_model_based_against_noise,
)
from ..errors import InputError, NotIdentifiableError, SolverError
from ..result import IOCResult
from ..statistics.noise import KAPPA
from . import options as opt
from .cone import (
    FEASIBLE,
    MEMBER_RULE,
    MODEL_RTOL,
    PRIESS_RULES,
    RESIDUAL_RULE,
    SDP_CLARABEL_OPTIONS,
    check_priess,
    check_R_fixed,
    cones_ok,
    fixed_R_warning,
    invalid_cost_note,
    member_objective,
    solve_problem,
    split_theta,
    stable_loop,
    user_factors,
    user_rescale,
)
from .problem import Method
from .sdp_cross import solve_cross

__all__ = ["build_problem", "METHOD"]

#: Relative noise of (2) below which the residual mode imposes it (noise-free data, rounding only).
ROUNDING = 1e-12
#: Relative residual below which the linear equations count as consistent.
CONSISTENT_RTOL = 1e-8


def build_problem(A, B, K, *, utility=None, mode="exact", normalize="trace", R_fixed=None, eps=1e-8, scales=None,
                  weights=(1.0, None, 1.0), dt=None, theta0=None, p_cone=True, p_scale=1.0, units=None,
                  margin=False):
    """The CVXPY problem of docs/design.md §3.3 on a (balanced) model, equation by equation.

    Every constraint is matrix-valued (no scalar-by-scalar indexing, which makes CVXPY's
    canonicalisation slow), and (2) is symmetrised before it reaches the solver.

    Parameters
    ----------
    A, B, K : ndarray
        Balanced model ``D⁻¹AD``, ``D⁻¹BE`` and gain ``E⁻¹K̂D``.
    utility : ndarray, optional
        Triangular factor of ``[Fx, Fu, -ξ]`` in the balanced unknowns (QR-reduced rows of (3)).
    mode : {"exact", "residual"}
        Exact: (1) and (3) are equalities and the normalisation's objective picks one member of
        the solution set. Residual: (1) and (3) are minimised.
    normalize : {"trace", "priess", "priess-relaxed", "fixed"} or None
        ``priess``: Priess et al.'s LMI (without utility ``S ⪰ I``, ``R ⪰ I``; exact mode
        ``S ⪯ αI``, ``R ⪯ αI``, minimising ``α``); ``priess-relaxed``: the same without ``S ⪰ I``.
    R_fixed : ndarray, optional
        For ``normalize="fixed"`` (original units).
    eps : float
        ``R ⪰ εI`` (original units).
    scales : Scaling, optional
        The balancing: original ``S = D⁻¹S_bD⁻¹``, ``R = E⁻¹R_bE⁻¹``.
    weights : (w1, w2, w3)
        Residual-mode weights of (1), (2) and (3) (:func:`_residual_weights`); ``w2`` None imposes
        (2) as an equality, as the exact mode always does.
    dt : float, optional
        Sampling period (discrete-time conditions).
    theta0 : ndarray, optional
        Exact mode: the least-squares solution ``θ₀`` (balanced) of the linear equations. The
        equalities are imposed as ``E(θ) = E(θ₀)`` (zero to within the consistency tolerance), so
        that they are exactly consistent for the solver.
    p_scale : float
        ``P`` is solved for in units of this size (the cone program's scaling; the answer is ``P``).
    units : Scaling, optional
        From the original units to the user's (the fit's unit normalisation): the normalisations
        ``trace(R) = 1`` and ``R ⪰ I`` and the member rules hold in the user's units. Without
        utility only their shape matters (the solver's answer is rescaled onto the rule
        afterwards, :func:`ioc.methods.cone.user_rescale`).
    margin : bool
        Exact mode: instead of the member rule, maximise the margin ``t ≤ 0`` of ``S ⪰ t·I`` (the
        user's ``I``) — the inverse-LQR feasibility test with a measure: ``t = 0`` where a member
        exists (also on a feasible set without interior, where the member program stalls), and
        how far the gain is from any cost where none does.
    p_cone : bool
        Impose ``P ⪰ 0``. Redundant in exact mode when ``A - BK̂`` is stable: (1) and (2) give the
        Lyapunov equation ``A_K'P + PA_K = -(S + K̂'RK̂)`` (discrete: ``P = A_K'PA_K + S + K̂'RK̂``)
        with a right-hand side ⪯ 0, so ``P ⪰ 0`` follows from ``S ⪰ 0, R ≻ 0``.

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict with ``P``, ``S``, ``R`` (balanced) and ``alpha`` when used.
    """
    import cvxpy as cp

    n, m = B.shape
    d, e = (np.ones(n), np.ones(m)) if scales is None else (scales.dx, scales.du)
    Dinv2, Einv2 = 1.0 / np.outer(d, d), 1.0 / np.outer(e, e)
    P = p_scale * cp.Variable((n, n), symmetric=True, name="P")       # P in units of its size (p_scale)
    S = cp.Variable((n, n), symmetric=True, name="S")
    R = cp.Variable((m, m), symmetric=True, name="R")
    E1, E2 = optimality_conditions(A, B, K, P, S, R, dt)              # (1) E1 = B'P - RK̂ (discrete B'PA_K - RK̂)
    #                                                                   (2) E2 = A'P + PA - K̂'RK̂ + S (discrete
    #                                                                       A_K'PA_K - P + K̂'RK̂ + S)
    S_orig, R_orig = cp.multiply(S, Dinv2), cp.multiply(R, Einv2)     # S = D⁻¹S_bD⁻¹, R = E⁻¹R_bE⁻¹
    Ws, Wr = user_factors(units, n, m)                                # the user's S = Ws ⊙ S_orig, R = Wr ⊙ R_orig
    I_S, I_R = np.diag(d ** 2 / np.diag(Ws)), np.diag(e ** 2 / np.diag(Wr))  # the user's I, balanced (up to scale)
    has_utility = utility is not None and utility.shape[0] > 0
    if has_utility:                                                   # (3) <xx', S> + <uu', R> = ξ
        Wx, Wu = _vec_weights(utility[:, :vech_size(n)], n), _vec_weights(utility[:, vech_size(n):-1], m)
        E3 = Wx @ cp.vec(S, order="F") + Wu @ cp.vec(R, order="F") + utility[:, -1]

    priess_scale = normalize in PRIESS_RULES and not has_utility
    soft2 = mode != "exact" and weights[1] is not None                # residual mode: (2) at its noise level
    t = cp.Variable(name="margin") if margin else None
    constraints = ([] if soft2 else [_sym(E2) == 0]) + [S >> 0 if t is None else S >> t * I_S]  # (2); (4) S ⪰ 0
    if not priess_scale and normalize != "fixed":
        constraints.append(R >> eps * np.diag(e ** 2))                # (4) R ⪰ εI (implied by (5b), (5c))
    if p_cone:
        constraints.append(P >> 0)                                    # (4) P ⪰ 0
    variables = {"P": P, "S": S, "R": R}
    alpha = None
    if normalize == "fixed":                                          # (5c) R = R_fixed
        constraints.append(R == np.diag(e) @ R_fixed @ np.diag(e))
    elif normalize in PRIESS_RULES:                                   # (5b) R ⪰ I; exact mode: S, R ⪯ αI
        if priess_scale:
            constraints.append(R >> I_R)
            if normalize == "priess" and t is None:                   # Priess et al.'s S ⪰ I (the margin
                constraints.append(S >> I_S)                          # program tests any valid cost instead)
        if mode == "exact":
            alpha = variables["alpha"] = cp.Variable(name="alpha")
            constraints += [alpha * I_S - S >> 0, alpha * I_R - R >> 0]
    elif not has_utility:                                             # (5a) trace(R) = 1 (the user's R)
        constraints.append(cp.sum(cp.multiply(cp.diag(R_orig), np.diag(Wr))) == 1)

    if mode == "exact":
        # (1) and (3) as equalities, right-hand sides at θ₀ (zero to rounding): exactly consistent.
        P0, S0, R0 = split_theta(theta0, n, m)
        E1_0 = optimality_conditions(A, B, K, P0, S0, R0, dt)[0]
        constraints.append(E1 == E1_0)
        if has_utility:
            constraints.append(E3 == utility[:, :-1] @ theta0[vech_size(n):] + utility[:, -1])
        objective = member_objective(normalize, alpha, S_orig, R_orig, (Ws, Wr))
        if t is not None:
            variables["margin"] = t
            constraints.append(t <= 0)
            objective = -t
    else:
        objective = weights[0] * cp.sum_squares(E1)                   # (1) minimised
        if soft2:
            objective = objective + weights[1] * cp.sum_squares(_sym(E2))  # (2) minimised
        if has_utility:
            objective = objective + weights[2] * cp.sum_squares(E3)   # (3) minimised
    return cp.Problem(cp.Minimize(objective), constraints), variables


def _residual_weights(problem, bal, A, B, K, theta, utility, scale_R, dt):
    """Residual-mode weights ``(w1, w2, w3)``: each equation by the inverse of the noise the data put into it.

    A generalised least squares: the noise of (1) and (2) is the change the re-noised gain makes
    in them at the least-squares ``θ₀`` (balanced ``A, B, K``), that of (3) the utility rows'
    noise difference applied to ``θ₀``, each floored at 1e-8 of its terms' size (noise-free data:
    the residuals are then a misspecification, weighed by size alone). (2) is weighted at its
    own, tiny, noise level: in effect imposed, but its residual stays a penalty (the equality
    with a singular true ``S`` makes the interior point fail); without noise (2) is imposed
    (``w2`` None).

    Why: weighted by its terms' size, the residual mode collapses towards a zero cost on a digital
    plant sampled fast: ``B'PA_K = RK̂`` has ``B'PB ≫ R`` there, so the noise of ``K̂`` makes (1)
    far noisier than its size ``‖RK̂‖`` suggests (docs/design.md §3.3).
    Returns the weights (normalised, the largest of ``w1, w3`` is 1) and the noise levels.
    """
    n, m = B.shape
    pn = vech_size(n)
    P0, S0, R0 = split_theta(theta, n, m)
    size1 = scale_R * max(np.linalg.norm(K), 1e-300)
    # both terms of (1), B'P (B'P A_K) and RK̂, vanish for a deadbeat expert (A_K = 0, K̂ = 0): (1) then holds
    # for every cost and carries no weight (its size, and the floor, would be zero)
    BP = B.T @ P0 if dt is None else B.T @ P0 @ (A - B @ K)
    vacuous1 = (np.linalg.norm(BP) + scale_R * np.linalg.norm(K)
                <= ROUNDING * (np.linalg.norm(B) * np.linalg.norm(P0) + scale_R))
    size2 = max(np.linalg.norm(S0), 1e-300)
    size3 = max(np.linalg.norm(utility[:, -1]), 1e-300) if utility is not None else 1.0
    s1 = s2 = s3 = 0.0
    Kp = next((Kp for kind, _, Kp in problem.perturbations() if kind == "noise"), None)
    if Kp is not None:
        E1, E2 = optimality_conditions(A, B, K, P0, S0, R0, dt)
        E1p, E2p = optimality_conditions(A, B, bal.gain(Kp), P0, S0, R0, dt)
        s1, s2 = float(np.linalg.norm(E1p - E1)), float(np.linalg.norm(E2p - E2))
    if utility is not None and problem.dataset is not None:
        Un = np.array(problem.statistics().utility_noise, float)
        if Un.size:
            Un[:, :-1] *= bal.theta_factor()[pn:][None, :]
            s3 = float(np.linalg.norm(Un @ np.r_[theta[pn:], 1.0]))
    floor = 1e-8
    w1 = 0.0 if vacuous1 else 1.0 / max(s1, floor * size1, np.sqrt(np.finfo(float).tiny)) ** 2
    w3 = 1.0 / max(s3, floor * size3) ** 2 if utility is not None else 0.0
    top = max(w1, w3) or 1.0
    w2 = None if s2 <= ROUNDING * size2 else 1.0 / s2 ** 2 / top  # noise-free: (2) imposed, as before
    return (w1 / top, w2, w3 / top), {"E1": 0.0 if vacuous1 else s1 / size1, "E2": s2 / size2, "E3": s3 / size3}


def _utility_design(problem, result):
    """``(T, b)``: the utility rows' leverage in the least squares sdp solves, and its answer, or None.

    The exact mode's answer is the weighted least squares of (1) and (3) with ``S`` eliminated
    through (2) (:func:`ioc.equations.optimality.reduced_map`), the rows weighted by their
    equilibration (:func:`ioc.core.linalg.solve_with_nullspace`). A group of utility rows ``X_g`` (the
    utility regression's terms) has the leverage ``X_g T T' X_g'`` there, lower than in the
    regression alone, since (1) determines part of the cost as well; ``b = -[vech S, vech R]`` gives
    its residuals at the answer (:func:`ioc.assess.jackknife.leverage_weighted_rows`). None without
    utility, with a fixed ``R`` or a cross term, and in residual mode: its answer is the cone program's
    (the equations disagree beyond their noise, or a cone is active), whose utility residuals hold that
    disagreement; moved by a leverage they made the precision 270 % where the error was 21 %.
    """
    Ru = problem.reduced_utility()
    if (Ru is None or problem.options.get("R_fixed") is not None or result.N is not None
            or result.diagnostics.get("mode") != "exact"):
        return None
    system = problem.system
    n, m = system.n, system.m
    pn = vech_size(n)
    mbm = model_based_map(system, problem.gain(), Ru)
    Mr, _, T = reduced_map(mbm, n, m)
    util = slice(mbm.groups[0].start - pn, mbm.groups[0].stop - pn)
    r = equilibrate(Mr, groups=[util], capped=[slice(0, m * n)])[0]  # the rows' weights, as solve_model_based's
    A = Mr * r[:, None]
    cols = np.linalg.norm(A, axis=0)
    cols[cols == 0] = 1.0
    T_A = orthonormalizer(A / cols)[0]
    if not T_A.shape[1]:
        return None
    # the utility rows act on φ = [vech P, vech R] through θ's S and R part (balanced): X_g (cs ⊙ T) φ
    cs = mbm.scaling.theta_factor()
    G = r[util.start] * (cs[pn:, None] * T[pn:]) / cols[None, :]
    return G @ T_A, -np.r_[vech(result.S), vech(result.R)]


def _sym(X):
    """The symmetric part of a (CVXPY) square matrix."""
    return (X + X.T) / 2


def _vec_weights(F, n):
    """``W`` with ``W vec(X) = F vech(X)`` for symmetric ``X`` (``vec`` column-major)."""
    iu, ju = triu(n)
    W = np.zeros((F.shape[0], n * n))
    W[:, iu + ju * n] = F
    return W


#: Relative eigenvalue below which the cone program's S counts as singular there (its boundary face).
FACE_RTOL = 1e-6
#: Margin by which the retry widens S ⪰ 0 when the cone program stops without a member (relative to S).
RELAX = 1e-7


def _face_rows(S_b, n: int, rtol: float = FACE_RTOL):
    """Rows on ``vech S_b`` with ``V₀'S_bV₀ = 0`` for the near-null eigenvectors ``V₀`` of the solver's ``S_b``.

    A member chosen by a norm or a bound lies on the boundary of ``S ⪰ 0`` (singular ``S``); the
    solver's point is near it, and the polish must stay on that face, or its correction (of the
    solver's tolerance, amplified by the equations' conditioning) leaves the cone.
    """
    w, V = np.linalg.eigh(np.asarray(S_b, float))
    V0 = V[:, np.abs(w) <= rtol * max(np.abs(w).max(), 1e-300)]
    i, j = triu(n)
    rows = [np.where(i == j, V0[i, a] * V0[j, b], V0[i, a] * V0[j, b] + V0[j, a] * V0[i, b])
            for a in range(V0.shape[1]) for b in range(a, V0.shape[1])]
    return np.array(rows).reshape(-1, i.size)


def _polish(mbm, n: int, m: int, P, R, S=None):
    """The cone program's ``(P, R)`` projected onto the exact solution set of the linear equations.

    ``θ_b = T φ`` with ``φ = [vech P, vech R]`` and ``S`` from (2) (its coefficient is the
    identity, as in :func:`ioc.optimality.solve_model_based`); ``φ`` moves by the least-norm
    correction that zeroes the residual of the remaining equations (1), (3) and the linear
    normalisations (rows scaled to unit norm). Returns the candidate balanced ``θ_b``, best
    first: with the solver's ``S``, first the correction that keeps the face of the cone ``S``
    lies on (:func:`_face_rows`), where the equations hold there as well as without it.
    """
    Mr, br, T = reduced_map(mbm, n, m)
    pn = vech_size(n)
    phi = np.r_[vech(np.asarray(P, float)), vech(np.asarray(R, float))]
    plain = _least_norm_correction(Mr, br, phi)
    out = [T @ plain]
    F = np.zeros((0, pn)) if S is None else _face_rows(S, n)
    if F.shape[0]:
        on_face = _least_norm_correction(np.vstack([Mr, F @ T[pn:2 * pn]]), np.r_[br, np.zeros(F.shape[0])], phi)
        if _relative_residual(Mr, br, on_face) <= max(10 * _relative_residual(Mr, br, plain), CONSISTENT_RTOL):
            out.insert(0, T @ on_face)
    return out


def _refine_face(mbm, n: int, m: int, theta_b, rtol: float = 1e-4, iterations: int = 30):
    """Gauss–Newton onto a singular member: ``S(φ)V = 0, V'V = I`` with the linear equations held exactly.

    The member of a feasible set without interior (every cost of the gain has a singular ``S``)
    comes from an interior-point solver only to about the square root of its tolerance; on the
    family ``φ = φ₀ + N z`` of the remaining equations the face conditions are a small square (or
    least-squares) system in ``(z, V)``, which Newton's method solves to rounding. ``V`` starts at
    the eigenvectors of ``S`` below ``rtol`` of its largest eigenvalue. Returns ``θ_b`` (unchanged
    when ``S`` has no such eigenvalues or the iteration does not reduce the residual).
    """
    from scipy.linalg import null_space

    Mr, br, T = reduced_map(mbm, n, m)
    pn = vech_size(n)
    scale = np.linalg.norm(Mr, axis=1)
    scale[scale == 0] = 1.0
    Mr, br = Mr / scale[:, None], br / scale
    phi0 = np.linalg.lstsq(T, theta_b, rcond=None)[0]
    N = null_space(Mr, rcond=MODEL_RTOL)
    if N.shape[1] == 0:
        return theta_b
    S_of = [unvech(T[pn:2 * pn] @ col, n) for col in N.T]       # dS/dz
    S0 = unvech(T[pn:2 * pn] @ phi0, n)
    w, V = np.linalg.eigh(S0)
    k = int(np.sum(w <= rtol * max(np.abs(w).max(), 1e-300)))
    if k == 0:
        return theta_b
    V = V[:, :k]
    z = np.zeros(N.shape[1])
    iu = np.triu_indices(k)

    def residual(z, V):
        S = S0 + sum(zi * Si for zi, Si in zip(z, S_of))
        return np.r_[(S @ V).ravel(), (V.T @ V - np.eye(k))[iu]], S

    r, S = residual(z, V)
    best = (np.linalg.norm(r), z, V)
    for _ in range(iterations):
        # Jacobian in (z, vec V): d(SV) = Σ dz_i S_i V + S dV ; d(V'V) = dV'V + V'dV
        Jz = np.stack([(Si @ V).ravel() for Si in S_of], axis=1)
        JV = np.kron(S, np.eye(k))                               # row-major vec of S dV
        G = np.zeros((iu[0].size, n * k))
        for row, (a, c) in enumerate(zip(*iu)):
            D = np.zeros((n, k))
            for q in range(n):
                for j in range(k):
                    D[q, j] = (V[q, c] if j == a else 0.0) + (V[q, a] if j == c else 0.0)
            G[row] = D.ravel()
        J = np.vstack([np.hstack([Jz, JV]), np.hstack([np.zeros((iu[0].size, Jz.shape[1])), G])])
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        z, V = z + step[:z.size], V + step[z.size:].reshape(n, k)
        r, S = residual(z, V)
        if np.linalg.norm(r) < best[0]:
            best = (np.linalg.norm(r), z, V)
        if np.linalg.norm(r) <= 1e-15 * max(np.linalg.norm(S), 1e-300):
            break
    return T @ (phi0 + N @ best[1])


def _least_norm_correction(Mr, br, phi):
    """``φ`` moved by the least-norm step that zeroes ``Mr φ - br`` (rows scaled to unit norm)."""
    scale = np.linalg.norm(Mr, axis=1)
    scale[scale == 0] = 1.0
    Mr, br = Mr / scale[:, None], br / scale
    return phi - np.linalg.lstsq(Mr, Mr @ phi - br, rcond=MODEL_RTOL)[0]


def _relative_residual(Mr, br, phi):
    scale = np.linalg.norm(Mr, axis=1)
    scale[scale == 0] = 1.0
    r = (Mr @ phi - br) / scale
    return float(np.linalg.norm(r) / max(np.linalg.norm(phi), 1e-300))


def _normalisation_rows(n: int, m: int, normalize, R_fixed, has_utility: bool, units=None):
    """Linear normalisation rows on θ (original units) and whether they fix the scale.

    ``trace(R) = 1`` is the user's trace (``units``: original to user units), up to a common factor
    that the final rescaling (:func:`ioc.methods.cone.user_rescale`) removes.
    """
    pn, pm = vech_size(n), vech_size(m)
    ku, lu = np.triu_indices(m)
    if normalize == "fixed":
        rows = np.zeros((pm, 2 * pn + pm))
        rows[np.arange(pm), 2 * pn + np.arange(pm)] = 1.0
        return (rows, R_fixed[ku, lu]), True
    if has_utility:
        return None, True
    if normalize in (None, "trace"):
        row = np.zeros((1, 2 * pn + pm))
        row[0, 2 * pn:] = np.where(ku == lu, user_factors(units, n, m)[1][ku, lu], 0.0)
        return (row, np.ones(1)), True
    return None, False  # priess without utility: the scale is fixed by R ⪰ I in the cone program


def _solve(problem) -> IOCResult:
    o = opt.resolve_normalization(dict(problem.options), "sdp")
    if o.get("cross"):  # the cost x'Sx + 2x'Nu + u'Ru: its own equations and cone (docs/design.md §3.7)
        return solve_cross(problem, o)
    mode, normalize, eps = o["mode"], o["normalize"], o["eps"]
    system = problem.system
    n, m = system.n, system.m
    dt = system.dt
    if problem.dataset is None and o["gain"] is None:
        raise InputError("sdp needs data or a given gain")
    K_hat = np.atleast_2d(np.asarray(problem.gain(), float))
    if K_hat.shape != (m, n):
        raise InputError(f"sdp: the gain has shape {K_hat.shape}; the system needs ({m}, {n})")
    warnings = []
    R_fixed = None if o["R_fixed"] is None else check_R_fixed(matrix_option(o["R_fixed"], "R_fixed", m), "sdp")
    if R_fixed is not None:
        warnings += [w for w in (fixed_R_warning(m),) if w]
    Ru = problem.reduced_utility()
    has_utility = Ru is not None
    problem.progress(0, 3, "linear equations")

    # Step 1: the linear equations, solved exactly with their null space.
    units = problem.scaling  # the rules hold in the user's units (the fit's decades are undone afterwards)
    rule = normalize or "trace"  # the member tried (and returned) when the user gave no rule
    extra, scale_fixed = _normalisation_rows(n, m, normalize, R_fixed, has_utility, units)
    mbm, lin = solve_model_based_against_noise(problem, K_hat, Ru, extra, rtol=MODEL_RTOL)
    bal = mbm.scaling
    cs = bal.theta_factor()
    if problem.answer_only:
        from_gain = None  # a diagnostic: a second SVD of the map
    elif has_utility or normalize == "fixed":
        from_gain = model_based_nullity(system, K_hat, rtol=MODEL_RTOL) - 1
    else:  # the map is the gain's own (with trace(R) = 1 fixing the scale, or no row at all): no second SVD
        from_gain = lin.dimension if scale_fixed else lin.dimension - 1
    family = lin.dimension if scale_fixed else lin.dimension - 1
    # consistent: the equations hold to rounding plus what the noise of K̂ and ξ explains
    noise = problem.relative_noise()
    consistent_tol = CONSISTENT_RTOL + KAPPA * (noise["gain"] + noise["utility"])
    consistent = lin.residual <= consistent_tol
    diagnostics = {
        "linear_rank": lin.rank, "unknowns": mbm.M.shape[1], "undetermined": int(family),
        "undetermined_from_gain": None if from_gain is None else int(from_gain),
        "undetermined_formula": undetermined_from_gain(n, m),
        "linear_residual": lin.residual, "consistent": bool(consistent), "normalize": normalize,
        "has_utility": has_utility, "utility_samples": 0 if Ru is None else problem.statistics().utility_count,
        "balancing": {"state": bal.dx.tolist(), "input": bal.du.tolist()},
    }
    # Without a rule, a family (or, without utility, the scale) left open is refused — but only once a
    # member is known to exist: a gain that no cost explains is not a question of measuring more.
    undetermined = normalize is None and (family > 0 or not has_utility)

    def refuse():
        # without utility the trace row has fixed the scale: it is the one further open direction
        what = (f"a {family}-dimensional family (the linear optimality map leaves "
                f"{family + (0 if has_utility else 1)} of {mbm.M.shape[1]} directions open"
                f"{'' if has_utility else ', one of them the scale'})"
                if family > 0 else "its scale (no utility is measured; the gain fixes the rest)")
        raise NotIdentifiableError(
            f"sdp: not identifiable: the data determine the cost only up to {what}; measure the utility on the "
            "expert or exploratory samples, or pass normalize='trace', 'priess' or 'fixed' to return one member",
            dimension=int(family))

    # Balanced model for the cone program.
    A, B = system.A, system.B
    Ab, Bb = bal.matrices(A, B)
    Kb = bal.gain(K_hat)
    Ru_b = None
    if has_utility:
        Ru_b = Ru.copy()
        Ru_b[:, :-1] *= cs[vech_size(n):][None, :]

    # R's scale (for R ⪰ εI): 1 under the normalisations, else that of the least-squares estimate.
    _, _, R0 = split_theta(lin.theta, n, m)
    scale_R = 1.0
    if has_utility and np.any(R0):
        scale_R = float(np.abs(np.linalg.eigvalsh(R0 / np.outer(bal.du, bal.du))).max())
    used, status, solver_name, solve_seconds = None, None, "lstsq", 0.0
    P = S = R = None
    if undetermined and (mode == "residual" or not consistent):
        refuse()  # no member to test: the equations are noisy, or the user asked for the residual alone
    proof = False  # whether the cone solver proved that no cost gives K̂ (rather than stopping without a member)
    if mode != "residual" and consistent:
        if lin.dimension == 0:
            P, S, R = split_theta(cs * lin.theta, n, m)
            P, S, R, ok, eig = cones_ok(P, S, R)
            diagnostics["min_eigenvalue_ratio"] = eig
            if ok:
                used, status = "exact", "optimal"
            else:
                note = invalid_cost_note("the unique solution of the equations", eig)
                proof = True
                if mode == "exact":
                    raise SolverError(f"sdp: exact mode infeasible: {note}: K̂ is not optimal for any cost; use "
                                      "mode='residual'", status="infeasible")
                warnings.append(f"{note}: K̂ is not optimal for any cost; fell back to residual mode")
        else:
            problem.progress(1, 3, "cone program over the open directions")
            p_cone = not stable_loop(Ab - Bb @ Kb, dt)

            def attempt(margin):
                """Solve the member (or the margin) program and polish; ``(status, (P, S, R) or None, extra)``."""
                cp_problem, var = build_problem(Ab, Bb, Kb, utility=Ru_b, mode="exact", normalize=rule,
                                                R_fixed=R_fixed, eps=eps * scale_R, scales=bal, dt=dt,
                                                theta0=lin.theta, p_cone=p_cone, units=units, margin=margin)
                try:
                    st, secs = solve_problem(cp_problem, o["solver"], o["solver_options"],
                                             settings=SDP_CLARABEL_OPTIONS)
                except SolverError as exc:
                    if getattr(exc, "status", None) != "solver_error" or margin:
                        raise
                    return "solver_error", 0.0, None, None, None  # e.g. a failed first Newton step: try the margin
                t = None if not margin or var["margin"].value is None else float(var["margin"].value)
                if st not in FEASIBLE:
                    return st, secs, None, None, t
                # Polish: back onto the exact solution set of the linear equations (on the face S lies on).
                eig = None
                for theta_b in _polish(mbm, n, m, var["P"].value, var["R"].value, var["S"].value):
                    for th in (theta_b, _refine_face(mbm, n, m, theta_b)):
                        Pc, Sc, Rc, ok, eig = cones_ok(*split_theta(cs * th, n, m), rtol=1e-6)
                        if ok:
                            return st, secs, (Pc, Sc, Rc), eig, t
                return "outside the cones after polishing", secs, None, eig, t

            status, solve_seconds, found, eig, _ = attempt(False)
            solver_name = o["solver"]
            if found is None:
                # No member from the member program: it stalls on a feasible set without interior (a gain
                # whose every cost has a singular S) and proves nothing there. The margin program decides.
                first = status
                status, more, found, eig, t = attempt(True)
                solve_seconds += more
                diagnostics["margin"] = t
                # the margin program always has a solution; a margin below -RELAX (S's scale is one under
                # the normalisation) is the proof, one above it a member the polish could not reach
                proof = found is None and t is not None and t < -RELAX
                if found is not None and rule == "priess" and not has_utility:
                    # a valid cost exists, but Priess et al.'s LMI gave none: a singular S, or a stalled solve
                    check_priess(found[1], found[2], units, "sdp")
                    raise SolverError(f"sdp: the cone program of Priess et al.'s LMI stopped with status {first}, "
                                      "although costs with S ≻ 0 give K̂; use normalize='trace' or 'priess-relaxed'",
                                      status=first)
                if found is None and not proof:
                    status = first if status in FEASIBLE else status
                if found is not None:
                    warnings.append(f"the costs that give K̂ all lie on the boundary of S ⪰ 0 (the member program "
                                    f"stopped with status {first}); returned the one with the largest margin")
                elif proof:
                    status = "infeasible"
            if eig is not None:
                diagnostics["min_eigenvalue_ratio"] = eig
            if found is not None:
                P, S, R = found
                used = "exact"
                if status == "optimal_inaccurate":
                    warnings.append(f"{solver_name} reported optimal_inaccurate")
            if used is None:
                margin_note = (f" (the largest margin of S ⪰ t·I is t = {diagnostics['margin']:.1e})"
                               if diagnostics.get("margin") is not None else "")
                note = (f"the equations have no solution inside the cones S ⪰ 0, R ≻ 0, P ⪰ 0{margin_note}: K̂ is "
                        "not optimal for any cost" if proof else "the cone solver found no solution of the equations "
                        f"inside the cones S ⪰ 0, R ≻ 0, P ⪰ 0 (status {status}), which does not prove that none "
                        "exists")
                if mode == "exact":
                    raise SolverError(f"sdp: exact mode infeasible: {note}; use mode='residual'", status=status)
                if undetermined and not proof:
                    refuse()
                warnings.append(f"{note}; fell back to residual mode")
    if undetermined and used is not None:
        refuse()  # a member exists, and the data do not say which
    if mode == "exact" and used is None:
        raise SolverError(f"sdp: exact mode infeasible: the linear equations are inconsistent (relative residual "
                          f"{lin.residual:.2e} > {consistent_tol:.1e}), e.g. a noisy K̂ or ξ; use mode='residual'",
                          status="inconsistent")

    if used is None:
        problem.progress(2, 3, "residual-mode cone program")
        weights, diagnostics["residual_noise"] = _residual_weights(problem, bal, Ab, Bb, Kb, lin.theta, Ru_b, scale_R,
                                                                   dt)
        # P in units of its size: on a fast-sampled digital plant P is ~1/dt times S, too far apart for Clarabel
        P0b, S0b, _ = split_theta(lin.theta, n, m)
        sizes = np.linalg.norm(P0b), np.linalg.norm(S0b)
        p_scale = float(sizes[0] / sizes[1]) if min(sizes) > 0 else 1.0
        cp_problem, var = build_problem(Ab, Bb, Kb, utility=Ru_b, mode="residual", normalize=rule,
                                        R_fixed=R_fixed, eps=eps * scale_R, scales=bal, weights=weights, dt=dt,
                                        p_scale=p_scale, units=units)
        status, solve_seconds = solve_problem(cp_problem, o["solver"], o["solver_options"],
                                              settings=SDP_CLARABEL_OPTIONS)
        diagnostics["residual_weights"] = weights
        solver_name = o["solver"]
        if status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"sdp: residual mode failed: {solver_name} status {status}", status=status)
        if status == "optimal_inaccurate":
            warnings.append(f"{solver_name} reported optimal_inaccurate")
        Pb, Sb, Rb = (np.asarray(var[k].value, float) for k in ("P", "S", "R"))
        S, R, P = bal.cost(Sb, Rb, Pb, inverse=True)
        P, S, R, ok, eig = cones_ok(P, S, R, rtol=1e-6)
        diagnostics["min_eigenvalue_ratio"] = eig
        if not ok:
            raise SolverError(f"sdp: residual mode returned a point outside the cones (eigenvalue ratios {eig})",
                              status="inaccurate")
        used = "residual"
        diagnostics["residual_objective"] = float(cp_problem.value)

    if normalize == "fixed":
        R = R_fixed.copy()  # imposed; drop the solver's rounding
    elif not has_utility:
        # The rule in the user's units, exactly: the equations are homogeneous here, so a multiple of
        # the whole cost solves them as well and gives the same gain.
        if rule == "priess" and not proof:
            check_priess(S, R, units, "sdp")
        f = user_rescale(rule, R, units, S)
        P, S, R = P * f, S * f, R * f
    scale_open = "" if has_utility or normalize == "fixed" else "and its scale "
    if proof and used == "residual":  # no cost gives K̂: there is no family, only the nearest cost under the rule
        if scale_open or family > 0:
            warnings.append(f"returned the cost that minimises the residuals under {RESIDUAL_RULE[rule]}")
    elif family > 0 or scale_open:
        what = f"a {family}-dimensional family {scale_open}" if family > 0 else "its scale "
        how = MEMBER_RULE[rule] if used == "exact" else f"minimises the residuals under {RESIDUAL_RULE[rule]}"
        warnings.append(f"the cost is determined only up to {what.rstrip()}; returned the member that {how}")
    # the rank decision, which a certificate's refit takes (Problem.ranks)
    extras = {"accuracy": CONSISTENT_RTOL, "ranks": {"columns": mbm.M.shape[1], "model_based": lin.rank}}
    if problem.answer_only:  # the answer alone (a certificate's refit): no Riccati re-solve, no residuals
        return IOCResult("sdp", S, R, P, None, converged=True, iterations=None, warnings=warnings,
                         diagnostics=diagnostics, extras=extras)
    K, P_lqr = lqr(system, S, R)
    diagnostics.update({
        "mode": used, "solver": solver_name, "status": status, "solve_seconds": solve_seconds,
        "residuals": optimality_residuals(A, B, K_hat, P, S, R, dt, Ru).as_dict(),
        "gain_error_vs_K_hat": gain_error(K, K_hat), "K_source": "lqr on the recovered cost",
        "P_vs_lqr": float(np.linalg.norm(P - P_lqr) / max(np.linalg.norm(P_lqr), 1e-300)),
    })
    problem.progress(3, 3, used)
    # the cone solve's answer holds the linear equations to their consistency tolerance, no closer
    return IOCResult("sdp", S, R, P_lqr, K, converged=True, iterations=None, warnings=warnings,
                     diagnostics=diagnostics, extras=extras)


METHOD = Method(
    "sdp", "SDP-constrained inverse LQR (CVXPY + Clarabel)", model_based=True, needs_probe=False,
    options=(opt.GAIN_ESTIMATOR, opt.GAIN, opt.MODE, opt.NORMALIZE, opt.R_FIXED, opt.SOLVER, opt.SOLVER_OPTIONS,
             opt.EPS, opt.CROSS),
    solve=_solve, data_optional=True, discrete=True, utility_design=_utility_design)
