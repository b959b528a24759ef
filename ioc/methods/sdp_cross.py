"""sdp with a cross term (``cross=True``, docs/design.md §3.7): model-based and convex.

The cost ``x'Sx + 2x'Nu + u'Ru``. Given ``A, B`` and the expert gain ``K̂``, optimality is linear
in ``θ = (P, S, R, N)`` (``A_K = A - BK̂``, ``Q_K = S + K̂'RK̂ - NK̂ - K̂'N'`` the stage cost under K̂)::

    (1)  B'P + N' = RK̂                       |  B'P A_K + N' = RK̂          (discrete)
    (2)  A_K'P + P A_K + Q_K = 0               |  A_K'P A_K - P + Q_K = 0
    (3)  <xx', S> + 2<xu', N> + <uu', R> = ξ   for every sample with a measured utility
    (4)  [[S, N], [N', R]] ⪰ 0,  R ⪰ εI,  P ⪰ 0

(1) is the gain formula of python-control's ``lqr(A, B, Q, R, N)`` (``dlqr``), (2) the closed
loop's Lyapunov equation (in continuous time, with (1), ``A'P + PA - K̂'RK̂ + S = 0`` as without
``N``). The map of (1)–(2) is onto (``N'`` and ``S`` enter with identities), so the gain alone
leaves ``vech_size(n) + vech_size(m)`` directions open, one of them the scale: with ``N`` free any
stabilising gain is optimal for some cost (``P = 0``, ``N = K̂'R``, ``S = K̂'RK̂`` is one).
Measured utility fixes what it can. The equations are solved by a noise-weighted least squares
with their null space (:func:`ioc.core.linalg.solve_with_nullspace`); a family left open is
refused unless a member rule is given (``normalize=`` adds ``‖N‖²`` to its norm;
``cross="minimal"`` returns the member of least ``‖N‖``, ``trace(R) = 1`` unless ``normalize``
says otherwise), chosen by a cone program over the open directions only; a least-squares answer
outside the cones (noise) falls back to the cone program of the weighted residuals.
"""

from __future__ import annotations

import numpy as np

from ..core.linalg import solve_with_nullspace, sym, triu, unvech, vech, vech_size
from ..core.riccati import gain_error, lqr
from ..data.model import matrix_option
from ..equations.identifiability import undetermined_with_cross
from ..errors import InputError, NotIdentifiableError, SolverError
from ..result import IOCResult
from .cone import (
    FEASIBLE,
    MEMBER_RULE,
    MODEL_RTOL,
    PRIESS_RULES,
    RESIDUAL_RULE,
    SDP_CLARABEL_OPTIONS,
    check_R_fixed,
    member_objective,
    solve_problem,
    stable_loop,
    user_factors,
    user_rescale,
)

__all__ = ["solve_cross", "cross_conditions"]

#: Relative tolerance of the block's smallest eigenvalue (the cone solver's accuracy, then polished).
BLOCK_RTOL = 1e-6
#: Relative floor of each block's noise (noise-free data: the blocks are weighed by their size).
NOISE_FLOOR = 1e-8


def cross_conditions(A, B, K, P, S, R, N, dt=None):
    """``(E1, E2)`` of the optimality of ``K`` for ``x'Sx + 2x'Nu + u'Ru`` (zero at an optimum).

    ``E1 = B'P + N' - RK`` (discrete ``B'P A_K + N' - RK``), ``E2`` the closed loop's Lyapunov
    residual with the stage cost ``S + K'RK - NK - K'N'``. Linear in ``(P, S, R, N)``.

    Examples
    --------
    >>> import numpy as np, control
    >>> A, B = np.array([[0.0, 1.0], [-1.0, -0.5]]), np.array([[0.0], [1.0]])
    >>> S, R, N = np.eye(2), np.eye(1), np.array([[0.2], [0.1]])
    >>> K, P, _ = control.lqr(A, B, S, R, N)
    >>> E1, E2 = cross_conditions(A, B, K, P, S, R, N)
    >>> bool(np.abs(E1).max() < 1e-10 and np.abs(E2).max() < 1e-10)
    True
    """
    AK = A - B @ K
    QK = S + K.T @ R @ K - N @ K - K.T @ N.T
    if dt is None:
        return B.T @ P + N.T - R @ K, AK.T @ P + P @ AK + QK
    return B.T @ P @ AK + N.T - R @ K, AK.T @ P @ AK - P + QK


def _split(theta, n, m):
    """``(P, S, R, N)`` from ``θ = [vech P, vech S, vech R, vec N]`` (``vec N`` row-major)."""
    pn, pm = vech_size(n), vech_size(m)
    return (unvech(theta[:pn], n), unvech(theta[pn:2 * pn], n), unvech(theta[2 * pn:2 * pn + pm], m),
            theta[2 * pn + pm:].reshape(n, m))


def _gain_map(A, B, K, dt):
    """The matrix of (1)–(2) on ``θ`` (rows ``vec E1``, ``vech E2``), column by column (the map is linear)."""
    n, m = B.shape
    p = 2 * vech_size(n) + vech_size(m) + n * m
    iu, ju = triu(n)
    cols = []
    for j in range(p):
        e = np.zeros(p)
        e[j] = 1.0
        E1, E2 = cross_conditions(A, B, K, *_split(e, n, m), dt)
        cols.append(np.concatenate([E1.ravel(), sym(E2)[iu, ju]]))
    return np.column_stack(cols)


def _utility_rows(Ru, n):
    """``(U, b)``: the utility rows (3) on ``θ`` from the factor of ``[Fx, Fu, 2 X⊗U, -ξ]``."""
    pn = vech_size(n)
    U = np.hstack([np.zeros((Ru.shape[0], pn)), Ru[:, :-1]])
    return U, -Ru[:, -1]


def _block_ratio(S, R, N):
    """Smallest eigenvalue of ``[[S, N], [N', R]]`` relative to its largest magnitude."""
    W = sym(np.block([[S, N], [N.T, R]]))
    w = np.linalg.eigvalsh(W)
    return float(w.min() / max(np.abs(w).max(), np.finfo(float).tiny))


def _cone_program(n, m, *, theta0, basis=None, M=None, b=None, rule, cross, R_fixed, eps, has_utility, units,
                  p_cone):
    """The member program over ``θ₀ + basis·z`` (``basis`` given) or the residual program ``min ‖Mθ - b‖²``."""
    import cvxpy as cp

    P = cp.Variable((n, n), symmetric=True, name="P")
    S = cp.Variable((n, n), symmetric=True, name="S")
    R = cp.Variable((m, m), symmetric=True, name="R")
    N = cp.Variable((n, m), name="N")
    iu, ju = triu(n)
    ku, lu = triu(m)
    theta = cp.hstack([P[iu, ju], S[iu, ju], R[ku, lu], cp.vec(N, order="C")])
    Ws, Wr = user_factors(units, n, m)  # the user's S = Ws ⊙ S, R = Wr ⊙ R, N = Wn ⊙ N (up to one factor)
    Wn = np.sqrt(np.outer(np.diag(Ws), np.diag(Wr)))
    I_S, I_R = np.diag(1 / np.diag(Ws)), np.diag(1 / np.diag(Wr))
    if not has_utility:  # homogeneous: any common scale will do; the largest entry one keeps the program near 1
        top = max(I_S.max(), I_R.max())
        I_S, I_R = I_S / top, I_R / top
    cons = [cp.bmat([[S, N], [N.T, R]]) >> 0]
    if p_cone:
        cons.append(P >> 0)
    alpha = None
    if rule == "fixed":
        cons.append(R == R_fixed)
    elif rule in PRIESS_RULES:
        if not has_utility:
            cons.append(R >> I_R)
            if rule == "priess":
                cons.append(S >> I_S)
        if basis is not None:
            alpha = cp.Variable(name="alpha")
            cons += [S << alpha * I_S, R << alpha * I_R]
    else:
        cons.append(R >> eps * I_R)
        if not has_utility:  # trace(R) = 1 in the user's units
            cons.append(cp.sum(cp.multiply(cp.diag(R), np.diag(Wr))) == 1)
    if basis is not None:
        z = cp.Variable(basis.shape[1], name="z")
        cons.append(theta == theta0 + basis @ z)
        if cross == "minimal":  # the norm itself, not its square: the solver's gap then bounds ||N||'s error
            objective = cp.norm(cp.multiply(N, Wn), "fro")
        else:
            objective = member_objective(rule, alpha, S, R, (Ws, Wr)) + cp.sum_squares(cp.multiply(N, Wn))
    else:
        objective = cp.sum_squares(M @ theta - b)
    problem = cp.Problem(cp.Minimize(objective), cons)
    return problem, theta


def _polish(theta, theta0, basis):
    """The solver's ``θ`` back onto the exact affine set ``θ₀ + basis·z`` (least squares in ``z``)."""
    if basis is None or basis.shape[1] == 0:
        return theta
    z = np.linalg.lstsq(basis, theta - theta0, rcond=None)[0]
    return theta0 + basis @ z


def solve_cross(problem, o: dict) -> IOCResult:
    """The sdp fit of a cost with a cross term (``o``: sdp's resolved options, ``o["cross"]`` truthy).

    Raises
    ------
    NotIdentifiableError
        The data leave a family open and no member rule (``normalize``, ``cross="minimal"``) is given.
    SolverError
        The cone program fails, or no cost with ``[[S, N], [N', R]] ⪰ 0`` gives the gain.
    """
    cross, normalize, eps = o["cross"], o["normalize"], o["eps"]
    mode = o["mode"]
    system = problem.system
    n, m = system.n, system.m
    dt = system.dt
    pn, pm = vech_size(n), vech_size(m)
    if problem.dataset is None and o["gain"] is None:
        raise InputError("sdp needs data or a given gain")
    K_hat = np.atleast_2d(np.asarray(problem.gain(), float))
    if K_hat.shape != (m, n):
        raise InputError(f"sdp: the gain has shape {K_hat.shape}; the system needs ({m}, {n})")
    A, B = system.A, system.B
    if not stable_loop(A - B @ K_hat, dt):
        raise InputError("sdp: with cross=True the gain must stabilise the system (A - BK̂ is not stable): an "
                         "optimal gain of a cost with [[S, N], [N', R]] ⪰ 0 always does")
    R_fixed = None if o["R_fixed"] is None else check_R_fixed(matrix_option(o["R_fixed"], "R_fixed", m), "sdp")
    Ru = problem.reduced_cross_utility()
    has_utility = Ru is not None and Ru.shape[0] > 0
    problem.progress(0, 3, "linear equations")
    units = problem.scaling
    rule = normalize or "trace"
    warnings = []

    G = _gain_map(A, B, K_hat, dt)
    blocks = [(G, np.zeros(G.shape[0]))]
    if has_utility:
        blocks.append(_utility_rows(Ru, n))
    if R_fixed is not None:  # R = R_fixed as rows (exact)
        Fr = np.zeros((pm, G.shape[1]))
        Fr[:, 2 * pn:2 * pn + pm] = np.eye(pm)
        blocks.append((Fr, vech(R_fixed)))
    # noise of each block at a first, size-weighted solution: the gain rows by the re-noised gain, the
    # utility rows by their noise difference (the cross features' own noise is not tracked)
    first = solve_with_nullspace(np.vstack([Bk / max(np.linalg.norm(Bk), 1e-300) for Bk, _ in blocks]),
                                 np.concatenate([bk / max(np.linalg.norm(Bk), 1e-300) for Bk, bk in blocks]),
                                 rtol=MODEL_RTOL)
    theta1 = first.theta
    Kp = next((Kp for kind, _, Kp in problem.perturbations() if kind == "noise"), None)
    dG = None if Kp is None else _gain_map(A, B, np.atleast_2d(Kp), dt) - G
    noise = []
    for i, (Bk, _) in enumerate(blocks):
        # the block's size at the first solution (its own size where that is zero: homogeneous equations)
        size = np.linalg.norm(Bk) * (np.linalg.norm(theta1) or 1.0)
        s = 0.0
        if i == 0 and dG is not None:
            s = float(np.linalg.norm(dG @ theta1))
        elif i == 1 and has_utility and problem.dataset is not None:
            Un = np.asarray(problem.statistics().utility_noise, float)
            if Un.size:
                s = float(np.linalg.norm(Un @ np.r_[theta1[pn:2 * pn + pm], 1.0]))
        noise.append(max(s, NOISE_FLOOR * size, 1e-300))
    W = [1.0 / s for s in noise]
    M = np.vstack([w * Bk for w, (Bk, _) in zip(W, blocks)])
    b = np.concatenate([w * bk for w, (_, bk) in zip(W, blocks)])
    perturbations = []
    if dG is not None:
        D = np.zeros_like(M)
        D[:G.shape[0]] = W[0] * dG
        perturbations.append(D)
    col = np.linalg.norm(M, axis=0)
    lin = solve_with_nullspace(M, b, rtol=MODEL_RTOL, col_scales=np.where(col > 0, col, 1.0),
                               perturbations=perturbations or None)
    scale_open = not has_utility and R_fixed is None
    family = lin.dimension - (1 if scale_open else 0)
    diagnostics = {
        "linear_rank": lin.rank, "unknowns": M.shape[1], "undetermined": int(family),
        "undetermined_from_gain": undetermined_with_cross(n, m),
        "undetermined_formula": undetermined_with_cross(n, m), "linear_residual": lin.residual,
        "normalize": normalize, "cross": cross, "has_utility": has_utility,
        "utility_samples": 0 if not has_utility else problem.statistics().utility_count,
        "block_noise": noise,
    }
    if normalize is None and cross != "minimal" and (family > 0 or scale_open):
        what = (f"a {family}-dimensional family{'' if has_utility else ' and its scale'}" if family > 0
                else "its scale")
        raise NotIdentifiableError(
            f"sdp: not identifiable: with the cross weight N free, any stabilising gain is optimal for some cost "
            f"(the gain alone leaves {undetermined_with_cross(n, m)} directions open up to scale), and the data "
            f"determine the cost only up to {what}; measure the utility on exploratory samples, or pass "
            "cross='minimal' (the member of least ||N||) or normalize='trace', 'priess' or 'fixed' to return one "
            "member", dimension=int(family))

    theta, used, status, solve_seconds = None, None, "lstsq", 0.0
    if mode == "residual":
        pass  # the residual program only, as asked
    elif lin.dimension == 0:
        P, S, R, N = _split(lin.theta, n, m)
        if _block_ratio(S, R, N) >= -1e-10 and np.linalg.eigvalsh(sym(P)).min() >= -1e-10 * max(
                np.abs(np.linalg.eigvalsh(sym(P))).max(), 1e-300) and np.linalg.eigvalsh(sym(R)).min() > 0:
            theta, used, status = lin.theta, "exact", "optimal"
    else:
        problem.progress(1, 3, "cone program over the open directions")
        cp_problem, var = _cone_program(n, m, theta0=lin.theta, basis=lin.basis, rule=rule, cross=cross,
                                        R_fixed=R_fixed, eps=eps, has_utility=has_utility, units=units,
                                        p_cone=False)  # the loop is stable (checked above): P ⪰ 0 holds
        # the least ||N|| is flat along the sphere ||N|| = const: its error is the square root of the solver's
        # gap, so that program runs at Clarabel's tight tolerances (falling back to its defaults)
        status, solve_seconds = solve_problem(cp_problem, o["solver"], o["solver_options"],
                                              settings=None if cross == "minimal" else SDP_CLARABEL_OPTIONS)
        if status in FEASIBLE and var.value is not None:
            th = _polish(np.asarray(var.value, float), lin.theta, lin.basis)
            if _block_ratio(*_split(th, n, m)[1:]) >= -BLOCK_RTOL:
                theta, used = th, "exact"
    if theta is None:
        if mode == "exact":
            raise SolverError("sdp: exact mode infeasible: no solution of the equations has [[S, N], [N', R]] ⪰ 0, "
                              "R ≻ 0, P ⪰ 0 (e.g. a noisy K̂ or ξ); use mode='residual'", status="infeasible")
        problem.progress(2, 3, "residual-mode cone program")
        top = max(np.abs(M).max(), np.finfo(float).tiny)  # the weighted rows near one for the solver
        cp_problem, var = _cone_program(n, m, theta0=None, M=M / top, b=b / top, rule=rule, cross=cross,
                                        R_fixed=R_fixed, eps=eps, has_utility=has_utility, units=units, p_cone=True)
        status, more = solve_problem(cp_problem, o["solver"], o["solver_options"], settings=SDP_CLARABEL_OPTIONS)
        solve_seconds += more
        if status not in FEASIBLE or var.value is None:
            raise SolverError(f"sdp: residual mode failed: {o['solver']} status {status}", status=status)
        theta, used = np.asarray(var.value, float), "residual"
        if family > 0 or scale_open:
            warnings.append(f"the cost is determined only up to a {family}-dimensional family"
                            f"{' and its scale' if scale_open else ''}; the residual program returned one member "
                            f"under {RESIDUAL_RULE[rule]}")
    P, S, R, N = _split(theta, n, m)
    S, R = sym(S), sym(R)
    if R_fixed is not None:
        R = R_fixed.copy()
    elif scale_open:  # the rule in the user's units, exactly (the equations are homogeneous here)
        f = user_rescale(rule, R, units, S)
        P, S, R, N = P * f, S * f, R * f, N * f
    if (family > 0 or scale_open) and used != "residual":  # the residual program's own warning said it
        how = ("has the least ||N|| under " + RESIDUAL_RULE[rule] if cross == "minimal"
               else MEMBER_RULE[rule] + " (with ||N||² added to the norm)")
        what = f"a {family}-dimensional family and its scale" if family > 0 and scale_open else (
            f"a {family}-dimensional family" if family > 0 else "its scale")
        warnings.append(f"the cost is determined only up to {what} (with N free, any stabilising gain is optimal "
                        f"for some cost); returned the member that {how}")
    K, P_lqr = lqr(system, S, R, N=N)
    AK = A - B @ K_hat
    E1, E2 = cross_conditions(A, B, K_hat, P, S, R, N, dt)
    diagnostics.update({
        "mode": used, "solver": "lstsq" if status == "lstsq" else o["solver"], "status": status,
        "solve_seconds": solve_seconds, "min_eigenvalue_ratio": {"block": _block_ratio(S, R, N)},
        "residuals": {"E1": float(np.linalg.norm(E1) / max(np.linalg.norm(R @ K_hat), 1e-300)),
                      "E2": float(np.linalg.norm(E2) / max(np.linalg.norm(S) + np.linalg.norm(AK.T @ P), 1e-300))},
        "gain_error_vs_K_hat": gain_error(K, K_hat), "K_source": "lqr on the recovered cost",
    })
    problem.progress(3, 3, used)
    return IOCResult("sdp", S, R, P_lqr, K, converged=True, iterations=None, warnings=warnings,
                     diagnostics=diagnostics, extras={"accuracy": 1e-8}, N=N)
