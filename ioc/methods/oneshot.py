"""Model-free one-shot convex IOC (DESIGN §3.2).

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
``(n-m)(n-m+1)/2 + m``-dimensional family (DESIGN §4). Utility rows remove it.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError, NotIdentifiableError, SolverError
from ..gain import estimate_gain
from ..identifiability import (
    DATA_RTOL,
    check_persistent_excitation,
    conditioning_warning,
    fixed_point_rank,
    fixed_point_utility_system,
    numerical_rank,
    solve_with_nullspace,
    undetermined_from_gain,
)
from ..linalg import vech
from ..lqr import lqr
from ..model import LinearSystem
from ..moments import DEFAULT_WINDOW, utility_rows, window_moments
from ..normalize import normalized
from ..result import IOCResult
from .sdp import (
    MEMBER_RULE,
    NORMALIZATIONS,
    RESIDUAL_RULE,
    _cones_ok,
    _parse_R_fixed,
    cost_variables,
    member_objective,
    solve_problem,
    split_theta,
)

__all__ = ["fit_oneshot", "cli_kwargs", "build_problem"]


def build_problem(M, b, n: int, m: int, *, affine=None, normalize=None, R_fixed=None, eps=1e-8,
                  has_utility=True):
    """The CVXPY problem of DESIGN §3.2.

    Parameters
    ----------
    M, b : ndarray
        The scaled least-squares system of (1)–(2) (:func:`ioc.identifiability.fixed_point_utility_system`).
    affine : (θ₀, N), optional
        Choose one member of the family ``θ₀ + N z`` that the least squares leaves open
        (by the normalisation's objective) instead of minimising the residual of (1)–(2).
    normalize, R_fixed, eps
        As in :func:`ioc.methods.sdp.fit_sdp`.

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict with ``P``, ``S``, ``R``
    """
    import cvxpy as cp

    P, S, R, theta = cost_variables(n, m)
    residual = M @ theta - b                                  # (1) windows and (2) utility rows, stacked
    constraints = [S >> 0, R >> eps * np.eye(m), P >> 0]      # (3)
    variables = {"P": P, "S": S, "R": R}
    alpha = None
    if normalize == "fixed":                                  # (4) R = R_fixed
        constraints.append(R == R_fixed)
    elif normalize == "priess":                               # (4) R ⪰ I (+ condition-number bound α)
        if not has_utility:
            constraints.append(R >> np.eye(m))
        if affine is not None:
            alpha = cp.Variable(name="alpha")
            constraints += [S << alpha * np.eye(n), R << alpha * np.eye(m)]
    elif not has_utility:                                     # (4) trace(R) = 1
        constraints.append(cp.trace(R) == 1)
    if affine is None:
        objective = cp.sum_squares(residual)
    else:
        theta0, N = affine
        z = variables["z"] = cp.Variable(N.shape[1], name="z")
        constraints.append(theta == theta0 + N @ z)
        objective = member_objective(normalize, alpha, S, R)
    return cp.Problem(cp.Minimize(objective), constraints), variables


@normalized
def fit_oneshot(dataset, system=None, *, callback=None, window: int = DEFAULT_WINDOW, gain_estimator: str = "ls",
                constrained="auto", normalize=None, R_fixed=None, solver=None, solver_options=None,
                utility_weight="auto", eps: float = 1e-8, rtol: float = DATA_RTOL) -> IOCResult:
    """Model-free one-shot IOC: one least-squares solve at the paper's fixed point (DESIGN §3.2).

    Parameters
    ----------
    dataset : Dataset
        Needs an exploratory trajectory (known probe) for persistent excitation.
    system : optional
        Not used for the fit; when known (here or ``dataset.system``) the returned ``K`` and
        ``P`` come from ``lqr`` on the recovered cost, else ``K`` is the estimated ``K̂``
        (the fixed point has ``K = K̂``) and ``P`` the least-squares estimate.
    window : int
        Moment window (sample intervals).
    gain_estimator : {"ls", "tls"}
    constrained : {"auto", True, False}
        ``False``: plain least squares (a result outside the cones raises
        :class:`SolverError`). ``True``: the CVXPY problem with ``S ⪰ 0, R ⪰ εI, P ⪰ 0``
        (for noisy data). ``"auto"``: least squares, falling back to the constrained problem
        (with a warning) when its answer is not a valid cost.
    normalize : {None, "trace", "priess", "fixed"}
        As for :func:`ioc.methods.sdp.fit_sdp`: needed when the data leave a family open.
    R_fixed : array_like, optional
    solver, solver_options
        CVXPY solver (default Clarabel) and options.
    utility_weight : float or "auto"
        Relative weight of the utility block against the window block (both scaled to unit
        size first). ``"auto"``: two-step weighted least squares — solve with weight 1, then
        weight each block by the inverse of its RMS residual per original row (capped at a
        ratio of 1e6), so that exact utility rows are not pulled by the quadrature error of
        the window equations, and noisy ones do not dominate accurate windows.
    eps : float
        ``R ⪰ εI`` relative to the scale of ``R``.
    rtol : float
        Relative singular-value threshold (quadrature-limited data: 1e-6).

    Returns
    -------
    IOCResult

    Raises
    ------
    NotPersistentlyExcitingError
        No probe / rank-deficient regressor (exit 3).
    NotIdentifiableError
        The data leave a family of costs and no normalisation was requested (exit 3).
    SolverError
        The constrained problem failed, or plain least squares gave an invalid cost.
    """
    t0 = time.perf_counter()
    if constrained not in ("auto", True, False):
        raise InputError(f"oneshot: constrained must be 'auto', True or False, got {constrained!r}")
    if R_fixed is not None and normalize is None:
        normalize = "fixed"
    if normalize not in NORMALIZATIONS:
        raise InputError(f"oneshot: normalize must be 'trace', 'priess' or 'fixed', got {normalize!r}")
    if utility_weight != "auto" and (not isinstance(utility_weight, (int, float)) or utility_weight <= 0
                                     or not np.isfinite(utility_weight)):
        raise InputError(f"oneshot: utility_weight must be a positive number, got {utility_weight!r}")
    system = LinearSystem.coerce(system)
    if system is None:
        system = dataset.system
    n, m = dataset.n, dataset.m
    if normalize == "fixed":
        if R_fixed is None:
            raise InputError("oneshot: normalize='fixed' needs R_fixed")
        R_fixed = _parse_R_fixed(R_fixed, m)
    warnings = []
    if normalize == "fixed" and m > 1:
        warnings.append("a fixed R is a restriction, not a normalisation, when m > 1 "
                        "(R = I forces K̂B to be symmetric); the answer may not exist or may be biased")
    if callback:
        callback(0, 3, "moments")
    K_hat = estimate_gain(dataset, gain_estimator)
    t_m = time.perf_counter()
    wm = window_moments(dataset, window)
    Rf = wm.reduced()
    rows = utility_rows(dataset)
    Ru = rows.reduced() if rows.count else None
    moments_seconds = time.perf_counter() - t_m
    pe = check_persistent_excitation(dataset, Rf, K_hat, "oneshot")
    warnings += [w for w in (pe.warning("oneshot"),) if w]
    fp = fixed_point_rank(Rf, K_hat, rtol=rtol)
    has_utility = Ru is not None
    if callback:
        callback(1, 3, "least squares")

    # (1)–(2) as one scaled least-squares system and its null space.
    weight = 1.0 if utility_weight == "auto" else float(utility_weight)
    M, b, col_scales = fixed_point_utility_system(Rf, Ru, K_hat, weight)
    rank, sv, _ = numerical_rank(M, rtol=rtol, scales=col_scales)
    structural = undetermined_from_gain(n, m) + 1  # directions (1) can never fix
    if has_utility:
        open_dirs = M.shape[1] - rank
        family = open_dirs
    else:
        open_dirs = max(structural, M.shape[1] - rank)
        family = open_dirs - 1  # less the scale, which the normalisation fixes
    diagnostics = {
        "windows": wm.count, "window": wm.window, "quadrature": wm.rule, "utility_samples": rows.count,
        "persistent_excitation": pe.as_dict(), "fixed_point_rank": fp.as_dict(),
        "combined_rank": {"rank": rank, "needed": M.shape[1]}, "undetermined": int(family),
        "undetermined_formula": undetermined_from_gain(n, m), "normalize": normalize,
        "moments_seconds": moments_seconds,
    }
    if family > 0 and normalize is None:
        what = ("the window and utility equations leave " f"{open_dirs} of {M.shape[1]} directions open"
                if has_utility else "no utility is measured, and the window equations always leave the "
                f"{structural} directions of the optimality conditions open (one of them the scale)")
        raise NotIdentifiableError(
            f"oneshot: not identifiable: the data determine the cost only up to a {family}-dimensional family "
            f"({what}); measure the utility, or pass normalize='trace', 'priess' or 'fixed' to return one member",
            dimension=int(family))

    lin = solve_with_nullspace(M, b, rtol=rtol, col_scales=col_scales)
    if has_utility and lin.dimension == 0 and utility_weight == "auto":
        # Two-step weighting by each block's residual level (per original row).
        pw = Rf.shape[0]
        r = M @ lin.theta - b
        sw = np.linalg.norm(r[:pw]) / np.sqrt(max(wm.count, 1))
        su = np.linalg.norm(r[pw:]) / np.sqrt(max(rows.count, 1))
        factor = float(np.clip(sw / su, 1e-6, 1e6)) if su > 0 else 1e6
        weight = factor
        M, b, col_scales = fixed_point_utility_system(Rf, Ru, K_hat, weight)
        lin = solve_with_nullspace(M, b, rtol=rtol, col_scales=col_scales)
    diagnostics["utility_weight"] = weight
    rank_w, sv_w, _ = numerical_rank(M, rtol=rtol, scales=col_scales)
    diagnostics["condition"], note = conditioning_warning("oneshot", "least-squares system (windows and utility)",
                                                          sv_w, rank_w)
    if note:
        warnings.append(note)
    used, status, solver_name, solve_seconds = None, "optimal", "lstsq", 0.0
    P = S = R = None
    eps_R = eps
    if has_utility and lin.dimension == 0:
        P, S, R = split_theta(lin.theta, n, m)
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
            if normalize == "fixed":
                c = R_fixed[0, 0] / Rn[0, 0]
            elif normalize == "priess":
                c = 1.0 / np.linalg.eigvalsh(Rn).min()
            else:
                c = 1.0 / np.trace(Rn)
            P, S, R = split_theta(c * v, n, m)
        elif constrained is not False:
            if callback:
                callback(2, 3, "cone program over the open directions")
            problem, var = build_problem(M, b, n, m, affine=(theta0, N), normalize=normalize or "trace",
                                         R_fixed=R_fixed, eps=eps, has_utility=has_utility)
            status, solve_seconds = solve_problem(problem, solver, solver_options, method="oneshot")
            solver_name = (solver or "CLARABEL").upper()
            if status in ("optimal", "optimal_inaccurate"):
                P, S, R = split_theta(theta0 + N @ np.asarray(var["z"].value, float), n, m)
                used = "selected"
            else:
                warnings.append(f"no member of the family lies inside the cones (status {status}); "
                                "solved the constrained least squares instead")
                constrained = True
        else:
            raise SolverError("oneshot: choosing a member of the undetermined family needs the cone program; "
                              "use constrained='auto' or True", status="needs_cone_program")

    if P is not None:
        # Quadrature-limited data: a true S on the cone's boundary (singular) comes back with
        # eigenvalues of about -1e-7 relative; those are clipped, not treated as invalid.
        P, S, R, ok, eig = _cones_ok(P, S, R, max(rtol, 1e-8))
        diagnostics["min_eigenvalue_ratio"] = eig
        if used is None:
            used = "lstsq"
        if not ok:
            note = (f"the least-squares estimate is not a valid cost (smallest eigenvalue ratios S {eig['S']:.2e}, "
                    f"R {eig['R']:.2e}, P {eig['P']:.2e})")
            if constrained is False:
                raise SolverError(f"oneshot: {note}; use constrained=True", status="invalid_cost")
            warnings.append(f"{note}; solved the constrained problem (S ⪰ 0, R ≻ 0, P ⪰ 0) instead")
            P = None
    if P is None or constrained is True and used == "lstsq":
        if callback:
            callback(2, 3, "constrained least squares")
        problem, var = build_problem(M, b, n, m, normalize=normalize, R_fixed=R_fixed, eps=eps_R,
                                     has_utility=has_utility)
        status, solve_seconds = solve_problem(problem, solver, solver_options, method="oneshot")
        solver_name = (solver or "CLARABEL").upper()
        if status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"oneshot: the constrained problem failed: {solver_name} status {status}",
                              status=status)
        if status == "optimal_inaccurate":
            warnings.append(f"{solver_name} reported optimal_inaccurate")
        P, S, R = (np.asarray(var[k].value, float) for k in ("P", "S", "R"))
        P, S, R, ok, eig = _cones_ok(P, S, R, 1e-6)
        diagnostics["min_eigenvalue_ratio"] = eig
        if not ok:
            raise SolverError(f"oneshot: the constrained problem returned a point outside the cones ({eig})",
                              status="inaccurate")
        used = "constrained"

    if normalize == "fixed":
        mismatch = np.linalg.norm(R - R_fixed) / np.linalg.norm(R_fixed)
        diagnostics["R_fixed_mismatch"] = float(mismatch)
        if mismatch > 1e-6:  # only the scale was set from R_fixed[0, 0]; the rest must agree
            raise SolverError(f"oneshot: no cost with R = R_fixed reproduces the data (relative mismatch "
                              f"{mismatch:.1e}); a fixed R is a restriction when m > 1 — use normalize='trace' "
                              "or 'priess'", status="infeasible")
        R = R_fixed.copy()  # imposed; drop the solver's rounding
    if family > 0:
        rule = MEMBER_RULE[normalize] if used == "selected" else \
            f"minimises the residuals under {RESIDUAL_RULE[normalize]}"
        warnings.append(f"the cost is determined only up to a {family}-dimensional family; returned the member "
                        f"that {rule}")
    theta = np.concatenate([vech(P), vech(S), vech(R)])
    res = M @ theta - b
    pw = Rf.shape[0]
    diagnostics["residuals"] = {
        "windows": float(np.linalg.norm(res[:pw])),
        "utility": float(np.linalg.norm(res[pw:])) if has_utility else None,
    }
    if system is not None:
        K, P_out = lqr(system, S, R)
        diagnostics["K_source"] = "lqr on the recovered cost (system known)"
        diagnostics["P_source"] = "lqr"
    else:
        K, P_out = K_hat, P
        diagnostics["K_source"] = "estimated expert gain K̂ (no system; the fixed point has K = K̂)"
        diagnostics["P_source"] = "least squares"
    diagnostics.update({"mode": used, "solver": solver_name, "status": status, "solve_seconds": solve_seconds,
                        "pe_rank": pe.rank})
    if callback:
        callback(3, 3, used)
    return IOCResult("oneshot", S, R, P_out, K, converged=True, iterations=None, seconds=time.perf_counter() - t0,
                     warnings=warnings, diagnostics=diagnostics)


def cli_kwargs(args) -> dict:
    """``fit_oneshot`` keyword arguments from parsed ``ioc fit`` arguments.

    ``--mode exact`` means plain least squares, ``--mode residual`` the constrained problem.
    """
    from ..cli import parse_matrix

    kw = {}
    for name in ("window", "gain_estimator", "normalize", "solver"):
        value = getattr(args, name, None)
        if value is not None:
            kw[name] = value
    mode = getattr(args, "mode", None)
    if mode is not None:
        kw["constrained"] = {"auto": "auto", "exact": False, "residual": True}[mode]
    if getattr(args, "R_fixed", None) is not None:
        kw["R_fixed"] = parse_matrix(args.R_fixed, "R-fixed")
    return kw

