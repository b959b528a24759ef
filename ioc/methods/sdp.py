"""SDP-constrained inverse LQR (DESIGN §3.3): model-based and convex.

Given ``A, B`` and the expert gain ``K̂``, the optimality conditions are linear in
``θ = (P, S, R)``::

    (1)  B'P = R K̂
    (2)  A'P + PA - K̂'R K̂ + S = 0
    (3)  <xx', S> + <uu', R> = ξ            for every sample with a measured utility
    (4)  S ⪰ 0,  R ⪰ εI,  P ⪰ 0
    (5)  without utility, a scale normalisation: trace(R) = 1  |  R ⪰ I (Priess)  |  R = R_fixed

(Boyd et al. 1994 §10.6; Priess et al., IEEE TCST 2015). An interior-point solution of
(1)–(5) as one cone program is only as accurate as the solver's tolerances: on a stiff model
or with a singular true ``S`` (on the boundary of the cone) it stops far from the answer the
data determine (DESIGN §4). So the method works in this order:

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
   imposes (2) (it only defines ``S``) and minimises the residuals of (1) and (3) under (4)–(5).

The returned gain is recomputed from the recovered cost with python-control's ``lqr``.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError, NotIdentifiableError, SolverError
from ..gain import estimate_gain
from ..identifiability import (
    MODEL_RTOL,
    model_based_map,
    model_based_nullity,
    solve_model_based,
    theta_scaling,
    undetermined_from_gain,
)
from ..linalg import sym, triu, unvech, vech_size
from ..lqr import gain_error, lqr
from ..model import LinearSystem, as_matrix, matrix_option
from ..moments import utility_rows
from ..normalize import normalized
from ..result import IOCResult

__all__ = ["fit_sdp", "cli_kwargs", "build_problem", "MODES", "NORMALIZATIONS", "solve_problem",
           "split_theta", "psd_clean", "MEMBER_RULE"]

MODES = ("auto", "exact", "residual")
NORMALIZATIONS = (None, "trace", "priess", "fixed")

#: How each normalisation picks one member of an undetermined family (for the warning).
MEMBER_RULE = {
    "trace": "has trace(R) = 1 and the least Frobenius norm ||S||² + ||R||²",
    "priess": "minimises Priess's condition-number bound α with R ⪰ I, S ⪯ αI, R ⪯ αI",
    "fixed": "has the given R and the least Frobenius norm ||S||",
}

#: The normalisation of a residual-mode answer (for the warning).
RESIDUAL_RULE = {"trace": "trace(R) = 1", "priess": "R ⪰ I", "fixed": "the given R"}

#: Default Clarabel settings: tight, because noise-free data must give noise-free answers.
CLARABEL_OPTIONS = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9,
                    "max_iter": 400}

#: Relative tolerance below which a negative eigenvalue of S or P counts as rounding.
PSD_RTOL = 1e-8


def split_theta(theta, n: int, m: int):
    """``(P, S, R)`` from ``θ = [vech P, vech S, vech R]``."""
    pn = vech_size(n)
    return unvech(theta[:pn], n), unvech(theta[pn:2 * pn], n), unvech(theta[2 * pn:], m)


def psd_clean(M, rtol: float = PSD_RTOL):
    """Symmetrise and set eigenvalues in ``[-rtol·||M||, 0)`` to zero; ``(M, min eigenvalue / ||M||)``."""
    M = sym(M)
    w, V = np.linalg.eigh(M)
    scale = max(np.abs(w).max(), np.finfo(float).tiny)
    lo = float(w.min() / scale)
    if lo < 0 and lo >= -rtol:
        M = sym((V * np.maximum(w, 0.0)) @ V.T)
    return M, lo


def build_problem(A, B, K, *, utility=None, affine=None, mode="exact", normalize="trace", R_fixed=None,
                  eps=1e-8, scales=None, weights=(1.0, 1.0)):
    """The CVXPY problem of DESIGN §3.3 on a (balanced) model, equation by equation.

    Parameters
    ----------
    A, B, K : ndarray
        Balanced model ``D⁻¹AD``, ``D⁻¹BE`` and gain ``E⁻¹K̂D``.
    utility : ndarray, optional
        Triangular factor of ``[Fx, Fu, -ξ]`` in the balanced unknowns (QR-reduced rows of (3)).
    affine : (θ₀, N), optional
        Exact mode: the solution set of the linear equations (1)–(3) and the linear
        normalisations, ``θ_b = θ₀ + N z``, computed beforehand by least squares. The cone
        program then only moves along the directions ``N`` the equations leave open.
    mode : {"exact", "residual"}
    normalize : {"trace", "priess", "fixed"} or None
    R_fixed : ndarray, optional
        For ``normalize="fixed"`` (original units).
    eps : float
        ``R ⪰ εI`` (original units).
    scales : (d, e)
        The balancing: original ``S = D⁻¹S_bD⁻¹``, ``R = E⁻¹R_bE⁻¹``.
    weights : (w1, w3)
        Residual-mode weights of (1) and (3).

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict with ``P``, ``S``, ``R`` (balanced) and ``z`` / ``alpha`` when used.
    """
    import cvxpy as cp

    n, m = B.shape
    d, e = (np.ones(n), np.ones(m)) if scales is None else scales
    P, S, R, theta = cost_variables(n, m)
    S_orig = cp.multiply(S, 1.0 / np.outer(d, d))       # S = D⁻¹ S_b D⁻¹
    R_orig = cp.multiply(R, 1.0 / np.outer(e, e))       # R = E⁻¹ R_b E⁻¹
    D2, E2m = np.diag(d ** 2), np.diag(e ** 2)

    E1 = B.T @ P - R @ K                                 # (1)  B'P = R K̂
    E2 = A.T @ P + P @ A - K.T @ R @ K + S               # (2)  A'P + PA - K̂'R K̂ + S = 0
    has_utility = utility is not None and utility.shape[0] > 0
    pn = vech_size(n)
    E3 = utility[:, :-1] @ theta[pn:] + utility[:, -1] if has_utility else None  # (3) <xx',S> + <uu',R> = ξ

    constraints = [S >> 0, R >> eps * E2m, P >> 0]      # (4)  S ⪰ 0, R ⪰ εI, P ⪰ 0
    variables = {"P": P, "S": S, "R": R}
    alpha = None
    if normalize == "fixed":                             # (5c) R = R_fixed
        constraints.append(R == np.diag(e) @ R_fixed @ np.diag(e))
    elif normalize == "priess":                          # (5b) R ⪰ I; exact mode: diag(S, R) ⪯ αI
        if not has_utility:
            constraints.append(R >> E2m)
        if mode == "exact":
            alpha = variables["alpha"] = cp.Variable(name="alpha")
            constraints += [alpha * D2 - S >> 0, alpha * E2m - R >> 0]
    elif not has_utility:                                # (5a) trace(R) = 1
        constraints.append(cp.trace(R_orig) == 1)

    if mode == "exact":
        # (1)–(3) hold exactly on θ₀ + N z: impose them through that parametrisation.
        theta0, N = affine
        z = variables["z"] = cp.Variable(N.shape[1], name="z")
        constraints.append(theta == theta0 + N @ z)
        objective = member_objective(normalize, alpha, S_orig, R_orig)
    else:
        # Residual mode: (2) only defines S, so it is imposed; (1) and (3) are minimised.
        constraints.append(E2 == 0)
        objective = weights[0] * cp.sum_squares(E1)
        if has_utility:
            objective = objective + weights[1] * cp.sum_squares(E3)
    return cp.Problem(cp.Minimize(objective), constraints), variables


def cost_variables(n: int, m: int):
    """CVXPY variables ``P, S, R`` (symmetric) and ``θ = [vech P, vech S, vech R]`` over them."""
    import cvxpy as cp

    P = cp.Variable((n, n), symmetric=True, name="P")
    S = cp.Variable((n, n), symmetric=True, name="S")
    R = cp.Variable((m, m), symmetric=True, name="R")
    iu, ju = triu(n)
    ku, lu = triu(m)
    return P, S, R, cp.hstack([P[iu, ju], S[iu, ju], R[ku, lu]])


def member_objective(normalize, alpha, S, R):
    """Which member of an undetermined family to return (see ``MEMBER_RULE``).

    Priess: the smallest bound ``alpha`` on ``S, R`` (the condition-number objective, with
    ``R ⪰ I``); a fixed ``R``: the smallest ``S``; otherwise the smallest ``(S, R)``.
    """
    import cvxpy as cp

    if normalize == "priess":
        return alpha
    if normalize == "fixed":
        return cp.sum_squares(S)
    return cp.sum_squares(S) + cp.sum_squares(R)


def solve_problem(problem, solver=None, solver_options=None, method="sdp"):
    """Solve with the chosen CVXPY solver (Clarabel with tight tolerances by default).

    When the tight tolerances make the solver stop without success (insufficient progress
    near the optimum), it is re-run once with its own defaults. Returns ``(status,
    seconds)``; raises :class:`InputError` for an unknown or missing solver and
    :class:`SolverError` when the solver itself fails.
    """
    import warnings

    import cvxpy as cp

    name = (solver or "CLARABEL").upper()
    installed = cp.installed_solvers()
    if name not in installed:
        raise InputError(f"{method}: solver {solver!r} is not installed; "
                         f"installed CVXPY solvers: {', '.join(installed)}")
    attempts = [dict(CLARABEL_OPTIONS) if name == "CLARABEL" else {}]
    if name == "CLARABEL":
        attempts.append({})
    t0 = time.perf_counter()
    status, error = None, None
    for options in attempts:
        options.update(solver_options or {})
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "solution may be inaccurate": reported through the status
                problem.solve(solver=name, **options)
            status, error = problem.status, None
        except cp.error.SolverError as exc:
            status, error = "solver_error", exc
        except ValueError as exc:  # CVXPY's check of the problem data (NaN or Inf after scaling)
            raise SolverError(f"{method}: the cone program's data are not finite ({exc}); the data or the "
                              "system may be badly scaled or inconsistent with each other",
                              status="invalid_data") from None
        if status in ("optimal", "infeasible", "unbounded"):
            break
    if error is not None:
        raise SolverError(f"{method}: the {name} solver failed: {' '.join(str(error).split())}",
                          status="solver_error")
    return status, time.perf_counter() - t0


def _normalisation_rows(n: int, m: int, normalize, R_fixed, has_utility: bool):
    """Linear normalisation rows on θ (original units) and whether they fix the scale."""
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
        row[0, 2 * pn:] = (ku == lu).astype(float)
        return (row, np.ones(1)), True
    return None, False  # priess without utility: the scale is fixed by R ⪰ I in the cone program


def _parse_R_fixed(R_fixed, m: int):
    R = matrix_option(R_fixed, "R_fixed", m)
    if np.linalg.norm(R - R.T) > 1e-12 * np.linalg.norm(R):
        raise InputError("R_fixed must be symmetric")
    R = sym(R)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise InputError("R_fixed must be positive definite")
    return R


def _cones_ok(P, S, R, rtol=PSD_RTOL):
    """Clean and check (4); returns (P, S, R, ok, min eigen-ratios)."""
    S, s_lo = psd_clean(S, rtol)
    P, p_lo = psd_clean(P, rtol)
    R = sym(R)
    wR = np.linalg.eigvalsh(R)
    r_lo = float(wR.min() / max(np.abs(wR).max(), np.finfo(float).tiny))
    ok = s_lo >= -rtol and p_lo >= -rtol and r_lo > 1e-12
    return P, S, R, ok, {"S": s_lo, "P": p_lo, "R": r_lo}


def _residuals(A, B, K, P, S, R, Ru):
    """Relative residuals of (1)–(3) in original units."""
    BP, RK = B.T @ P, R @ K
    AP = A.T @ P
    KRK = K.T @ R @ K
    out = {
        "E1 (B'P = RK)": float(np.linalg.norm(BP - RK) / max(np.linalg.norm(BP) + np.linalg.norm(RK), 1e-300)),
        "E2 (A'P + PA - K'RK + S = 0)": float(np.linalg.norm(AP + AP.T - KRK + S) / max(
            2 * np.linalg.norm(AP) + np.linalg.norm(KRK) + np.linalg.norm(S), 1e-300)),
    }
    if Ru is not None:
        from ..linalg import vech

        th = np.concatenate([vech(S), vech(R), [1.0]])
        out["E3 (utility)"] = float(np.linalg.norm(Ru @ th) / max(np.linalg.norm(Ru[:, -1]), 1e-300))
    return out


@normalized
def fit_sdp(dataset, system=None, *, callback=None, gain=None, gain_estimator: str = "ls", mode: str = "auto",
            normalize=None, R_fixed=None, solver=None, solver_options=None, eps: float = 1e-8,
            tol: float = 1e-8, rtol: float = MODEL_RTOL) -> IOCResult:
    """Inverse LQR from the model and the expert gain (DESIGN §3.3).

    Parameters
    ----------
    dataset : Dataset or None
        Expert data: the gain is estimated from it (eq. 7/8) and its measured utility gives
        the rows (3). May be ``None`` when ``gain`` is given (then there is no utility).
    system : LinearSystem, control.StateSpace or (A, B), optional
        Defaults to ``dataset.system``; required.
    callback : callable(i, total, note), optional
        Progress.
    gain : array_like (m, n), optional
        Use this ``K̂`` instead of estimating it.
    gain_estimator : {"ls", "tls"}
    mode : {"auto", "exact", "residual"}
        ``exact`` imposes (1)–(3) and fails with :class:`SolverError` (exit 4) when they are
        inconsistent or have no solution in the cones; ``residual`` minimises the residuals
        of (1) and (3); ``auto`` uses exact when possible. ``diagnostics["mode"]`` says which.
    normalize : {None, "trace", "priess", "fixed"}
        Without utility the scale is fixed by ``trace(R) = 1`` (``None``, ``"trace"``),
        ``R ⪰ I`` (``"priess"``) or ``R = R_fixed`` (``"fixed"``). When the data leave a
        family of costs open, ``None`` raises :class:`NotIdentifiableError` naming its
        dimension and the others return one member (see :data:`MEMBER_RULE`) with a warning.
        With utility measured, the scale comes from the data and only the member rule applies.
    R_fixed : array_like, optional
        Scalar (times I), diagonal or (m, m) matrix; implies ``normalize="fixed"``.
    solver : str, optional
        CVXPY solver name (default ``"CLARABEL"``; any installed conic solver).
    solver_options : dict, optional
        Extra keyword arguments for ``problem.solve``.
    eps : float
        ``R ⪰ εI`` in the cone program, relative to the scale of ``R``.
    tol : float
        Relative residual below which the linear equations count as consistent.
    rtol : float
        Relative singular-value threshold of the null-space computation.

    Returns
    -------
    IOCResult
        ``K`` from ``lqr`` on the recovered cost; diagnostics with the mode, solver and
        status, residuals, ranks, undetermined dimension and times.

    Raises
    ------
    InputError
        No system, bad options, unknown solver.
    NotIdentifiableError
        The data leave a family of costs and no normalisation was requested.
    SolverError
        Exact mode infeasible, or the cone solver failed.
    """
    t0 = time.perf_counter()
    if mode not in MODES:
        raise InputError(f"sdp: mode must be one of {', '.join(MODES)}, got {mode!r}")
    if R_fixed is not None and normalize is None:
        normalize = "fixed"
    if normalize not in NORMALIZATIONS:
        raise InputError(f"sdp: normalize must be 'trace', 'priess' or 'fixed', got {normalize!r}")
    system = LinearSystem.coerce(system)
    if system is None and dataset is not None:
        system = dataset.system
    if system is None:
        raise InputError("sdp is model-based and needs the system (A, B): pass system= or --system SYS.json")
    n, m = system.n, system.m
    if dataset is None and gain is None:
        raise InputError("sdp needs a dataset or a gain")
    if dataset is not None and (dataset.n, dataset.m) != (n, m):
        raise InputError(f"sdp: the system has (n, m) = ({n}, {m}) but the data have ({dataset.n}, {dataset.m})")
    K_hat = estimate_gain(dataset, gain_estimator) if gain is None else as_matrix(gain, "gain", shape=(m, n))
    warnings = []
    if normalize == "fixed":
        if R_fixed is None:
            raise InputError("sdp: normalize='fixed' needs R_fixed")
        R_fixed = _parse_R_fixed(R_fixed, m)
        if m > 1:
            warnings.append("a fixed R is a restriction, not a normalisation, when m > 1 "
                            "(R = I forces K̂B to be symmetric); the answer may not exist or may be biased")
    rows = utility_rows(dataset) if dataset is not None else None
    Ru = rows.reduced() if rows is not None and rows.count else None
    has_utility = Ru is not None
    if callback:
        callback(0, 3, "linear equations")

    # Step 1: the linear equations, solved exactly with their null space.
    extra, scale_fixed = _normalisation_rows(n, m, normalize, R_fixed, has_utility)
    M, b, d, e, groups = model_based_map(system, K_hat, Ru, extra)
    cs = theta_scaling(d, e)
    lin = solve_model_based(M, b, n, m, groups=groups, rtol=rtol)
    from_gain = model_based_nullity(system, K_hat, rtol=rtol) - 1
    family = lin.dimension if scale_fixed else lin.dimension - 1
    consistent = lin.residual <= tol
    diagnostics = {
        "linear_rank": lin.rank, "unknowns": M.shape[1], "undetermined": int(family),
        "undetermined_from_gain": int(from_gain), "undetermined_formula": undetermined_from_gain(n, m),
        "linear_residual": lin.residual, "consistent": bool(consistent), "normalize": normalize,
        "has_utility": has_utility, "utility_samples": 0 if rows is None else rows.count,
        "balancing": {"state": d.tolist(), "input": e.tolist()},
    }
    if family > 0 and normalize is None:
        raise NotIdentifiableError(
            f"sdp: not identifiable: the data determine the cost only up to a {family}-dimensional family "
            f"(the linear optimality map leaves {lin.dimension} of {M.shape[1]} directions open"
            f"{'' if has_utility else ', one of them fixed by trace(R) = 1'}); measure the utility on the expert "
            "or exploratory samples, or pass normalize='trace', 'priess' or 'fixed' to return one member",
            dimension=int(family))

    # Balanced model for the cone program.
    A, B = system.A, system.B
    Ab = A * d[None, :] / d[:, None]
    Bb = B * e[None, :] / d[:, None]
    Kb = K_hat * d[None, :] / e[:, None]
    Ru_b = None
    if has_utility:
        Ru_b = Ru.copy()
        Ru_b[:, :-1] *= cs[vech_size(n):][None, :]

    # R's scale (for R ⪰ εI): 1 under the normalisations, else that of the least-squares estimate.
    _, _, R0 = split_theta(lin.theta, n, m)
    scale_R = 1.0
    if has_utility and np.any(R0):
        scale_R = float(np.abs(np.linalg.eigvalsh(R0 / np.outer(e, e))).max())
    used, status, solver_name, solve_seconds = None, None, "lstsq", 0.0
    P = S = R = None
    if mode != "residual" and consistent:
        if lin.dimension == 0:
            P, S, R = split_theta(cs * lin.theta, n, m)
            P, S, R, ok, eig = _cones_ok(P, S, R)
            diagnostics["min_eigenvalue_ratio"] = eig
            if ok:
                used, status = "exact", "optimal"
            else:
                note = (f"the unique solution of the equations is not a valid cost (smallest eigenvalue ratios "
                        f"S {eig['S']:.2e}, R {eig['R']:.2e}, P {eig['P']:.2e})")
                if mode == "exact":
                    raise SolverError(f"sdp: exact mode infeasible: {note}; use mode='residual'", status="infeasible")
                warnings.append(f"{note}; fell back to residual mode")
        else:
            if callback:
                callback(1, 3, "cone program over the open directions")
            scale = np.linalg.norm(lin.basis, axis=0)
            N = lin.basis / scale[None, :]
            problem, var = build_problem(Ab, Bb, Kb, utility=Ru_b, affine=(lin.theta, N), mode="exact",
                                         normalize=normalize or "trace", R_fixed=R_fixed, eps=eps * scale_R,
                                         scales=(d, e))
            status, solve_seconds = solve_problem(problem, solver, solver_options)
            solver_name = (solver or "CLARABEL").upper()
            if status in ("optimal", "optimal_inaccurate"):
                # Polish: back onto the exact solution set of the linear equations.
                theta_b = lin.theta + N @ np.asarray(var["z"].value, float)
                P, S, R = split_theta(cs * theta_b, n, m)
                P, S, R, ok, eig = _cones_ok(P, S, R, rtol=1e-6)
                diagnostics["min_eigenvalue_ratio"] = eig
                if ok:
                    used = "exact"
                    if status == "optimal_inaccurate":
                        warnings.append(f"{solver_name} reported optimal_inaccurate")
                else:
                    status = "infeasible"
            if used is None:
                note = f"the equations have no solution inside the cones S ⪰ 0, R ≻ 0, P ⪰ 0 (status {status})"
                if mode == "exact":
                    raise SolverError(f"sdp: exact mode infeasible: {note}; use mode='residual'", status=status)
                warnings.append(f"{note}: K̂ is not optimal for any cost; fell back to residual mode")
    elif mode == "exact":
        raise SolverError(f"sdp: exact mode infeasible: the linear equations are inconsistent (relative residual "
                          f"{lin.residual:.2e} > tol {tol:.0e}), e.g. a noisy K̂ or ξ; use mode='residual'",
                          status="inconsistent")

    if used is None:
        if callback:
            callback(2, 3, "residual-mode cone program")
        # Residual weights: each residual relative to the size of its terms.
        w1 = 1.0 / (scale_R * max(np.linalg.norm(Kb), 1e-300)) ** 2
        w3 = 1.0 / max(np.linalg.norm(Ru_b[:, -1]) ** 2, 1e-300) if has_utility else 0.0
        problem, var = build_problem(Ab, Bb, Kb, utility=Ru_b, mode="residual", normalize=normalize,
                                     R_fixed=R_fixed, eps=eps * scale_R, scales=(d, e), weights=(w1, w3))
        status, solve_seconds = solve_problem(problem, solver, solver_options)
        solver_name = (solver or "CLARABEL").upper()
        if status not in ("optimal", "optimal_inaccurate"):
            raise SolverError(f"sdp: residual mode failed: {solver_name} status {status}", status=status)
        if status == "optimal_inaccurate":
            warnings.append(f"{solver_name} reported optimal_inaccurate")
        Pb, Sb, Rb = (np.asarray(var[k].value, float) for k in ("P", "S", "R"))
        P, S, R = Pb / np.outer(d, d), Sb / np.outer(d, d), Rb / np.outer(e, e)
        P, S, R, ok, eig = _cones_ok(P, S, R, rtol=1e-6)
        diagnostics["min_eigenvalue_ratio"] = eig
        if not ok:
            raise SolverError(f"sdp: residual mode returned a point outside the cones (eigenvalue ratios {eig})",
                              status="inaccurate")
        used = "residual"
        diagnostics["residual_objective"] = float(problem.value)

    if normalize == "fixed":
        R = R_fixed.copy()  # imposed; drop the solver's rounding
    if family > 0 and used == "exact":
        warnings.append(f"the cost is determined only up to a {family}-dimensional family; "
                        f"returned the member that {MEMBER_RULE[normalize]}")
    elif family > 0:
        warnings.append(f"the cost is determined only up to a {family}-dimensional family; returned the member "
                        f"that minimises the residuals under {RESIDUAL_RULE[normalize]}")
    K, P_lqr = lqr(system, S, R)
    diagnostics.update({
        "mode": used, "solver": solver_name, "status": status, "solve_seconds": solve_seconds,
        "residuals": _residuals(A, B, K_hat, P, S, R, Ru),
        "gain_error_vs_K_hat": gain_error(K, K_hat), "K_source": "lqr on the recovered cost",
        "P_vs_lqr": float(np.linalg.norm(P - P_lqr) / max(np.linalg.norm(P_lqr), 1e-300)),
    })
    if callback:
        callback(3, 3, used)
    return IOCResult("sdp", S, R, P_lqr, K, converged=True, iterations=None, seconds=time.perf_counter() - t0,
                     warnings=warnings, diagnostics=diagnostics)


def cli_kwargs(args) -> dict:
    """``fit_sdp`` keyword arguments from parsed ``ioc fit`` arguments."""
    from ..cli import parse_matrix

    kw = {}
    for name in ("gain_estimator", "mode", "normalize", "solver", "tol"):
        value = getattr(args, name, None)
        if value is not None:
            kw[name] = value
    if getattr(args, "R_fixed", None) is not None:
        kw["R_fixed"] = parse_matrix(args.R_fixed, "R-fixed")
    return kw

