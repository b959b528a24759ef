"""Model-free one-shot convex IOC (docs/design.md §3.2).

At the hippocampal iteration's fixed point ``K⁺ = K = K̂`` the off-policy window equation is
linear in ``θ = (P, S, R)`` jointly::

    (1)  <δxx, P> + <Ixx, S> - 2 tr(R K̂ (Ixu + ½ Ixx K̂')) = 0          every window
    (2)  <xx', S> + <uu', R> = ξ                                         every measured utility
    (3)  S ⪰ 0,  R ⪰ εI,  P ⪰ 0                                          (constrained variant)
    (4)  without utility, a scale normalisation: trace(R) = 1 | R ⪰ I | R = R_fixed

Both blocks are posed on their QR reductions (``window_moments(ds).reduced()`` and
``utility_rows(ds).reduced()``), so one small least-squares solve gives the answer the
iteration converges to, at a cost independent of the data length once the moments exist.

(1) holds for every ``(P, S, R)`` satisfying the model-based optimality conditions of the
unknown ``(A, B)``, so without utility the data can at best give a
``(n-m)(n-m+1)/2 + m``-dimensional family (docs/design.md §4). Utility rows remove it.
"""

from __future__ import annotations

import time

import numpy as np

from ..core.linalg import solve_with_nullspace, vech, vech_size
from ..core.riccati import lqr
from ..data.model import matrix_option
from ..equations.bellman import fixed_point_system, fixed_point_utility_rows
from ..equations.identifiability import (
    DATA_RTOL,
    check_persistent_excitation,
    conditioning_warning,
    fixed_point_rank,
    fixed_point_utility_perturbations,
    numerical_rank,
    undetermined_from_gain,
    undetermined_with_cross,
)
from ..equations.influence import BLOCK_LEVERAGE, Influence, gain_influence, least_squares_influence
from ..errors import NotIdentifiableError, SolverError
from ..result import IOCResult
from . import options as opt
from .cone import (
    FEASIBLE,
    MEMBER_RULE,
    PRIESS_RULES,
    RESIDUAL_RULE,
    check_priess,
    check_R_fixed,
    cones_ok,
    cost_variables,
    fixed_R_warning,
    invalid_cost_note,
    member_objective,
    solve_problem,
    split_theta,
    user_factors,
    user_rescale,
)
from .problem import Method

__all__ = ["build_problem", "METHOD"]


def build_problem(M, b, n: int, m: int, *, affine=None, normalize=None, R_fixed=None, eps=1e-8,
                  has_utility=True, discrete=False, units=None, margin=False, cross=False):
    """The CVXPY problem of docs/design.md §3.2 (§3.6 in discrete time, with ``H = B'PB ⪰ 0`` unknown too).

    Parameters
    ----------
    M, b : ndarray
        The scaled least-squares system of (1)–(2) (:func:`ioc.equations.fixed_point_utility_system`).
    affine : (θ₀, N), optional
        Choose one member of the family ``θ₀ + N z`` that the least squares leaves open
        (by the normalisation's objective) instead of minimising the residual of (1)–(2).
    normalize, R_fixed, eps
        As for the sdp method (docs/design.md §3.3).
    units : Scaling, optional
        From the problem's units to the user's: ``trace(R) = 1``, ``R ⪰ I`` and the member rules
        hold in the user's units (without utility up to a common factor, which the caller removes
        with :func:`ioc.methods.cone.user_rescale`).
    margin : bool
        With ``affine``: instead of the member rule, maximise the margin ``t ≤ 0`` of ``S ⪰ t·I``
        (the user's ``I``) — how far the family is from any valid cost.
    cross : bool or "minimal"
        The cost ``x'Sx + 2x'Nu + u'Ru``: ``vec N`` is the last block of ``θ`` and the cone is
        ``[[S, N], [N', R]] ⪰ 0``; ``"minimal"``: the member rule is the least ``||N||``.

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict with ``P``, ``S``, ``R`` (and ``N``)
    """
    import cvxpy as cp

    P, S, R, theta = cost_variables(n, m)
    constraints = [S >> 0, R >> eps * np.eye(m), P >> 0]      # (3)
    variables = {"P": P, "S": S, "R": R}
    if discrete:                                              # H = B'PB ⪰ 0 (docs/design.md §3.6)
        H = variables["H"] = cp.Variable((m, m), symmetric=True, name="H")
        ku, lu = np.triu_indices(m)
        theta = cp.hstack([theta, H[ku, lu]])
        constraints.append(H >> 0)
    block = None
    if cross:                                                 # the whole quadratic form is PSD
        Nx = variables["N"] = cp.Variable((n, m), name="N")
        theta = cp.hstack([theta, cp.vec(Nx, order="C")])     # row-major vec N
        block = len(constraints)
        constraints.append(cp.bmat([[S, Nx], [Nx.T, R]]) >> 0)
    residual = M @ theta - b                                  # (1) windows and (2) utility rows, stacked
    Ws, Wr = user_factors(units, n, m)                        # the user's S = Ws ⊙ S, R = Wr ⊙ R (up to scale)
    I_S, I_R = np.diag(1 / np.diag(Ws)), np.diag(1 / np.diag(Wr))  # the user's I in these units (up to scale)
    if not has_utility:  # homogeneous: any common scale will do; the largest entry one keeps the cone program near 1
        top = max(I_S.max(), I_R.max())
        I_S, I_R = I_S / top, I_R / top
    alpha = None
    if normalize == "fixed":                                  # (4) R = R_fixed
        constraints.append(R == R_fixed)
    elif normalize in PRIESS_RULES:                           # (4) R ⪰ I (+ condition-number bound α)
        if not has_utility:
            constraints.append(R >> I_R)
            if normalize == "priess" and not margin:          # Priess et al.'s S ⪰ I (the margin program
                constraints.append(S >> I_S)                  # tests any valid cost instead)
        if affine is not None:
            alpha = cp.Variable(name="alpha")
            constraints += [S << alpha * I_S, R << alpha * I_R]
    elif not has_utility:                                     # (4) trace(R) = 1 (the user's R)
        constraints.append(cp.sum(cp.multiply(cp.diag(R), np.diag(Wr))) == 1)
    if affine is None:
        objective = cp.sum_squares(residual)
    else:
        theta0, N = affine
        z = variables["z"] = cp.Variable(N.shape[1], name="z")
        constraints.append(theta == theta0 + N @ z)
        objective = member_objective(normalize, alpha, S, R, (Ws, Wr))
        if cross == "minimal":
            objective = cp.sum_squares(cp.multiply(variables["N"], np.sqrt(Ws.diagonal()[:, None] * Wr.diagonal())))
        elif cross:
            objective = objective + cp.sum_squares(cp.multiply(variables["N"],
                                                               np.sqrt(Ws.diagonal()[:, None] * Wr.diagonal())))
        if margin:
            t = variables["margin"] = cp.Variable(name="margin")
            constraints[0] = S >> t * I_S
            if block is not None:
                constraints[block] = cp.bmat([[S - t * I_S, Nx], [Nx.T, R]]) >> 0
            constraints.append(t <= 0)
            objective = -t
    return cp.Problem(cp.Minimize(objective), constraints), variables


def _theta_value(var, discrete):
    """``[vech P, vech S, vech R (, vech H) (, vec N)]`` of a solved CVXPY problem."""
    parts = [vech(np.asarray(var[k].value, float)) for k in ("P", "S", "R")]
    if discrete:
        parts.append(vech(np.asarray(var["H"].value, float)))
    if "N" in var:
        parts.append(np.asarray(var["N"].value, float).ravel())
    return np.concatenate(parts)


def _cross_of(theta, n, m, cross):
    """``N`` (n, m) from the last block of ``θ`` (None without a cross term)."""
    return theta[theta.size - n * m:].reshape(n, m).copy() if cross else None


def _block_ok(S, R, N, rtol):
    """Whether ``[[S, N], [N', R]] ⪰ 0`` to within ``rtol`` of its size (the cone of a cost with a cross term)."""
    W = np.block([[S, N], [N.T, R]])
    w = np.linalg.eigvalsh((W + W.T) / 2)
    return bool(w.min() >= -rtol * max(np.abs(w).max(), np.finfo(float).tiny))


def _margin_member(problem, M, b, n, m, theta0, N, rule, R_fixed, eps, has_utility, discrete, units, o,
                   condition=1.0, cross=False):
    """``(beyond, θ, t)``: whether the family ``θ₀ + N z`` is farther from every valid cost than the data's
    error explains, and its member of the largest margin (None when the program has no answer).

    The margin program (``S ⪰ t·I`` with the largest ``t ≤ 0``) measures how far; noise and
    quadrature error move a family whose costs lie on the boundary of the cone (a singular true
    ``S``) out of it by up to their relative size times the system's ``condition``, so only a margin
    beyond that (at most 10 %) says that no cost gives the expert's gain.
    """
    cp_problem, var = build_problem(M, b, n, m, affine=(theta0, N), normalize=rule, R_fixed=R_fixed, eps=eps,
                                    has_utility=has_utility, discrete=discrete, units=units, margin=True,
                                    cross=cross)
    try:
        status, _ = solve_problem(cp_problem, o["solver"], o["solver_options"], method="oneshot")
    except SolverError:
        return False, None, None
    t = var["margin"].value
    if status not in FEASIBLE or t is None:
        return False, None, None
    S = np.asarray(var["S"].value, float)
    size = max(np.abs(np.linalg.eigvalsh(S)).max(), np.finfo(float).tiny)
    allowed = min(0.1, max(1e-6, 10 * _data_error(problem) * condition))
    beyond = bool(-float(t) > allowed * size)
    return beyond, None if beyond else theta0 + N @ np.asarray(var["z"].value, float), -float(t) / size


def _data_error(problem) -> float:
    """Relative error of the window rows (noise and quadrature): scales the conditioning warnings."""
    noise = problem.relative_noise()
    return max(noise["windows"] + noise["quadrature"], np.finfo(float).eps)


def _solve(problem) -> IOCResult:
    """Model-free one-shot IOC: one least-squares solve at the paper's fixed point (docs/design.md §3.2).

    ``mode``: ``"exact"`` plain least squares (a result outside the cones raises
    :class:`SolverError`); ``"residual"`` the CVXPY problem with ``S ⪰ 0, R ⪰ εI, P ⪰ 0`` (for
    noisy data); ``"auto"`` least squares, falling back to the constrained problem (with a
    warning) when its answer is not a valid cost. ``utility_weight="auto"``: two-step weighted
    least squares — solve with weight 1, then weight each block by the inverse of its RMS residual
    per original row (capped at a ratio of 1e6), so that exact utility rows are not pulled by the
    quadrature error of the window equations, and noisy ones do not dominate accurate windows.
    """
    o = opt.resolve_normalization(dict(problem.options), "oneshot")
    cross = o.get("cross") or False
    constrained = {"auto": "auto", "exact": False, "residual": True}[o["mode"]]
    normalize, utility_weight, eps, rtol = o["normalize"], o["utility_weight"], o["eps"], DATA_RTOL
    dataset, system = problem.dataset, problem.system
    n, m = dataset.n, dataset.m
    discrete = problem.dt is not None
    R_fixed = None if o["R_fixed"] is None else check_R_fixed(matrix_option(o["R_fixed"], "R_fixed", m), "oneshot")
    warnings = [w for w in (fixed_R_warning(m) if R_fixed is not None else None,) if w]
    problem.progress(0, 3, "moments")
    K_hat = problem.gain()
    t_m = time.perf_counter()
    st = problem.statistics()
    Rf = problem.reduced_moments()
    Ru = problem.reduced_cross_utility() if cross else problem.reduced_utility()
    moments_seconds = time.perf_counter() - t_m
    # a certificate's refit takes the fit's rank decisions (Problem.ranks): the statistics it repeats the fit
    # on are the fit's with part of a group moved, so the identifiable directions are the fit's. Deciding
    # them against the data's noise again was most of a refit's time (six SVDs, four noise projections).
    decided = problem.ranks if problem.answer_only and problem.ranks is not None else None
    ranks = {"columns": None, "lin": []}
    if decided is not None:
        pe = None  # the fit's regressor passed the persistent-excitation test, and the refit's directions are its
    else:
        pe = check_persistent_excitation(st.has_probe, Rf, K_hat, "oneshot",
                                         noise=problem.relative_noise()["windows"])
        warnings += [w for w in (pe.warning("oneshot", data_error=_data_error(problem)),) if w]
    # a certificate's refit reads S and R alone: the diagnostics' fixed-point rank report is left out (the
    # conditioning below stays: the margin member reads it)
    fp = None if problem.answer_only else fixed_point_rank(Rf, K_hat, rtol=rtol,
                                                           perturbations=[st.windows_noise, st.windows_quad])
    has_utility = Ru is not None
    problem.progress(1, 3, "least squares")

    def noise_of(weight, needed=False):
        """What the data's noise and quadrature error do to the system at this weight (the rank's floor)."""
        if decided is not None and not needed or problem.keep_weak:  # the ranks are the fit's, or kept as for
            return None                                                  # noise-free data: nothing reads the noise
        perturbed = problem.perturbations()
        return fixed_point_utility_perturbations(st, K_hat, [Kp for kind, _, Kp in perturbed if kind == "noise"],
                                                 (wn, un), weight, has_utility, bool(cross))

    def solve_ls(M, b, col_scales, dM, weight):
        """The least squares at the fit's rank decision where a refit has one, else decided against ``dM``."""
        i = len(ranks["lin"])
        given = decided["lin"][i] if decided is not None and i < len(decided["lin"]) else None
        if given is None and dM is None and decided is not None:  # a solve the fit did not make
            dM = noise_of(weight, needed=True)
        lin = solve_with_nullspace(M, b, rtol=rtol, col_scales=col_scales, perturbations=dM, rank=given)
        ranks["lin"].append(lin.rank)
        return lin

    # (1)–(2) as one scaled least-squares system and its null space (blocks scaled to unit size;
    # a numeric utility_weight is relative to plain stacking of the two blocks).
    system_at = fixed_point_utility_rows(Rf, Ru, K_hat, bool(cross))  # the system at any utility weight
    M, b, col_scales, (wn, un) = system_at(1.0)
    weight = 1.0
    if utility_weight != "auto" and has_utility:
        weight = float(utility_weight) * un / wn
        M, b, col_scales, _ = system_at(weight)
    dM = noise_of(weight)
    if decided is not None and decided.get("columns") == M.shape[1]:
        rank = decided["rank"]
    else:
        if decided is not None:  # the fit's decisions are of another system (a cross term): decide afresh
            decided = None
            dM = noise_of(weight)
        rank, sv, _ = numerical_rank(M, rtol=rtol, scales=col_scales, perturbations=dM)
    ranks.update(columns=M.shape[1], rank=rank)
    # directions (1) can never fix (with N free, any stabilising gain is optimal for some cost)
    structural = (undetermined_with_cross(n, m) if cross else undetermined_from_gain(n, m)) + 1
    if has_utility:
        open_dirs = M.shape[1] - rank
        family = open_dirs
    else:
        open_dirs = max(structural, M.shape[1] - rank)
        family = open_dirs - 1  # less the scale, which the normalisation fixes
    diagnostics = {
        "windows": st.windows.count, "window": st.window, "quadrature": st.rule, "utility_samples": st.utility_count,
        "persistent_excitation": None if pe is None else pe.as_dict(),
        "fixed_point_rank": None if fp is None else fp.as_dict(),
        "combined_rank": {"rank": rank, "needed": M.shape[1]}, "undetermined": int(family),
        "undetermined_formula": undetermined_with_cross(n, m) if cross else undetermined_from_gain(n, m),
        "normalize": normalize, "cross": cross,
        "moments_seconds": moments_seconds,
    }
    # Without a rule, a family (or, without utility, the scale) left open is refused — once a member is
    # known to exist: a gain that no cost explains is not a question of measuring more.
    undetermined = normalize is None and cross != "minimal" and (family > 0 or not has_utility)
    rule = normalize or "trace"  # the member tried (and, for a gain no cost explains, returned)
    units = problem.scaling      # the rules hold in the user's units

    def refuse():
        what = (f"the window and utility equations leave {open_dirs} of {M.shape[1]} directions open"
                if has_utility else "no utility is measured, and the window equations leave "
                f"{open_dirs} of {M.shape[1]} directions open, one of them the scale")
        what = f"a {family}-dimensional family ({what})" if family > 0 else "its scale (no utility is measured)"
        raise NotIdentifiableError(
            f"oneshot: not identifiable: the data determine the cost only up to {what}; measure the utility, or "
            "pass normalize='trace', 'priess' or 'fixed'" + (" (or cross='minimal')" if cross else "")
            + " to return one member", dimension=int(family))

    if undetermined and family > 0 and constrained is False:
        refuse()  # the exact mode has no cone program to test the family for a member
    # without utility the scale is free: a fixed R of unit size, rescaled onto the user's afterwards
    R_solve = R_fixed if (R_fixed is None or has_utility) else R_fixed / np.linalg.norm(R_fixed)

    lin = solve_ls(M, b, col_scales, dM, weight)
    if has_utility and lin.dimension == 0 and utility_weight == "auto":
        # Two-step weighting by each block's residual level (per original row).
        pw = Rf.shape[0]
        r = M @ lin.theta - b
        sw = np.linalg.norm(r[:pw]) / np.sqrt(max(st.windows.count, 1))
        su = np.linalg.norm(r[pw:]) / np.sqrt(max(st.utility_count, 1))
        factor = float(np.clip(sw / su, 1e-6, 1e6)) if su > 0 else 1e6
        weight = factor
        M, b, col_scales, _ = system_at(weight)
        dM = noise_of(weight)  # the same decision after the reweighting, against its own noise
        lin = solve_ls(M, b, col_scales, dM, weight)
        if lin.dimension:
            raise NotIdentifiableError(
                f"oneshot: not identifiable: after weighting the utility rows against the window equations, "
                f"the noise of the data leaves {lin.dimension} of {M.shape[1]} directions undetermined; measure the "
                "utility on more (or better-excited) samples, or lower the noise", dimension=int(lin.dimension))
    diagnostics["utility_weight"] = weight * wn / un if has_utility else None  # relative to plain stacking
    if decided is not None:  # a refit's answer alone: the conditioning is the fit's (the margin member reads it)
        diagnostics["condition"] = decided["condition"]
    else:
        rank_w, sv_w, _ = numerical_rank(M, rtol=rtol, scales=col_scales, perturbations=dM)
        diagnostics["condition"], note = conditioning_warning(
            "oneshot", "least-squares system (windows and utility)", sv_w, rank_w, limit=0.01 / _data_error(problem))
        if note:
            warnings.append(note)
    ranks["condition"] = diagnostics["condition"]
    used, status, solver_name, solve_seconds = None, "optimal", "lstsq", 0.0
    not_optimal = False  # proved: no cost in the cones solves the equations
    face_rtol = 0.0      # the margin member's shortfall from the cone (within the data's error)
    P = S = R = None
    eps_R = eps
    free_cost = None  # the plain least squares' (S, R) where a constrained answer replaces it
    if has_utility and lin.dimension == 0:
        theta_sol = lin.theta
        P, S, R = split_theta(lin.theta, n, m)
        free_cost = (S, R)
        eps_R = eps * max(np.abs(np.linalg.eigvalsh(R)).max(), 1e-300)
    else:
        # Homogeneous or rank-deficient: the open directions are the trailing right singular vectors.
        _, _, Vt = np.linalg.svd(M / np.where(col_scales > 0, col_scales, 1.0)[None, :])
        N = Vt[M.shape[1] - open_dirs:].T / np.where(col_scales > 0, col_scales, 1.0)[:, None]
        N = N / np.linalg.norm(N, axis=0)[None, :]
        theta0 = lin.theta if has_utility else np.zeros(M.shape[1])
        if family == 0 and not has_utility:
            # One direction: the normalisation fixes its scale (and sign).
            v = N[:, 0] * np.sign(np.trace(split_theta(N[:, 0], n, m)[2]))
            Rn = split_theta(v, n, m)[2]
            c = R_fixed[0, 0] / Rn[0, 0] if rule == "fixed" else user_rescale(rule, Rn, units,
                                                                              split_theta(v, n, m)[1])
            theta_sol = c * v
            P, S, R = split_theta(theta_sol, n, m)
        elif constrained is not False:
            problem.progress(2, 3, "cone program over the open directions")
            cp_problem, var = build_problem(M, b, n, m, affine=(theta0, N), normalize=rule, R_fixed=R_solve, eps=eps,
                                            has_utility=has_utility, discrete=discrete, units=units, cross=cross)
            lmi = rule == "priess" and not has_utility  # Priess et al.'s S ⪰ I is in the member program
            try:
                status, solve_seconds = solve_problem(cp_problem, o["solver"], o["solver_options"], method="oneshot")
            except SolverError as exc:  # Clarabel fails, rather than reports, on a feasible set without interior
                if getattr(exc, "status", None) != "solver_error":
                    raise
                status = "solver_error"  # as sdp: the margin program decides
            solver_name = o["solver"]
            if status in FEASIBLE:
                theta_sol = theta0 + N @ np.asarray(var["z"].value, float)
                P, S, R = split_theta(theta_sol, n, m)
                used = "selected"
            else:
                # the member program stalls (or reports infeasible) where the family touches the cone only
                # on its boundary — a singular true S, moved out by the data's error: the margin decides
                beyond, member, shortfall = _margin_member(problem, M, b, n, m, theta0, N, rule, R_solve, eps,
                                                           has_utility, discrete, units, o, diagnostics["condition"],
                                                           cross)
                if member is not None:
                    theta_sol = member
                    P, S, R = split_theta(theta_sol, n, m)
                    used = "selected"
                    if lmi:  # a valid cost exists, but the LMI gave none: which is a singular S, or a stalled solve
                        check_priess(S, R, units, "oneshot")
                        raise SolverError(f"oneshot: the cone program of Priess et al.'s LMI stopped with status "
                                          f"{status}, although costs with S ≻ 0 give K̂; use normalize='trace' or "
                                          "'priess-relaxed'", status=status)
                    face_rtol = 2 * shortfall  # its S is clipped onto the cone by that much at most
                    warnings.append(f"the member program stopped with status {status}: the costs that give K̂ "
                                    "lie on the boundary of S ⪰ 0 (to within the data's error); returned the one "
                                    "with the largest margin")
                elif undetermined and not beyond:
                    refuse()  # no answer either way
                else:
                    not_optimal = beyond
                    warnings.append("no member of the family lies inside the cones S ⪰ 0, R ≻ 0, P ⪰ 0"
                                    + (": K̂ is not optimal for any cost" if beyond else f" (status {status})")
                                    + "; solved the constrained least squares instead")
                    constrained = True
        else:
            raise SolverError("oneshot: choosing a member of the undetermined family needs the cone program; "
                              "use mode='auto' or 'residual'", status="needs_cone_program")

    if P is not None:
        # Quadrature-limited data: a true S on the cone's boundary (singular) comes back with
        # eigenvalues of about -1e-7 relative; those are clipped, not treated as invalid.
        P, S, R, ok, eig = cones_ok(P, S, R, max(rtol, 1e-8, face_rtol))
        if ok and cross:  # the cone of a cost with a cross term is the whole block's
            ok = _block_ok(S, R, _cross_of(theta_sol, n, m, cross), max(rtol, 1e-8, face_rtol))
        diagnostics["min_eigenvalue_ratio"] = eig
        if used is None:
            used = "lstsq"
        if not ok:
            note = invalid_cost_note("the least-squares estimate", eig)
            if constrained is False:
                raise SolverError(f"oneshot: {note}; use mode='residual'", status="invalid_cost")
            if used == "lstsq" and not has_utility:  # the one direction the equations leave: no cost gives K̂
                note += ": K̂ is not optimal for any cost"
                not_optimal = True
            warnings.append(f"{note}; solved the constrained problem (S ⪰ 0, R ≻ 0, P ⪰ 0) instead")
            P = None
        elif undetermined:
            refuse()  # a member exists, and the data do not say which
    if P is None or constrained is True and used == "lstsq":
        problem.progress(2, 3, "constrained least squares")
        cp_problem, var = build_problem(M, b, n, m, normalize=rule if not has_utility else normalize,
                                        R_fixed=R_solve, eps=eps_R, has_utility=has_utility, discrete=discrete,
                                        units=units, cross=bool(cross))
        status, solve_seconds = solve_problem(cp_problem, o["solver"], o["solver_options"], method="oneshot")
        solver_name = o["solver"]
        if status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"oneshot: the constrained problem failed: {solver_name} status {status}",
                              status=status)
        if status == "optimal_inaccurate":
            warnings.append(f"{solver_name} reported optimal_inaccurate")
        theta_sol = _theta_value(var, discrete)
        P, S, R = (np.asarray(var[k].value, float) for k in ("P", "S", "R"))
        P, S, R, ok, eig = cones_ok(P, S, R, 1e-6)
        if ok and cross:
            ok = _block_ok(S, R, _cross_of(theta_sol, n, m, cross), 1e-6)
        diagnostics["min_eigenvalue_ratio"] = eig
        if not ok:
            raise SolverError(f"oneshot: the constrained problem returned a point outside the cones ({eig})",
                              status="inaccurate")
        used = "constrained"

    if not has_utility:
        # The rule in the user's units, exactly: the equations are homogeneous here, so a multiple of
        # the whole cost (and of H) solves them as well and gives the same gain.
        if rule == "priess" and not not_optimal:
            check_priess(S, R, units, "oneshot")
        f = (float(np.trace(R_fixed) / np.trace(R)) if rule == "fixed" and np.trace(R) > 0
             else user_rescale(rule, R, units, S))
        P, S, R, theta_sol = P * f, S * f, R * f, theta_sol * f
    if normalize == "fixed":
        mismatch = np.linalg.norm(R - R_fixed) / np.linalg.norm(R_fixed)
        diagnostics["R_fixed_mismatch"] = float(mismatch)
        if mismatch > 1e-6:  # without utility only the scale was free; the rest must agree
            raise SolverError(f"oneshot: no cost with R = R_fixed reproduces the data (relative mismatch "
                              f"{mismatch:.1e}); a fixed R is a restriction when m > 1 — use normalize='trace' "
                              "or 'priess'", status="infeasible")
        R = R_fixed.copy()  # imposed; drop the solver's rounding
    scale_open = "" if has_utility or normalize == "fixed" else "and its scale "
    if not_optimal:  # no cost gives K̂: there is no family, only the nearest cost under the rule
        if scale_open or family > 0:
            warnings.append(f"returned the cost that minimises the residuals under {RESIDUAL_RULE[rule]}")
    elif family > 0 or scale_open:
        what = f"a {family}-dimensional family {scale_open}" if family > 0 else "its scale "
        how = MEMBER_RULE[rule] if used in ("selected", "lstsq") else \
            f"minimises the residuals under {RESIDUAL_RULE[rule]}"
        if cross == "minimal" and used == "selected":
            how = f"has the least ||N|| under {RESIDUAL_RULE[rule]} (in the data's units)"
        elif cross and used == "selected":
            how += " (with ||N||² added to the norm)"
        warnings.append(f"the cost is determined only up to {what.rstrip()}; returned the member that {how}")
    theta = np.concatenate([vech(P), vech(S), vech(R)])
    if discrete or cross:  # H and N from the solution they came with (the least squares or the cone program)
        theta = np.concatenate([theta, theta_sol[theta.size:]])
    N_out = _cross_of(theta, n, m, cross)
    res = M @ theta - b
    pw = Rf.shape[0]
    diagnostics["residuals"] = {
        "windows": float(np.linalg.norm(res[:pw])),
        "utility": float(np.linalg.norm(res[pw:])) if has_utility else None,
    }
    if system is not None and problem.answer_only:  # a certificate's refit reads S and R alone
        K, P_out = None, P
    elif system is not None:
        K, P_out = lqr(system, S, R, N=N_out)
        diagnostics["K_source"] = "lqr on the recovered cost (system known)"
        diagnostics["P_source"] = "lqr"
    else:
        K, P_out = K_hat, P
        diagnostics["K_source"] = "estimated expert gain K̂ (no system; the fixed point has K = K̂)"
        diagnostics["P_source"] = "least squares"
    diagnostics.update({"mode": used, "solver": solver_name, "status": status, "solve_seconds": solve_seconds,
                        "pe_rank": None if pe is None else pe.rank})
    problem.progress(3, 3, used)
    extras = {"least_squares": {"M": M, "b": b, "theta": theta, "K_hat": K_hat, "weight": weight, "wn": wn,
                                "un": un}, "ranks": ranks}
    if free_cost is not None and used != "lstsq":
        extras["free_cost"] = free_cost
    return IOCResult("oneshot", S, R, P_out, K, converged=True, iterations=None, warnings=warnings,
                     diagnostics=diagnostics, extras=extras, N=N_out)


def _influence(problem, result, leverage: float = BLOCK_LEVERAGE):
    """Per-block influence of the one-shot least squares, with its dependence on ``K̂`` (docs/design.md §8).

    Every block's residual (of the window and utility rows, and of the gain regression) is
    corrected for its leverage: ``(I - H_bb)^-leverage``, by default as the block jackknife would
    (CR3, :data:`BLOCK_LEVERAGE`; the stated precision takes CR2, ``PRECISION_LEVERAGE``).
    """

    if result.N is not None:
        raise NotIdentifiableError("oneshot: the linearized influence of a fit with a cross term is not "
                                   "implemented; use uncertainty='bootstrap'")
    ls = result.extras["least_squares"]
    st = problem.statistics()
    n, m = problem.n, problem.m
    pn, pm = vech_size(n), vech_size(m)
    K = ls["K_hat"]
    discrete = problem.dt is not None
    C = fixed_point_system(K, discrete)
    wn, un, w = ls["wn"], ls["un"], ls["weight"]
    M, b, theta = ls["M"], ls["b"], ls["theta"]
    p = M.shape[1]

    def utility_rows(Ru):
        rows = np.zeros((Ru.shape[0], p))
        rows[:, pn:2 * pn + pm] = Ru[:, :-1] * (w / un if un else 0.0)
        return rows, -Ru[:, -1] * (w / un if un else 0.0)

    blocks = []
    for Rw, Ru in zip(st.windows.blocks, st.utility.blocks):
        Mu, bu = utility_rows(Ru) if (un and Ru.shape[0]) else (np.zeros((0, p)), np.zeros(0))
        blocks.append((np.vstack([Rw @ C / wn, Mu]), np.concatenate([np.zeros(Rw.shape[0]), bu])))
    Rf = st.windows.total
    rw = M.shape[0] if un is None else Rf.shape[0]
    r = b - M @ theta
    eps = 1e-3 * max(np.linalg.norm(K), 1e-12)

    def dM_dK(delta):
        D = delta.reshape(m, n) * eps
        dC = (fixed_point_system(K + D, discrete) - fixed_point_system(K - D, discrete)) / (2 * eps)  # exact: quadratic
        dMw = Rf @ dC / wn
        dMtheta = np.concatenate([dMw @ theta, np.zeros(M.shape[0] - rw)])
        return dMtheta, dMw.T @ r[:rw]

    gain_if = (gain_influence(st, K, leverage=leverage) if problem.options.get("gain") is None
               else np.zeros((st.blocks, m * n)))
    IF = least_squares_influence(M, theta, blocks, dM_dK, gain_if, r, leverage=leverage)
    # without a system the result's K is K̂ and its P the least squares' own (with one, both are the
    # Riccati solution at (S, R): ioc.uncertainty differentiates it)
    own = problem.system is None
    kind = "CR3, the block jackknife of the least squares" if leverage == 1 else f"leverage power {leverage:g}"
    return Influence(IF[:, pn:2 * pn + pm], gain_if, f"cluster sandwich ({kind}) of the one-shot least squares "
                     "over blocks", parameters=0,
                     K=gain_if if own else None, P=IF[:, :pn] if own else None)


UTILITY_WEIGHT = opt.UTILITY_WEIGHT.default_to("auto")

METHOD = Method(
    "oneshot", "model-free one-shot convex IOC at the paper's fixed point", model_based=False, needs_probe=True,
    options=(opt.WINDOW, opt.GAIN_ESTIMATOR, opt.GAIN, opt.MODE, opt.NORMALIZE, opt.R_FIXED, opt.SOLVER,
             opt.SOLVER_OPTIONS, UTILITY_WEIGHT, opt.EPS, opt.CROSS),
    solve=_solve, discrete=True, equations=("fixed-point", "utility"), influence=_influence)
