"""Trajectory fit of the cost (docs/design.md §3.4): a nonlinear program solved by IPOPT through CasADi.

Decision variables (all in balanced units, see below)

- the parameters of ``S``: ``S`` itself (symmetric, free) or ``L_S`` lower triangular with a
  non-negative diagonal, ``S = L_S L_S'`` (see "Solve and polish");
- ``L_R`` lower triangular with a non-negative diagonal, ``R = L_R L_R' + εI``
  (or ``R`` fixed when ``R_fixed`` is given);
- ``P`` symmetric, tied to ``(S, R)`` by the CARE imposed as equality constraints on its upper
  triangle, ``A'P + PA - P B R⁻¹ B'P + S = 0``; the gain is ``K = R⁻¹ B'P``;
- with the state objective, the gain ``K`` lifted to its own variables (tied by ``K R = B'P``
  through ``K = R⁻¹B'P``) and the states at the multiple-shooting nodes.

Solve and polish. ``S = L_S L_S'`` keeps ``S`` PSD but is degenerate on the boundary of the PSD
cone (a singular ``S``: the objective is flat to fourth order in a vanishing diagonal of ``L_S``)
and ill-conditioned near it, where IPOPT converges sublinearly; with its diagonal bounded it
crept even well inside the cone. By default (``polish="auto"``) the fit therefore solves with
``S`` free first and keeps that solution when ``S`` comes out PSD (the constrained optimum is
then interior, and the free problem regular at it). Otherwise it solves with ``S = L L'`` and
polishes: a second solve from IPOPT's answer with ``S`` free (kept if its optimum is PSD) or on
the rank-``r`` face ``S = Q T T' Q'`` (if not), which is regular there and exact on noise-free
data; it is kept only if it fits the data at least as well.

Objective: a weighted sum of switchable terms, each normalised by the size of the data it fits

- (a) ``input``: input residuals ``u_k - v_k + K x_k`` over every sample, evaluated exactly from
  the triangular factor of ``[X, U - V]`` (cost independent of the number of samples);
- (b) ``state``: output error of the closed loop ``ẋ = (A - BK)x + Bv`` simulated from each
  trajectory's first sample against the measured states. The simulation is the exact
  discretisation of the closed loop for an input that is, on each sample interval, the local
  cubic through the neighbouring probe samples (error O(h⁴) for a smooth probe; exact for a
  pure expert trajectory), stepped sample by sample inside shooting segments of
  ``shooting_interval`` samples whose end points are tied by continuity constraints;
- (c) ``utility``: residuals ``x'Sx + u'Ru - ξ`` of the measured utility, exactly from the
  triangular factor of the utility rows.

Scaling. States and inputs are balanced by their RMS values (``x = D x̃``, ``u = E ũ``) and the
cost by a scalar ``c``, so every unknown is of order one and IPOPT's tolerances are relative.
Without utility the scale of the cost is not determined by the data: ``tr(R)`` is fixed to
``tr(R0)`` (or ``R`` to ``R_fixed``). Even then only the gain is determined; the costs giving the
same gain form a family whose dimension (``(n-m)(n-m+1)/2 + m - 1`` for a generic system) is
reported by :class:`~ioc.errors.NotIdentifiableError` unless a ``normalize`` rule is given.

A cross term (``cross=True``, docs/design.md §3.7): ``N`` joins the unknowns and the parametrisation of
``S`` is that of the Schur complement ``S - NR⁻¹N'`` (so ``[[S, N], [N', R]] ⪰ 0``), the gain
``K = R⁻¹(B'P + N')`` (discrete ``(R + B'PB)⁻¹(B'PA + N')``); ``sdp --cross`` is the start and decides
the family a free ``N`` leaves open.

The state term's Hessian is Gauss-Newton by default (``hessian=``).

Warm start: the convex SDP solution (the ``sdp`` method) when available, else
``S0``/``R0``.

The package: this module holds the method (its options, the driver and the gain-family
count); :mod:`.data` the data preparation (balancing, the input and utility factors, the
probe jets, the shooting groups); :mod:`.symbolic` the CasADi helpers (triangular matrices,
the matrix exponential, the discretisation, the parametrisations of ``S``); :mod:`.nlp` the
nonlinear program, its IPOPT solve, the polish and the warm start. Every module imports only
numpy at its top level (CasADi inside the functions), so the CLI starts fast.
"""

from __future__ import annotations

import numpy as np

from ...core.linalg import eig_floor, sym, vech
from ...core.riccati import gain_error, lqr
from ...data.model import LinearSystem, matrix_option
from ...equations.identifiability import undetermined_with_cross
from ...equations.optimality import model_based_nullity, solve_model_based_against_noise
from ...errors import ConvergenceWarning, InputError, NotIdentifiableError, SolverError, warning_text
from ...result import IOCResult
from .. import options as opt
from ..cone import PRIESS_RULES
from ..problem import Method
from . import nlp
from .data import prepare
from .nlp import ACCEPTED, DEFAULT_IPOPT_OPTIONS, Setup
from .symbolic import CHOL, FREE, tril_values
from .uncertainty import deleted_answers, influence, restarted

__all__ = ["OBJECTIVES", "DEFAULT_IPOPT_OPTIONS", "gain_family_dimension", "METHOD", "OPTIONS"]

#: Values of ``objective``: which of the input (a) and state (b) terms are switched on.
OBJECTIVES = {"input": ("input",), "state": ("state",), "both": ("input", "state")}

#: With the state term, ``polish="auto"`` re-solves only when ``λmin(S) ≤ _POLISH_RATIO · λmax(S)``
#: (near the PSD boundary) or IPOPT did not report ``Solve_Succeeded``.
_POLISH_RATIO = 1e-3
#: A data misfit (a relative sum of squares) at rounding level: residuals of 1e-12 relative, IPOPT's ``tol``.
_ROUNDING_MISFIT = 1e-24


def gain_family_dimension(system, K, R_fixed: bool = False) -> int:
    """Dimension of the costs ``(S, R)`` with the same gain ``K``, after fixing the scale.

    The pairs ``(P, R)`` with ``B'P = R K`` (discrete time: ``B'P(A - BK) = R K``) form a linear
    space (``S`` then follows from the Riccati equation): its dimension less one for the scale
    (:func:`ioc.optimality.model_based_nullity`) or, with ``R`` fixed, the dimension of
    ``{P : B'P = 0}`` (``{P : B'P(A - BK) = 0}``).
    """

    system = LinearSystem.coerce(system)
    if not R_fixed:
        return model_based_nullity(system, K) - 1
    B = system.B
    n = B.shape[0]
    right = np.eye(n) if system.dt is None else system.A - B @ np.atleast_2d(np.asarray(K, float))
    cols = []
    for i, j in zip(*np.triu_indices(n)):
        E = np.zeros((n, n))
        E[i, j] = E[j, i] = 1.0
        cols.append((B.T @ E @ right).ravel())
    sv = np.linalg.svd(np.array(cols).T, compute_uv=False)
    return len(cols) - int(np.sum(sv > 1e-10 * sv[0]))


def _fit(dataset, system, progress, *, objective="input", utility="auto", weights=None,
         warm_start="convex", S0=None, R0=None, normalize=None, R_fixed=None,
         shooting_interval=50, eps=1e-10, max_iter=None, tol=None, ipopt_options=None,
         presolve=True, polish="auto", hessian="gauss-newton", free_x0=False,
         parallelization="serial", expand=False, problem=None, cross=False, N0=None) -> IOCResult:
    """Fit ``(S, R)`` to what was observed: inputs, states and utility (docs/design.md §3.4).

    Parameters
    ----------
    dataset : Dataset
    system : LinearSystem, control.StateSpace or (A, B), optional
        The dynamics (model-based method); defaults to ``dataset.system``.
    callback : callable, optional
        ``callback(i, total, note)`` progress hook (stages: warm start, build, IPOPT, check).
    objective : {"input", "state", "both"}
        Which of (a) the input residuals and (b) the state output error to fit. The default
        ``"input"`` is as accurate as the others and much faster (the noise sweep of
        docs/trajectory.md); (b) does not use the measured ``u`` at all.
    utility : {"auto", True, False}
        (c) the utility residuals: on whenever the data carry utility (``"auto"``).
    weights : dict, optional
        Weights of the terms ``"input"``, ``"state"``, ``"utility"`` (default 1 each; each
        term is normalised by the sum of squares of the data it fits).
    warm_start : {"convex", None}
        ``"convex"``: start from the ``sdp`` method when it is importable and
        succeeds, else from ``S0``/``R0`` (``diagnostics["warm_start"]`` says which). Where the
        fit cannot improve on the convex start it returns that start: when every solve fails, or
        (without the state term) when it ends at a worse data misfit (``diagnostics["returned"]``).
    S0, R0 : array_like or float, optional
        Starting cost (default identity); a scalar means that multiple of ``I``.
    R_fixed : array_like, optional
        Keep ``R`` fixed at this value (a restriction when m > 1).
    shooting_interval : int
        Samples per multiple-shooting segment of the state objective.
    eps : float
        ``R = L_R L_R' + εI`` in balanced units.
    max_iter, tol : optional
        IPOPT's ``max_iter`` and ``tol`` (shortcuts for ``ipopt_options``). ``max_iter`` is the
        budget of each solve (the presolve's and the main one): a main solve that spends it returns
        its last iterate with ``converged=False`` and a warning, without the polish.
    ipopt_options : dict, optional
        Passed to IPOPT (override the quiet, tight defaults ``DEFAULT_IPOPT_OPTIONS``).
    presolve : bool
        With the state term on, first fit the input (and utility) terms from the start and
        start the full problem from that fit: the output error is not convex in ``K`` and has
        local minima away from the data's gain.
    polish : {"auto", True, False}
        How ``S`` is parametrised where ``S = L L'`` is degenerate or slow. ``S = L L'`` (the
        diagonal of ``L`` kept non-negative) is degenerate on the boundary of the PSD cone
        (singular ``S``) and ill-conditioned near it, where IPOPT converges sublinearly or stops
        at a loose point (and with the bounds it crept even inside the cone: 499 iterations at
        n = 12). ``"auto"``: solve with ``S`` free (symmetric) first and keep that solution when
        its ``S`` is PSD and its ``P`` stabilising (it is then also the PSD-constrained optimum,
        and regular there), re-solving from it if IPOPT stopped at its acceptable level; if the
        free optimum is indefinite (or the solve fails), solve with ``S = L L'`` and polish as
        follows, always without the state term and with it only near the boundary
        (``λmin(S) ≤ 1e-3 λmax(S)``) or when IPOPT did not report ``Solve_Succeeded``.
        ``True``: solve with ``S = L L'`` and always polish: re-solve from IPOPT's answer in a
        parametrisation of ``S`` that is regular at the optimum (``S`` free if its optimum is PSD,
        else the face of the PSD cone of the right rank), kept if it is PSD and fits the data at
        least as well. ``False``: ``S = L L'`` alone. If the ``L L'`` solve fails (e.g.
        ``Maximum_Iterations_Exceeded``) the polish is tried from where it stopped, and the
        failure is raised only if that does not converge either. ``diagnostics["polish"]`` says
        what happened (and ``"S_parametrisation"`` which solution was kept).
    hessian : {"gauss-newton", "exact"}
        Hessian of the state term given to IPOPT: Gauss-Newton ``2 J'J`` of its residuals (the
        curvature of the continuity constraints dropped; the other terms and constraints keep
        their exact Hessian) or CasADi's exact one. Both reach the same optimum (same gradients
        and constraints); Gauss-Newton is the faster per solve (docs/design.md §3.4).
    free_x0 : bool
        Estimate each trajectory's initial state instead of simulating from its first
        (measured, possibly noisy) sample.
    parallelization : {"serial", "thread", "openmp"}
        How CasADi evaluates the shooting segments.
    expand : bool
        Expand the whole NLP to SX (faster iterations, much slower set-up for long data).
    problem : Problem, optional
        The fit's problem when ``dataset`` is its data: the warm start then shares its statistics.
    cross : bool or "minimal"
        Fit a cost with a cross term ``x'Sx + 2x'Nu + u'Ru`` (docs/design.md §3.7): ``N`` among the
        unknowns, ``S`` parametrised through the Schur complement ``S - NR⁻¹N' ⪰ 0`` (so the whole
        block ``[[S, N], [N', R]]`` is PSD), the gain ``K = R⁻¹(B'P + N')`` (discrete
        ``(R + B'PB)⁻¹(B'PA + N')``) and the utility rows with ``2x'Nu``. With ``N`` free any
        stabilising gain is optimal for some cost: the family the data leave open is ``sdp``'s
        (its cross-term fit is the start and decides it; refused without a member rule),
        ``"minimal"`` starts from its member of least ``‖N‖`` and keeps to it along the open
        directions.
    N0 : array_like, optional
        Starting cross weight with ``cross`` and no convex start (default zero; internal: the presolve).
    normalize : {None, "trace", "priess", "priess-relaxed", "fixed"}
        Without utility only the gain is determined. ``None``: raise
        :class:`~ioc.errors.NotIdentifiableError` naming the dimension of the family of costs with
        that gain (the scale alone is fixed by ``tr(R) = tr(R0)``); ``"trace"`` (``tr(R) = tr(R0)``),
        ``"priess-relaxed"`` (``R ⪰ I``) or ``"fixed"`` (``R = R_fixed``): return the member nearest
        the start with a warning. ``"priess"`` (Priess et al.'s LMI, with ``S ⪰ I``) is not imposed
        by this fit and raises :class:`~ioc.errors.InputError`.

    Returns
    -------
    IOCResult
        ``K``, ``P`` are python-control's re-solve for the recovered ``(S, R)``. Diagnostics:
        ``return_status``, ``iter_count``, ``objective_terms`` (final value of each term),
        ``solve_seconds``, ``warm_start``, ``care_residual``, ``gain_consistency``,
        ``solver_notes`` (IPOPT's status notes: an acceptable-level stop, a rescued solve) and
        ``returned`` (the fit's optimum, or the convex start and why). ``extras["accuracy"]``: the
        accuracy the fit's stopping test accepts (:func:`.nlp.stopping_accuracy`), the floor of its
        certificate.

    Raises
    ------
    InputError
        Missing system, bad options.
    NotIdentifiableError
        No utility and the gain leaves a family of costs (``normalize=None``).
    SolverError
        IPOPT failed (its return status is in the message), or it converged to a
        non-stabilising Riccati solution, and there is no convex start to return instead.
    """
    n, m = dataset.n, dataset.m
    if objective not in OBJECTIVES:
        raise InputError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if utility not in ("auto", True, False):
        raise InputError(f"utility must be 'auto', True or False, got {utility!r}")
    if utility is True and not dataset.has_utility:
        raise InputError("utility=True but the data carry no measured utility (xi)")
    if normalize == "priess":  # the published LMI's S ⪰ I is no constraint of this fit: not silently dropped
        raise InputError("trajectory: normalize='priess' is Priess et al.'s LMI (S ⪰ I, R ⪰ I, least condition "
                         "bound), which the trajectory fit does not impose; use normalize='priess-relaxed' (R ⪰ I), "
                         "or the sdp method for the LMI")
    # normalize None: the scale (without utility) is tr(R) = tr(R0) and a family of costs is refused;
    # trace / priess / fixed: the scale is tr(R) = tr(R0) / R ⪰ I / R = R_fixed and one member is returned.
    ambiguous = "raise" if normalize is None else "warn"
    if hessian not in ("gauss-newton", "exact"):
        raise InputError(f"hessian must be 'gauss-newton' or 'exact', got {hessian!r}")
    if polish not in ("auto", True, False):
        raise InputError(f"polish must be 'auto', True or False, got {polish!r}")
    if int(shooting_interval) < 1:
        raise InputError(f"shooting_interval must be at least 1, got {shooting_interval!r}")
    terms = list(OBJECTIVES[objective])
    use_utility = dataset.has_utility and utility is not False
    if use_utility:
        terms.append("utility")
    w = {"input": 1.0, "state": 1.0, "utility": 1.0}
    for key, val in (weights or {}).items():
        if key not in w or not np.isfinite(val) or val < 0:
            raise InputError(f"weights: unknown term {key!r} or invalid weight {val!r}")
        w[key] = float(val)
    terms = [t for t in terms if w[t] > 0]
    if not terms:
        raise InputError("every objective term is switched off (all weights zero)")
    S0 = sym(matrix_option(1.0 if S0 is None else S0, "S0", n))
    R0 = sym(matrix_option(1.0 if R0 is None else R0, "R0", m))
    Rfix = None if R_fixed is None else sym(matrix_option(R_fixed, "R_fixed", m))
    if Rfix is not None and np.linalg.eigvalsh(Rfix).min() <= 0:
        raise InputError("R_fixed must be positive definite")
    warnings = []
    # IPOPT's status notes: how the solve went, not what the answer means (its accuracy enters the
    # certificate's floor, and a solve stopped short is restarted there): diagnostics, not warnings
    notes = []

    # 1. start (with a cross term: sdp's fit with it, which also decides the family the data leave open)
    progress(0, 4, "warm start")
    if cross and N0 is not None:  # the presolve's start: the outer fit has decided the family
        S_init, R_init, N_init, ws_note, cross_family = S0, R0, np.asarray(N0, float).reshape(n, m), \
            "S0/R0/N0 (given)", 0
    else:
        S_init, R_init, N_init, ws_note, cross_family = nlp.warm_start(
            dataset, system, warm_start, S0, R0, problem, cross=cross, normalize=normalize, R_fixed=Rfix)
    if Rfix is not None:
        if not use_utility:  # same gain: rescale the start to R's scale
            f = np.trace(Rfix) / np.trace(R_init)
            S_init, N_init = S_init * f, None if N_init is None else N_init * f
        R_init = Rfix
    elif not use_utility:
        scale = (1.0 / np.linalg.eigvalsh(R_init).min() if normalize in PRIESS_RULES
                 else np.trace(R0) / np.trace(R_init))
        S_init, R_init = S_init * scale, R_init * scale
        N_init = None if N_init is None else N_init * scale
    # the convex answer as it stands (the same gain, on the fit's scale): returned where the fit cannot
    # improve on it. Not with R fixed under utility (then the start is not the convex answer) nor for m > 1
    # without utility (R replaced by R_fixed changes the gain)
    keep_start = ws_note.startswith("convex") and (Rfix is None or (m == 1 and not use_utility))
    try:
        K_init, P_init = lqr(system, S_init, R_init, N=N_init)
    except SolverError:
        keep_start = False  # nudged off the convex answer: no longer it
        S_init = S_init + 1e-6 * max(np.trace(S_init) / n, 1.0) * np.eye(n)
        K_init, P_init = lqr(system, S_init, R_init, N=N_init)
    start = (S_init, R_init, K_init, P_init, N_init) if keep_start else None

    family_dim = 0
    if cross:
        # the family with N free is sdp's (its cross-term fit refused it above where no member rule is given);
        # without that fit, the gain alone leaves undetermined_with_cross(n, m) directions
        family_dim = cross_family
        if family_dim is None:  # sdp's cross fit failed: the gain alone leaves this much (utility: unknown)
            family_dim = 0 if use_utility else undetermined_with_cross(n, m)
            if not use_utility and normalize is None and cross != "minimal":
                raise NotIdentifiableError(
                    f"trajectory: not identifiable: with the cross weight N free, any stabilising gain is optimal "
                    f"for some cost (the gain alone leaves {family_dim} directions open up to scale); measure the "
                    "utility on exploratory samples, or pass cross='minimal' or normalize='trace', "
                    "'priess-relaxed' or 'fixed' to return one member", dimension=family_dim)
        if family_dim > 0:
            warnings.append(f"trajectory: the cost is determined only up to a {family_dim}-dimensional family "
                            "(with N free, any stabilising gain is optimal for some cost); returned the member "
                            "nearest the start, " + ("sdp's member of least ||N||" if cross == "minimal"
                                                     else "sdp's member under the normalize rule"
                                                     if ws_note.startswith("convex") else "S0/R0/N0"))
    elif not use_utility:
        family_dim = dim = gain_family_dimension(system, K_init, R_fixed=Rfix is not None)
        if dim > 0:
            msg = (f"trajectory: without measured utility the data determine only the gain K; the costs "
                   f"giving that gain form a {dim}-dimensional family after fixing the scale")
            if ambiguous == "raise":
                raise NotIdentifiableError(msg + "; measure the utility xi on some samples (or pass normalize="
                                           "'trace', 'priess-relaxed' or 'fixed' to accept one member)", dimension=dim)
            warnings.append(msg + "; the returned (S, R) is one member of it (the one nearest the start)")

    # the output error is not convex in K: start it where the input (and utility) fit ends
    presolve_note, presolve_iters = None, 0
    if presolve and "state" in terms:
        try:
            pre = _fit(dataset, system, lambda *a: None, objective="input", utility=utility, weights=weights,
                       warm_start=None, S0=S_init, R0=R_init, normalize=normalize or "trace", R_fixed=R_fixed,
                       eps=eps, tol=tol, max_iter=max_iter, ipopt_options=ipopt_options, polish="auto",
                       cross=cross, N0=N_init)
            S_init, R_init, K_init, P_init, N_init = pre.S, pre.R, pre.K, pre.P, pre.N
            presolve_iters = pre.iterations
            presolve_note = f"input fit: {pre.iterations} iterations, {pre.diagnostics['return_status']}"
        except SolverError as exc:
            presolve_note = f"input fit failed ({exc}); starting from the warm start"

    # 2. build
    progress(1, 4, "building the NLP")
    data = prepare(dataset, system, R_init, use_input="input" in terms, use_state="state" in terms,
                   use_utility="utility" in terms, L=int(shooting_interval), cross=bool(cross))
    sc = data.scaling
    St0, Rt0, Pt0 = sc.cost(S_init, R_init, P_init)
    Nt0 = None
    if cross:  # the parametrised part is the Schur complement S̃ - ÑR̃⁻¹Ñ' (⪰ 0 for a start in the cone)
        Nt0 = sc.cross_weight(N_init)
        St0 = eig_floor(sym(St0 - Nt0 @ np.linalg.solve(Rt0, Nt0.T)))[0]
    Rfix_t = None if Rfix is None else sc.input_weight(Rfix)
    trace_target = None if (use_utility or Rfix is not None or normalize in PRIESS_RULES) else float(np.trace(R0))
    # R ⪰ I (Priess) without utility: R̃ = L L' + Du I Du / c in balanced units, else L L' + εI
    R_floor = sc.input_weight(np.eye(m)) if (normalize in PRIESS_RULES and not use_utility) else eps * np.eye(m)
    K_init_t = sc.gain(K_init)
    rest0 = [] if Rfix is not None else [tril_values(np.linalg.cholesky(Rt0 - R_floor + 1e-12 * np.eye(m)))]
    rest0 = np.concatenate(rest0 + ([] if Nt0 is None else [Nt0.ravel()]) + [vech(Pt0)])
    opts = dict(DEFAULT_IPOPT_OPTIONS)
    if max_iter is not None:
        opts["max_iter"] = int(max_iter)
    if tol is not None:
        opts["tol"] = float(tol)
    opts.update(ipopt_options or {})
    setup = Setup(data=data, terms=tuple(terms), weights=w, R_fixed=Rfix_t, trace_target=trace_target,
                  R_floor=R_floor, K_init=K_init_t, ipopt=opts, parallelization=parallelization, free_x0=free_x0,
                  expand=expand,
                  # an undetermined family (accepted with a normalize rule): a faint pull towards the
                  # start makes the member unique (the one nearest the start) and the KKT system regular
                  prox_weight=1e-8 if family_dim > 0 else None, gauss_newton=hessian == "gauss-newton",
                  cross=bool(cross))

    # 3. solve. "auto": S free first; its optimum, when PSD (and stabilising), is the PSD-constrained
    # optimum too and regular there, so IPOPT converges quadratically to it. S = L L' with the diagonals
    # kept non-negative is the fall-back for an indefinite free optimum (the constrained one on the
    # boundary of the cone): there IPOPT crept (499 iterations at n = 12 against 1 with S free)
    try:
        progress(2, 4, "IPOPT")
        first, first_note, first_runs = None, None, []
        spent = False
        if polish == "auto":
            first, first_note = _free_first(setup, St0, rest0, system)
            first_runs = [] if first is None else [first]
        if first is not None and first_note is None:
            main = best = first
            status, iters = main.status, main.iters
            polish_iters, polish_runs = 0, []
            polish_note = "not needed (S free from the start: an interior optimum)"
            if status != "Solve_Succeeded":  # stopped at IPOPT's acceptable level: re-solve from there
                polished = nlp.polish(setup, main)
                best, polish_iters, polish_runs = polished.best, polished.iterations, polished.runs
                polish_note = f"S free from the start stopped at {status}; re-solved: {polished.note}"
        else:
            main = nlp.ipopt_solve(setup, CHOL, St0, rest0, None, bounded=True)
            status, iters = main.status, main.iters
            # the caller's own iteration budget, spent: the last iterate, not converged (docs/design.md §5),
            # not a failure
            spent = max_iter is not None and status == "Maximum_Iterations_Exceeded" and np.isfinite(main.xs).all()
            failed = status not in ACCEPTED and not spent
            fail_msg = (f"trajectory: IPOPT did not solve the problem: return status {status} after {iters} "
                        f"iterations")
            if failed and (polish is False or not np.isfinite(main.xs).all()):
                raise SolverError(fail_msg, status=status)

            # polish: S = L L' is degenerate on the boundary of the PSD cone (the objective is flat to
            # fourth order in a vanishing diagonal of L) and ill-conditioned near it, where IPOPT creeps
            # (sublinearly, or stops at a loose point); re-solve in a parametrisation that is regular at
            # the optimum and keep the result only if it is PSD and fits the data at least as well
            lam = np.linalg.eigvalsh(main.St)  # with a cross term: the Schur complement's (the block's boundary)
            near = lam[0] <= _POLISH_RATIO * max(lam[-1], np.finfo(float).tiny)
            if spent:
                run = False  # a polish would spend a budget of its own
            elif polish is True or failed:
                run = True
            elif polish == "auto":
                # in continuous time the state term makes a re-solve cost as much as the solve, and its
                # O(h⁴) probe interpolation (~1e-8) is coarser than IPOPT's tolerance in the L L'
                # parametrisation (~1e-9): re-solve only where needed. In discrete time the state term is
                # exact and cheap, so the polish's accuracy (rounding level) is worth it every time.
                run = "state" not in terms or system.dt is not None or near or status != "Solve_Succeeded"
            else:
                run = False
            best, polish_iters, polish_runs = main, 0, []
            polish_note = "off" if polish is False else "not needed (state term on, S well inside the PSD cone)"
            if spent:
                polish_note = "skipped (the iteration budget was spent)"
                warnings.append(warning_text(
                    f"trajectory: IPOPT spent its budget of max_iter={int(max_iter)} iterations before meeting its "
                    "tolerance; returned the last iterate, not converged; pass a larger max_iter=", ConvergenceWarning))
            if run:
                polished = nlp.polish(setup, main, rescue=failed)
                best, polish_note, polish_iters, polish_runs = (polished.best, polished.note, polished.iterations,
                                                                polished.runs)
            if failed:
                if best is main:
                    raise SolverError(f"{fail_msg}; the polish from there did not converge either ({polish_note})",
                                      status=status)
                notes.append(f"the S = L L' solve stopped with {status} after {iters} iterations; the polish from "
                             f"there converged ({best.status})")
            if first_note is not None:  # the free start was tried first
                polish_note = f"S free from the start: {first_note}; S = L L', then the polish: {polish_note}"
        status = best.status
        if status != "Solve_Succeeded" and not spent:
            notes.append(f"IPOPT stopped at its acceptable level ({status})")

        # 4. read back and check with the forward oracle
        progress(3, 4, "checking")
        # the main stage: the free start (when it was tried and not kept) and the L L' solve
        iters += sum(max(r.iters, 0) for r in first_runs if r is not main)
        solve_seconds = main.seconds + sum(r.seconds for r in polish_runs + first_runs if r is not main)
        S, R, P_fit = sc.cost(best.S_full, best.Rt, best.Pt, inverse=True)
        N = None if best.Nt is None else sc.cross_weight(best.Nt, inverse=True)
        if Rfix is not None:
            R = Rfix
        if not (np.isfinite(S).all() and np.isfinite(R).all() and np.isfinite(P_fit).all()
                and (N is None or np.isfinite(N).all())):
            raise SolverError("trajectory: IPOPT returned non-finite values", status="non-finite")
        K_fit, riccati = _riccati(system, S, R, P_fit, N)
        closed = _stability(system, K_fit)
        if closed >= (0 if system.dt is None else 1) and not spent:  # a budget's iterate claims no solution
            what = "eigenvalue real part" if system.dt is None else "spectral radius"
            raise SolverError(f"trajectory: IPOPT converged to a non-stabilising Riccati solution (closed-loop "
                              f"{what} {closed:.3g}); try another start", status="non-stabilising")
        K, P = lqr(system, S, R, N=N)
    except SolverError as exc:
        if start is None:
            raise
        # the fit failed where its start, the convex answer, stands: return that start, not exit 4
        return _start_result(start, ws_note, f"the trajectory fit failed ({' '.join(str(exc).split())})",
                             warnings, notes, family_dim)
    # the fit moved from the convex answer to a point that fits the data worse (a flat valley, or a stop
    # short of it): that start stands. Compared on the fit's own objective, whose constraints the start
    # meets (its P solves the Riccati equation), beyond rounding (both exact: the fit's own answer); not
    # with the state term, whose shooting nodes the start does not have
    if start is not None and "state" not in terms and not spent:
        start_fit = nlp.misfit(setup, St0, rest0)
        if best.fit > 2.0 * start_fit + _ROUNDING_MISFIT:
            return _start_result(start, ws_note, f"the trajectory fit ended at a data misfit of {best.fit:.3g}, worse "
                                 f"than its start's {start_fit:.3g}", warnings, notes, family_dim,
                                 iterations=iters)
    diagnostics = {
        "return_status": status,
        "iter_count": iters,
        "objective": objective,
        "terms": terms,
        "weights": {t: w[t] for t in terms},
        "objective_terms": {name: float(v) for name, v in zip(best.layout.term_names, best.term_values())},
        "solve_seconds": solve_seconds,
        "warm_start": ws_note,
        "presolve": presolve_note,
        "presolve_iterations": presolve_iters,
        "polish": polish_note,
        "polish_iterations": polish_iters,
        "polish_solves": len(polish_runs),
        "S_parametrisation": best.S_param.kind,
        "undetermined_dimension": family_dim,
        "cross": cross,
        "scale": "utility" if use_utility else ("R fixed" if Rfix is not None else "R ⪰ I" if normalize in PRIESS_RULES
                                                else f"tr(R) = {np.trace(R0):g}"),
        "care_residual" if system.dt is None else "dare_residual":
            float(np.linalg.norm(riccati) / max(np.linalg.norm(S), np.linalg.norm(P_fit), 1e-300)),
        "gain_consistency": gain_error(K_fit, K),
        "closed_loop_max_real" if system.dt is None else "closed_loop_spectral_radius": _stability(system, K),
        "n_variables": main.n_variables,
        "n_constraints": main.n_constraints,
        "shooting_segments": data.segments,
        "samples": int(dataset.n_samples),
        "solver_notes": notes,
        "returned": "the fit's optimum",
    }
    progress(4, 4, status)
    # the state term's relative misfit bounds how well its interpolated probe lets the cost be fitted
    # (O(h⁴), ~1e-8, in continuous time): the certificate's floor for this method
    state_term = diagnostics.get("objective_terms", {}).get("state")
    # and the accuracy the returned point has by the solve's own stopping test (the floor may be no finer)
    extras = {"accuracy": max(float(np.sqrt(max(state_term, 0.0))) if state_term is not None else 0.0,
                              float(best.accuracy))}
    return IOCResult("trajectory", S=S, R=R, P=P, K=K, converged=not spent,
                     iterations=iters + presolve_iters + polish_iters,
                     warnings=warnings, diagnostics=diagnostics, extras=extras, N=N)


def _start_result(start, ws_note, why, warnings, notes, family_dim, iterations=0) -> IOCResult:
    """The convex warm start returned as the answer, where the fit cannot improve on it (``why``)."""
    S, R, K, P, N = start
    from ..sdp import CONSISTENT_RTOL  # the convex answer's own accuracy (sdp states it)

    note = f"the convex warm start (sdp's answer): {why}"
    diagnostics = {"return_status": None, "iter_count": int(iterations), "warm_start": ws_note,
                   "undetermined_dimension": family_dim, "solver_notes": notes + [note], "returned": note}
    return IOCResult("trajectory", S=S, R=R, P=P, K=K, converged=True, iterations=int(iterations),
                     warnings=warnings, diagnostics=diagnostics, extras={"accuracy": CONSISTENT_RTOL}, N=N)


def _free_first(setup, St0, rest0, system):
    """The solve with ``S`` free from the start: ``(solution, None)`` if usable, else ``(solution or None, why)``.

    Usable: IPOPT solved it, its ``S`` is PSD (then it is the PSD-constrained optimum as well)
    and its ``P`` the stabilising solution of the Riccati equation.
    """
    try:
        sol = nlp.ipopt_solve(setup, FREE, St0, rest0, None, bounded=False)
    except SolverError as exc:
        return None, f"failed ({exc})"
    if sol.status not in ACCEPTED or not np.isfinite(sol.xs).all():
        return sol, f"IPOPT stopped with {sol.status}"
    lam = np.linalg.eigvalsh(sol.St)
    if lam[0] < 0:
        return sol, f"indefinite (λmin/λmax = {lam[0] / max(lam[-1], np.finfo(float).tiny):.1e})"
    A, B = setup.data.A, setup.data.B  # balanced: the closed loop's eigenvalues are the same
    Nt = np.zeros(B.shape) if sol.Nt is None else sol.Nt
    if system.dt is None:
        closed = np.linalg.eigvals(A - B @ np.linalg.solve(sol.Rt, B.T @ sol.Pt + Nt.T)).real.max()
    else:
        closed = np.abs(np.linalg.eigvals(A - B @ np.linalg.solve(sol.Rt + B.T @ sol.Pt @ B,
                                                                  B.T @ sol.Pt @ A + Nt.T))).max()
    if not closed < (0 if system.dt is None else 1):
        return sol, "not the stabilising Riccati solution"
    return sol, None


def _riccati(system, S, R, P, N=None):
    """The gain of the value kernel ``P`` and the Riccati residual (CARE or DARE), cross term ``N``."""
    A, B = system.A, system.B
    N = np.zeros(B.shape) if N is None else N
    if system.dt is None:
        K = np.linalg.solve(R, B.T @ P + N.T)
        return K, A.T @ P + P @ A - (P @ B + N) @ K + S
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
    return K, A.T @ P @ A - P - (A.T @ P @ B + N) @ K + S


def _stability(system, K) -> float:
    """Largest real part (continuous) or modulus (discrete) of the closed-loop eigenvalues."""
    lam = np.linalg.eigvals(system.A - system.B @ K)
    return float(lam.real.max() if system.dt is None else np.abs(lam).max())


def _solve(problem) -> IOCResult:
    o = opt.resolve_normalization(dict(problem.options), "trajectory")
    o.pop("cross_fitted", None)  # the certificate's refit of a cross-term fit says so to its form test, not here
    Ru = problem.reduced_utility()
    if Ru is not None and o.get("utility") is not False and o.get("normalize") is None and o.get("R_fixed") is None \
            and not o.get("cross"):  # with a cross term the family is sdp's with it (decided by the fit's start)
        # with utility the scale is fixed, but the utility may still leave a family open (utility only
        # on an expert trajectory that excites a subspace): the same decision as sdp's, against the noise

        # a function of the statistics alone: computed once for the fit and the certificate's restart of it
        _, lin = problem._cached(("trajectory", "identifiable"),
                                 lambda: solve_model_based_against_noise(problem, problem.gain(), Ru, rtol=1e-9))
        if lin.dimension > 0:
            raise NotIdentifiableError(
                f"trajectory: not identifiable: the gain and the measured utility determine the cost only up to a "
                f"{lin.dimension}-dimensional family (beyond what the data's noise allows); measure the utility on "
                "exploratory samples, or pass normalize='trace', 'priess-relaxed' or 'fixed' to return one member",
                dimension=int(lin.dimension))
    return _fit(problem.dataset, problem.system, problem.progress, problem=problem, **o)


def _choice_bool(*words):
    return opt.bool_or(*words)


OPTIONS = (
    opt.Option("objective", "input", "which terms to fit: input residuals (a), simulated states (b), or both",
               opt.choice(*OBJECTIVES), choices=tuple(OBJECTIVES)),
    opt.Option("utility", "auto", "fit the utility residuals (c): auto (when measured), true or false",
               _choice_bool("auto")),
    opt.Option("weights", None, "weights of the terms {'input', 'state', 'utility'} (default 1 each)", opt.mapping,
               cli=False),
    opt.Option("warm_start", "convex", "start from the convex (sdp) solution, or none",
               opt.choice("convex", None, "none"), choices=("convex", "none")),
    opt.S0, opt.R0, opt.NORMALIZE, opt.R_FIXED, opt.CROSS,
    opt.Option("shooting_interval", 50, "samples per multiple-shooting segment of the state term", opt.integer(1),
               metavar="N"),
    opt.EPS.default_to(1e-10),
    opt.MAX_ITER, opt.TOL,
    opt.Option("ipopt_options", None, "IPOPT options (override the quiet, tight defaults)", opt.mapping, cli=False),
    opt.Option("presolve", True, "with the state term, first fit the input (and utility) terms", opt.boolean),
    opt.Option("polish", "auto", "re-solve in a parametrisation of S regular at the optimum: auto, true or false",
               _choice_bool("auto")),
    opt.Option("hessian", "gauss-newton", "Hessian of the state term: gauss-newton or exact",
               opt.choice("gauss-newton", "exact"), choices=("gauss-newton", "exact")),
    opt.Option("free_x0", False, "estimate each trajectory's initial state", opt.boolean),
    opt.Option("parallelization", "serial", "how CasADi evaluates the shooting segments",
               opt.choice("serial", "thread", "openmp"), choices=("serial", "thread", "openmp")),
    opt.Option("expand", False, "expand the whole NLP to SX", opt.boolean),
)

def _influence(problem, result):
    """Per-block influences from the fit's own Gauss–Newton information (:mod:`.uncertainty`, docs/design.md §8)."""

    if result.N is not None:
        raise NotIdentifiableError("trajectory: the linearized influence of a fit with a cross term is not "
                                   "implemented; use uncertainty='bootstrap'")
    return influence(problem, result)


def _deleted(problem, result, groups, weight):
    """The certificate's deleted-group answers from the fit's own linearisation (:mod:`.uncertainty`)."""
    if result.N is not None:  # its cross term is held fixed by the certificate (a model-based fit)
        raise NotIdentifiableError("trajectory: the linearisation of a fit with a cross term is not implemented")
    return deleted_answers(problem, result, groups, weight)


def _restarted(problem, result):
    """The certificate's restart: the answer one Gauss–Newton step on (its own linearisation, :mod:`.uncertainty`)."""
    if result.N is not None:
        raise NotIdentifiableError("trajectory: the linearisation of a fit with a cross term is not implemented")
    return restarted(problem, result)


METHOD = Method("trajectory", "CasADi/IPOPT fit of inputs, states and utility", model_based=True, needs_probe=False,
                options=OPTIONS, solve=_solve, discrete=True, influence=_influence, deleted=_deleted,
                restart=_restarted)
