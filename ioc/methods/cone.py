"""What the convex methods (sdp, oneshot) share: CVXPY variables, the member rule, the solve, the cone check."""

from __future__ import annotations

import time

import numpy as np

from ..core.linalg import eig_floor, sym, triu, unvech, vech, vech_size
from ..errors import InputError, SolverError

__all__ = ["MEMBER_RULE", "RESIDUAL_RULE", "PRIESS_RULES", "check_priess", "CLARABEL_OPTIONS", "PSD_RTOL",
           "split_theta", "psd_clean", "cones_ok",
           "invalid_cost_note", "cost_variables", "member_objective", "solve_problem", "check_R_fixed",
           "fixed_R_warning", "user_factors", "user_rescale", "FEASIBLE", "MODEL_RTOL", "SDP_CLARABEL_OPTIONS",
           "stable_loop", "cone_lstsq"]

#: How each normalisation picks one member of an undetermined family (for the warning); every
#: matrix in the user's units.
MEMBER_RULE = {
    "trace": "has trace(R) = 1 and the least Frobenius norm ||S||² + ||R||² (in the data's units)",
    "priess": "minimises the condition-number bound α of Priess et al.'s LMI, I ⪯ S ⪯ αI, I ⪯ R ⪯ αI (in the "
              "data's units)",
    "priess-relaxed": "minimises the condition-number bound α with R ⪰ I, S ⪯ αI, R ⪯ αI (Priess et al.'s LMI "
                      "without S ⪰ I; in the data's units)",
    "fixed": "has the given R and the least Frobenius norm ||S|| (in the data's units)",
}

#: The normalisation of a residual-mode answer (for the warning).
RESIDUAL_RULE = {"trace": "trace(R) = 1", "priess": "S ⪰ I, R ⪰ I", "priess-relaxed": "R ⪰ I",
                 "fixed": "the given R"}

#: The condition-number rules: Priess et al. 2015's LMI (``S ⪰ I, R ⪰ I``) and its relaxation (``R ⪰ I``).
PRIESS_RULES = ("priess", "priess-relaxed")

#: Statuses of a cone program that count as "a member exists" (any other is no proof either way).
FEASIBLE = ("optimal", "optimal_inaccurate")

#: Default Clarabel settings: tight, because noise-free data must give noise-free answers.
CLARABEL_OPTIONS = {"tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11, "tol_ktratio": 1e-9,
                    "max_iter": 400}

#: Relative tolerance below which a negative eigenvalue of S or P counts as rounding.
PSD_RTOL = 1e-8

#: Relative singular-value threshold of the exact model-based map (coefficients known to rounding).
MODEL_RTOL = 1e-9
#: Clarabel settings of sdp's cone solves (with or without a cross term), chosen up front: its default
#: tolerances (gaps and feasibility 1e-8), since the answer is polished onto the exact solution set of
#: the linear equations afterwards (tighter tolerances buy no accuracy and end in "insufficient
#: progress"), and a static regularisation of 1e-7 instead of 1e-8: with the default, the first Newton
#: step fails on the larger Priess problems (docs/design.md §3.3).
SDP_CLARABEL_OPTIONS = {"static_regularization_constant": 1e-7}


def cone_lstsq(M, b, blocks, solver=None, method="hippocampal"):
    """Least squares ``min ‖M θ - b‖`` with symmetric blocks of ``θ`` in cones: ``(θ, status)``.

    ``blocks``: ``(offset, k, floor)`` per block, ``vech`` of a k×k symmetric matrix at ``θ[offset:]``
    constrained to ``⪰ floor·I``; the other entries of ``θ`` are free. A convex problem with one minimiser
    where ``M`` has full column rank, solved by a cone program (CVXPY with Clarabel, imported here) on the
    columns scaled to unit norm and the rows compressed by QR (its data near one whatever the units). The
    blocks of the returned ``θ`` are the program's, floored onto their cones (its rounding). ``θ`` is None
    where the solver reports no optimum or fails.
    """
    import cvxpy as cp

    M, b = np.asarray(M, float), np.asarray(b, float)
    c = np.linalg.norm(M, axis=0)
    c = np.where(c > 0, c, 1.0)
    Q, T = np.linalg.qr(M / c)
    beta = Q.T @ b
    sb = max(float(np.linalg.norm(beta)), np.finfo(float).tiny)  # θ = sb · φ / c: the program's data near one
    phi = cp.Variable(M.shape[1])
    constraints, mats = [], []
    for off, k, floor in blocks:
        X = cp.Variable((k, k), symmetric=True)
        iu, ju = triu(k)
        idx = np.arange(off, off + vech_size(k))
        constraints += [cp.multiply(1.0 / c[idx], phi[idx]) == X[iu, ju], X >> (floor / sb) * np.eye(k)]
        mats.append((idx, floor, X))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(T @ phi - beta / sb)), constraints)
    try:
        status, _ = solve_problem(prob, solver, method=method)
    except SolverError as exc:  # the solver's own failure: no optimum, as a status says
        return None, getattr(exc, "status", "solver_error")
    if status not in FEASIBLE or phi.value is None:
        return None, status
    theta = sb * np.asarray(phi.value, float) / c
    for idx, floor, X in mats:
        theta[idx] = vech(eig_floor(sb * np.asarray(X.value, float), floor)[0])
    return theta, status


def stable_loop(AK, dt) -> bool:
    """Whether the closed loop ``A - BK̂`` is stable (continuous: Hurwitz; discrete: Schur), with a margin."""
    lam = np.linalg.eigvals(AK)
    if dt is None:
        return bool(lam.real.max() < -1e-9 * max(np.abs(lam).max(), 1.0))
    return bool(np.abs(lam).max() < 1 - 1e-9)


def split_theta(theta, n: int, m: int):
    """``(P, S, R)`` from ``θ = [vech P, vech S, vech R]``."""
    pn = vech_size(n)
    return unvech(theta[:pn], n), unvech(theta[pn:2 * pn], n), unvech(theta[2 * pn:2 * pn + vech_size(m)], m)


def psd_clean(M, rtol: float = PSD_RTOL):
    """Symmetrise and set eigenvalues in ``[-rtol·||M||, 0)`` to zero; ``(M, min eigenvalue / ||M||)``."""
    M = sym(M)
    w, V = np.linalg.eigh(M)
    scale = max(np.abs(w).max(), np.finfo(float).tiny)
    lo = float(w.min() / scale)
    if lo < 0 and lo >= -rtol:
        M = sym((V * np.maximum(w, 0.0)) @ V.T)
    return M, lo


def cones_ok(P, S, R, rtol=PSD_RTOL):
    """Clean and check ``S ⪰ 0, R ≻ 0, P ⪰ 0``; returns ``(P, S, R, ok, min eigen-ratios)``.

    ``P=None`` checks the cost alone (``eig["P"]`` is then None).
    """
    S, s_lo = psd_clean(S, rtol)
    P, p_lo = (None, None) if P is None else psd_clean(P, rtol)
    R = sym(R)
    wR = np.linalg.eigvalsh(R)
    r_lo = float(wR.min() / max(np.abs(wR).max(), np.finfo(float).tiny))
    ok = s_lo >= -rtol and (p_lo is None or p_lo >= -rtol) and r_lo > 1e-12
    return P, S, R, ok, {"S": s_lo, "P": p_lo, "R": r_lo}


def invalid_cost_note(what: str, eig: dict) -> str:
    """The one sentence every method gives for an answer outside the cones (``eig`` from :func:`cones_ok`)."""
    ratios = ", ".join(f"{k} {eig[k]:.2e}" for k in ("S", "R", "P") if eig.get(k) is not None)
    return f"{what} is not a valid cost (smallest eigenvalue ratios {ratios})"


def check_R_fixed(R, method: str):
    """A fixed R must be symmetric positive definite."""
    if R is None:
        return None
    R = np.asarray(R, float)
    if np.linalg.norm(R - R.T) > 1e-12 * np.linalg.norm(R):
        raise InputError(f"{method}: R_fixed must be symmetric")
    R = sym(R)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise InputError(f"{method}: R_fixed must be positive definite")
    return R


def fixed_R_warning(m: int):
    """The warning that a fixed R restricts the costs (m > 1); for one input it only sets the scale."""
    return None if m == 1 else ("a fixed R is a restriction, not a normalisation, when m > 1 (R = I forces K̂B "
                                "to be symmetric); the answer may not exist or may be biased")


def cost_variables(n: int, m: int):
    """CVXPY variables ``P, S, R`` (symmetric) and ``θ = [vech P, vech S, vech R]`` over them."""
    import cvxpy as cp

    P = cp.Variable((n, n), symmetric=True, name="P")
    S = cp.Variable((n, n), symmetric=True, name="S")
    R = cp.Variable((m, m), symmetric=True, name="R")
    iu, ju = triu(n)
    ku, lu = triu(m)
    return P, S, R, cp.hstack([P[iu, ju], S[iu, ju], R[ku, lu]])


def user_factors(units, n: int, m: int):
    """``(Ws, Wr)``: the user's ``S = Ws ⊙ S̃`` and ``R = Wr ⊙ R̃`` for weights ``S̃, R̃`` in the units of ``units``.

    ``units`` is the :class:`~ioc.data.scaling.Scaling` from the solver's units to the user's
    (None: the same). Both are divided by one common factor (their largest entry), which changes
    no rule that is homogeneous in the cost (the scale of an open family is set afterwards by
    :func:`user_rescale`) and keeps the cone program's data near one.
    """
    if units is None:
        return np.ones((n, n)), np.ones((m, m))
    Ws = units.c / np.outer(units.dx, units.dx)
    Wr = units.c / np.outer(units.du, units.du)
    top = max(Ws.max(), Wr.max())
    return Ws / top, Wr / top


def user_rescale(normalize, R, units=None, S=None):
    """The factor that makes the cost ``(S, R)`` (solver units) meet the scale rule in the user's units.

    ``trace``: ``1 / tr R_user``; ``priess-relaxed``: ``1 / λmin(R_user)`` (``R_user ⪰ I``, tight);
    ``priess``: ``1 / min(λmin(S_user), λmin(R_user))`` (``S_user, R_user ⪰ I``, one of them tight;
    ``S`` None: as ``priess-relaxed``); else 1. Only for homogeneous problems (no utility), whose
    equations any multiple of a cost solves.
    """
    R_user = np.asarray(R, float) if units is None else units.input_weight(R, inverse=True)
    if normalize == "trace":
        t = float(np.trace(R_user))
        return 1.0 / t if t > 0 else 1.0
    if normalize in PRIESS_RULES:
        lo = float(np.linalg.eigvalsh(sym(R_user)).min())
        if normalize == "priess" and S is not None:
            S_user = np.asarray(S, float) if units is None else units.state_weight(S, inverse=True)
            lo = min(lo, float(np.linalg.eigvalsh(sym(S_user)).min()))
        return 1.0 / lo if lo > 0 else 1.0
    return 1.0


def check_priess(S, R, units, method):
    """Priess et al.'s LMI needs a member with ``S ≻ 0``; refuse (exit 4) when every cost that gives K̂ has a
    singular ``S`` (the member the fit fell back on has one), which the relaxation, ``normalize="priess-relaxed"``,
    admits. Singular: ``λmin(S) ≤ 1e-6 λmax(S)`` in the user's units (the data's resolution, ``DATA_RTOL``)."""
    S_user = np.asarray(S, float) if units is None else units.state_weight(S, inverse=True)
    wS = np.linalg.eigvalsh(sym(S_user))
    ratio = float(wS.min() / max(wS.max(), np.finfo(float).tiny))
    if ratio <= 1e-6:
        raise SolverError(
            f"{method}: Priess et al.'s LMI (S ⪰ I, R ⪰ I) has no solution: every cost that gives K̂ has a singular "
            f"S (the nearest has λmin(S) = {max(ratio, 0.0):.1e} λmax(S)); normalize='priess-relaxed' drops S ⪰ I "
            "and returns one of them", status="infeasible")


def member_objective(normalize, alpha, S, R, factors=None):
    """Which member of an undetermined family to return (see ``MEMBER_RULE``), in the user's units.

    Priess: the smallest bound ``alpha`` on ``S, R`` (the condition-number objective, with
    ``R ⪰ I``); a fixed ``R``: the smallest ``S``; otherwise the smallest ``(S, R)``.
    ``factors``: :func:`user_factors`, so that the norms are those of the user's ``S`` and ``R``.
    """
    import cvxpy as cp

    if normalize in PRIESS_RULES:
        return alpha
    if factors is not None:
        S, R = cp.multiply(S, factors[0]), cp.multiply(R, factors[1])
    if normalize == "fixed":
        return cp.sum_squares(S)
    return cp.sum_squares(S) + cp.sum_squares(R)


def solve_problem(problem, solver=None, solver_options=None, method="sdp", settings=None):
    """Solve with the chosen CVXPY solver; returns ``(status, seconds)``.

    ``settings``: Clarabel settings chosen up front for one solve (the user's ``solver_options``
    on top). Without them, Clarabel runs with the tight :data:`CLARABEL_OPTIONS` and, when
    those make it stop without success (insufficient progress near the optimum), once more
    with its own defaults. Other solvers run once with the user's options. Raises
    :class:`InputError` for an unknown or missing solver and :class:`SolverError` when the
    solver itself fails.
    """
    import warnings

    import cvxpy as cp

    name = (solver or "CLARABEL").upper()
    installed = cp.installed_solvers()
    if name not in installed:
        raise InputError(f"{method}: solver {solver!r} is not installed; "
                         f"installed CVXPY solvers: {', '.join(installed)}")
    if name != "CLARABEL":
        attempts = [{}]
    elif settings is not None:
        attempts = [dict(settings)]
    else:
        attempts = [dict(CLARABEL_OPTIONS), {}]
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
