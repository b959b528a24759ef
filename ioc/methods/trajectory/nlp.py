"""The trajectory fit's nonlinear program: building it, solving it with IPOPT, the polish, the warm start.

All in balanced units (:class:`~ioc.methods.trajectory.data.TrajectoryData`). CasADi is
imported inside the functions, so importing this module costs only numpy.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ...core.linalg import eig_floor, sym, vech_size
from ...errors import InputError, IOCError, NotIdentifiableError, SolverError
from .data import TrajectoryData
from .symbolic import FREE, SParam, riccati_sx, step_matrices_sx, sym_sx, tril, vech_col

__all__ = ["DEFAULT_IPOPT_OPTIONS", "ACCEPTED", "Setup", "Layout", "SolveResult", "Polished", "build_nlp",
           "ipopt_solve", "misfit", "stopping_accuracy", "polish", "warm_start"]

#: IPOPT defaults (quiet, tight: the problem is balanced, so the tolerances are relative).
DEFAULT_IPOPT_OPTIONS = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-12,
    "acceptable_tol": 1e-9,
    "acceptable_iter": 10,
    "max_iter": 500,
    "mu_strategy": "adaptive",
}

#: IPOPT return statuses that count as a solution.
ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class Setup:
    """What the main solve and the polish share: the data, the terms, the scale and IPOPT's options.

    Attributes
    ----------
    data : TrajectoryData
        The balanced data and model.
    terms : tuple of str
        Objective terms switched on (``"input"``, ``"state"``, ``"utility"``).
    weights : dict
        Weight of every term (by name).
    R_fixed : ndarray or None
        ``R̃`` when ``R`` is fixed (balanced).
    trace_target : float or None
        ``tr(R)`` (original units) when the scale is fixed by the trace.
    R_floor : ndarray
        ``R̃ = L_R L_R' + R_floor`` (``εI``, or the balanced identity for ``R ⪰ I``).
    K_init : ndarray
        Starting gain (balanced): the lifted gain's start and the size of the closed loop.
    ipopt : dict
        IPOPT options.
    parallelization : str
        How CasADi maps the shooting segments.
    free_x0 : bool
        Each trajectory's first node free (else fixed at the first sample).
    expand : bool
        Expand the NLP to SX.
    prox_weight : float or None
        Weight of the pull towards the start (an undetermined family accepted with a rule).
    gauss_newton : bool
        Gauss-Newton Hessian of the state term.
    cross : bool
        A cost with a cross term ``x'Sx + 2x'Nu + u'Ru``: ``Ñ`` among the unknowns and the
        parametrisation of ``S`` that of the Schur complement ``S - NR⁻¹N'`` (docs/design.md §3.7).
    """

    data: TrajectoryData
    terms: tuple
    weights: dict
    R_fixed: np.ndarray | None
    trace_target: float | None
    R_floor: np.ndarray
    K_init: np.ndarray
    ipopt: dict
    parallelization: str = "serial"
    free_x0: bool = False
    expand: bool = False
    prox_weight: float | None = None
    gauss_newton: bool = False
    cross: bool = False


@dataclass(frozen=True)
class Layout:
    """Where the unknowns sit in the NLP's variable vector, and how to read the solution back.

    ``x = [θ, K (with the state term), nodes of every shooting group]`` with
    ``θ = [parameters of S, tril L_R (unless R is fixed), vec N (row-major, with a cross term), vech P]``;
    with a cross term the parameters of ``S`` are those of its Schur complement ``S - NR⁻¹N'``.

    Attributes
    ----------
    n_theta, nS, nSp, nR : int
        Length of ``θ``, of ``vech P``, of the parameters of ``S`` and of ``tril L_R`` (0 if fixed).
    node_slices : list of slice
        Each shooting group's nodes in ``x``.
    node_guess : ndarray
        Starting values of ``[K, nodes]``.
    node_fixed : ndarray of bool
        Which node entries are fixed (each trajectory's first sample, unless ``free_x0``).
    terms : casadi.Function
        ``x ↦`` the value of every term (``term_names``), without weights.
    term_names : list of str
    n_g_theta : int
        Number of constraints on ``θ`` alone (Riccati equation, trace).
    hess_lag : casadi.Function or None
        The Gauss-Newton Hessian of the Lagrangian, when used.
    nN : int
        Length of ``vec N`` (0 without a cross term).
    """

    n_theta: int
    nS: int
    nSp: int
    nR: int
    node_slices: list
    node_guess: np.ndarray
    node_fixed: np.ndarray
    terms: object
    term_names: list
    n_g_theta: int
    hess_lag: object = None
    nN: int = 0


@dataclass(frozen=True)
class SolveResult:
    """One IPOPT solve: its status, the solution and the balanced ``(S̃, R̃, P̃)`` (and ``Ñ``).

    With a cross term ``St`` is the Schur complement ``S̃ - ÑR̃⁻¹Ñ'`` (the parametrised, PSD
    part; :attr:`S_full` is the state weight itself) and ``Nt`` the cross weight.

    ``fit`` is the weighted data misfit (without the pull towards the start), to compare
    parametrisations. ``accuracy`` is how far the returned point may be from the optimum by the
    fit's own stopping test (:func:`stopping_accuracy`).
    """

    status: str
    iters: int
    seconds: float
    xs: np.ndarray
    layout: Layout
    S_param: SParam
    St: np.ndarray
    Rt: np.ndarray
    Pt: np.ndarray
    fit: float
    n_variables: int
    n_constraints: int
    accuracy: float = 0.0
    Nt: np.ndarray | None = None

    @property
    def S_full(self) -> np.ndarray:
        """The balanced state weight ``S̃`` (with a cross term ``St + Ñ R̃⁻¹ Ñ'``)."""
        if self.Nt is None:
            return self.St
        return sym(self.St + self.Nt @ np.linalg.solve(self.Rt, self.Nt.T))

    @property
    def rest(self) -> np.ndarray:
        """``[tril L_R, vec N, vech P]``: the part of ``θ`` that does not depend on the parametrisation of S."""
        return self.xs[self.layout.nSp:self.layout.n_theta]

    @property
    def nodes(self) -> np.ndarray:
        """``[K, nodes]``: everything after ``θ``."""
        return self.xs[self.layout.n_theta:]

    def term_values(self) -> list:
        vals = self.layout.terms(self.xs)
        return list(vals) if isinstance(vals, (list, tuple)) else [vals]


@dataclass(frozen=True)
class Polished:
    """The outcome of :func:`polish`.

    Attributes
    ----------
    best : SolveResult
        The polished solve if kept, else the main one.
    kept : bool
        Whether a polish candidate replaced the main solve.
    note : str
    iterations : int
        IPOPT iterations of the polish runs.
    runs : list of SolveResult
        Every polish run.
    """

    best: SolveResult
    kept: bool
    note: str
    iterations: int
    runs: list


def build_nlp(setup: Setup, S_param: SParam, prox=None):
    """The NLP of docs/design.md §3.4 in balanced units (continuous or discrete time, as ``setup.data.dt``).

    Returns ``(nlp, layout)`` with ``nlp = {"x", "f", "g"}`` for CasADi's ``nlpsol`` and
    ``layout`` (:class:`Layout`) the slices, bounds and term functions needed to set it up and
    read it back. ``prox = (θ₀, w)`` adds a pull ``w‖θ - θ₀‖²/‖θ₀‖²`` towards the start.
    """
    import casadi as ca

    data, terms, weights, R_fixed_t = setup.data, setup.terms, setup.weights, setup.R_fixed
    A, B = data.A, data.B
    n, m = B.shape
    nS, nR = vech_size(n), vech_size(m)

    # θ = [parameters of S, tril L_R (unless R is fixed), vech P], as whole-matrix MX operations: CasADi
    # then differentiates matrix products and one linear solve, not an entry-by-entry SX graph (whose
    # exact Hessian took seconds to build at n = 12 and dominated the fit)
    nSp = S_param.size(n)
    nRp = 0 if R_fixed_t is not None else nR
    nN = n * m if setup.cross else 0
    th = ca.MX.sym("theta", nSp + nRp + nN + nS)
    S = S_param.sx(th[:nSp], n)
    if R_fixed_t is None:
        L_R = tril(th[nSp:nSp + nR], m)
        R = L_R @ L_R.T + ca.DM(setup.R_floor)
    else:
        R = ca.DM(R_fixed_t)
    N = None
    if setup.cross:
        # [[S, N], [N', R]] ⪰ 0 with R ≻ 0 iff the Schur complement S - NR⁻¹N' ⪰ 0: S_param parametrises that
        # complement (PSD, free or on a face, as S itself without N), so the polish's logic carries over
        N = ca.reshape(th[nSp + nRp:nSp + nRp + nN], m, n).T     # vec N row-major
        S = S + N @ ca.solve(R, N.T)
    P = sym_sx(th[th.shape[0] - nS:], n)
    # K = R⁻¹(B'P + N') and the CARE A'P + PA - (PB + N) R⁻¹ (B'P + N') + S = 0, or in discrete time
    # K = (R + B'PB)⁻¹ (B'PA + N') and the DARE A'PA - P - (A'PB + N) (R + B'PB)⁻¹ (B'PA + N') + S = 0
    K, riccati = riccati_sx(ca.DM(A), ca.DM(B), P, R, S, data.dt, N)
    g_theta = [vech_col(riccati, n)]                            # upper triangle only
    if setup.trace_target is not None:                          # scale: tr(R) fixed (original units)
        sc = data.scaling                                       # R = c Du⁻¹ R̃ Du⁻¹
        g_theta.append(ca.dot(ca.diag(R), ca.DM(sc.c / sc.du ** 2)) / setup.trace_target - 1.0)

    f_val = {}
    if "input" in terms:                                        # (a) Σ‖u - v + K x‖² / Σ‖u - v‖²
        Z = ca.vertcat(K.T, ca.DM.eye(m))                        # [X̃, W̃] [K'; I] = W̃ + X̃K'
        f_val["input"] = ca.sumsqr(ca.mtimes(ca.DM(data.input_factor), Z)) / data.input_norm
    if "utility" in terms:                                      # (c) Σ(x'Sx + 2x'Nu + u'Ru - ξ)² / Σξ²
        parts = [vech_col(S, n), vech_col(R, m)] + ([ca.vec(N.T)] if N is not None else [])
        z = ca.vertcat(*parts, ca.DM.ones(1))                   # the factor's columns: [Fx, Fu, (2 X⊗U), -ξ]
        f_val["utility"] = ca.sumsqr(ca.mtimes(ca.DM(data.utility_factor), z)) / data.utility_norm
    g_list = [ca.vertcat(*g_theta)]

    node_syms, node_slices, node_guess, node_fixed = [], [], [], []
    offset = th.shape[0]
    if "state" in terms:
        # K lifted to its own variables (tied to θ by the gain formula): the simulation then depends on
        # (node, K) only, so the Hessian of the state term has n + mn directions, not n + dim θ
        k_var = ca.MX.sym("K", m * n)
        K_mx = ca.reshape(k_var, m, n)
        g_list.append(ca.vec(K_mx - K))
        node_syms.append(k_var)
        node_guess.append(np.asarray(setup.K_init, float).T.ravel())  # column-major, as ca.reshape
        offset += m * n
        # one shooting segment: L steps x⁺ = Φx + Gq from the segment's node, an SX function of
        # (node, K); (Φ, G) the exact discretisation of the closed loop for the local cubic probe
        # (q its jets), or in discrete time the closed loop itself (Φ = A - BK, G = B, q = v[k])
        q = m if data.dt is not None else 4 * m
        Ksym = ca.SX.sym("K", m, n)
        norm_cl = np.linalg.norm(A - B @ setup.K_init, 1)
        xk, qk = ca.SX.sym("x", n), ca.SX.sym("q", q)
        Phi, G = ca.SX.sym("Phi", n, n), ca.SX.sym("G", n, q)
        step = ca.Function("step", [xk, qk, Phi, G], [Phi @ xk + G @ qk])
        err, resid = 0, []
        for gi, gr in enumerate(data.groups):
            L, nseg, h = gr.L, gr.nseg, gr.h
            disc_fn = ca.Function("disc", [Ksym], list(step_matrices_sx(A, B, Ksym, h, data.dt, 2 * norm_cl * h)))
            s0, Qs = ca.MX.sym("s", n), ca.MX.sym("Q", q, L)
            Xs, Ms = ca.MX.sym("X", n, L), ca.MX.sym("M", n, L)
            Ph, Gm = ca.MX.sym("Phi", n, n), ca.MX.sym("G", n, q)
            Xhat = step.mapaccum("steps", L)(s0, Qs, Ph, Gm)
            res = (Xhat - Xs) * Ms
            segment = ca.Function("segment", [s0, Qs, Xs, Ms, Ph, Gm],
                                  [Xhat[:, L - 1], ca.sumsqr(res), res]).expand()
            segments = segment.map("segments", setup.parallelization, nseg, [4, 5], [1])
            nodes = ca.MX.sym(f"nodes{gi}", n, nseg)
            # the discretisation depends on K only: once per group, shared by every segment
            Phi_K, G_K = disc_fn(K_mx)
            x_end, seg_err, seg_res = segments(nodes, ca.DM(gr.Q), ca.DM(gr.X), ca.DM(gr.mask), Phi_K, G_K)
            err = err + seg_err
            resid.append(ca.vec(seg_res))
            if gr.cont_node.size:                                 # continuity between segments
                g_list.append(ca.vec(nodes[:, gr.cont_node.tolist()] - x_end[:, gr.cont_seg.tolist()]))
            node_syms.append(ca.vec(nodes))
            node_slices.append(slice(offset, offset + n * nseg))
            node_guess.append(gr.nodes.T.ravel())
            fixed = np.zeros((nseg, n), bool)
            fixed[gr.first] = not setup.free_x0                   # simulated from the first sample
            node_fixed.append(fixed.ravel())
            offset += n * nseg
        f_val["state"] = err / data.state_norm
    f = sum(weights[name] * f_val[name] for name in f_val)
    if prox is not None:
        f = f + prox[1] * ca.sumsqr(th - prox[0]) / max(float(np.sum(prox[0] ** 2)), 1.0)
    x = ca.vertcat(th, *node_syms)
    nlp = {"x": x, "f": f, "g": ca.vertcat(*g_list)}
    hess_lag = None
    if setup.gauss_newton and "state" in terms:
        # Gauss-Newton for the output error: its Hessian 2 J'J (J = ∂ residuals / ∂(nodes, K)), with
        # the curvature of the continuity constraints dropped (their multipliers vanish with the
        # residuals); the exact Hessian of everything else (input, utility, Riccati, gain)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", nlp["g"].shape[0])
        g_cheap = ca.vertcat(g_list[0], g_list[1])               # Riccati (+ trace) and the gain

        lag = lam_f * (f - weights["state"] * f_val["state"]) + ca.dot(lam_g[:g_cheap.shape[0]], g_cheap)
        J = ca.jacobian(ca.vertcat(*resid), x)
        H = ca.hessian(lag, x)[0] + (2 * weights["state"] / data.state_norm) * lam_f * ca.mtimes(J.T, J)
        hess_lag = ca.Function("nlp_hess_l", [x, ca.MX.sym("p", 0), lam_f, lam_g], [ca.triu(H)])
    layout = Layout(
        n_theta=th.shape[0], nS=nS, nSp=nSp, nR=0 if R_fixed_t is not None else nR,
        node_slices=node_slices,
        node_guess=np.concatenate(node_guess) if node_guess else np.zeros(0),
        node_fixed=np.concatenate(node_fixed) if node_fixed else np.zeros(0, bool),
        terms=ca.Function("terms", [x], list(f_val.values())), term_names=list(f_val),
        n_g_theta=int(sum(gg.shape[0] for gg in g_theta)), hess_lag=hess_lag, nN=nN)
    return nlp, layout


def ipopt_solve(setup: Setup, S_param: SParam, St_start, rest0, nodes0, *, bounded: bool) -> SolveResult:
    """Build the NLP with the parametrisation ``S_param`` of ``S`` and solve it with IPOPT.

    ``rest0`` are the starting ``[tril L_R, vec N, vech P]`` (balanced; ``vec N`` with a cross term),
    ``nodes0`` the shooting nodes (``None``: the measured states). ``bounded`` keeps the diagonals of
    ``L_S`` and ``L_R`` non-negative (the main solve); the polish is unbounded (its ``S`` is checked afterwards and
    ``R = L_R L_R' + εI`` is positive definite for any sign). IPOPT's exceptions become
    :class:`SolverError`.
    """
    import casadi as ca

    n, m = setup.data.B.shape
    theta0 = np.concatenate([S_param.start(St_start, n), rest0])
    prox = None if setup.prox_weight is None else (theta0, setup.prox_weight)
    nlp, lay = build_nlp(setup, S_param, prox)
    nSp, nS, nR, nth = lay.nSp, lay.nS, lay.nR, lay.n_theta
    x0 = np.concatenate([theta0, lay.node_guess if nodes0 is None else nodes0])
    lbx = np.full(x0.size, -np.inf)
    ubx = np.full(x0.size, np.inf)
    if bounded:
        if S_param.kind == "chol":
            lbx[np.cumsum(np.arange(1, n + 1)) - 1] = 0.0  # the diagonal in the row-wise tril vector
        if nR:
            lbx[nSp + np.cumsum(np.arange(1, m + 1)) - 1] = 0.0
    for sl, fixed in zip(lay.node_slices, np.split(lay.node_fixed, np.cumsum(
            [s.stop - s.start for s in lay.node_slices])[:-1]) if lay.node_slices else []):
        idx = np.arange(sl.start, sl.stop)[fixed]
        lbx[idx] = ubx[idx] = x0[idx]
    ng = nlp["g"].shape[0]
    nlp_opts = {"ipopt": setup.ipopt, "print_time": False, "error_on_fail": False, "expand": setup.expand,
                "show_eval_warnings": False}
    if lay.hess_lag is not None:
        nlp_opts["hess_lag"] = lay.hess_lag
    solver = ca.nlpsol("trajectory", "ipopt", nlp, nlp_opts)
    t0 = time.perf_counter()
    try:
        with _interrupts_kept():
            sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.zeros(ng), ubg=np.zeros(ng))
    except RuntimeError as exc:
        raise SolverError(f"trajectory: IPOPT failed: {' '.join(str(exc).split())}", status="error") from None
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()
    if nR:
        LR = np.zeros((m, m))
        LR[np.tril_indices(m)] = xs[nSp:nSp + nR]
        Rt = LR @ LR.T + setup.R_floor
    else:
        Rt = setup.R_fixed
    Nt = xs[nSp + nR:nSp + nR + lay.nN].reshape(n, m).copy() if lay.nN else None
    Pt = np.zeros((n, n))
    Pt[np.triu_indices(n)] = xs[nth - nS:nth]
    vals = lay.terms(xs)
    vals = vals if isinstance(vals, (list, tuple)) else [vals]
    status = str(stats.get("return_status", "unknown"))
    return SolveResult(
        status=status, iters=int(stats.get("iter_count", -1)),
        seconds=time.perf_counter() - t0, xs=xs, layout=lay, S_param=S_param,
        St=sym(S_param.value(xs[:nSp], n)), Rt=Rt, Pt=Pt + np.triu(Pt, 1).T,
        fit=float(sum(setup.weights[k] * float(v) for k, v in zip(lay.term_names, vals))),
        n_variables=int(x0.size), n_constraints=int(ng), accuracy=stopping_accuracy(stats, status, setup.ipopt),
        Nt=Nt)


def stopping_accuracy(stats: dict, status: str, options: dict) -> float:
    """How accurate IPOPT's returned point is: what the fit accepts, or its final infeasibility if larger.

    The fit accepts a point at IPOPT's acceptable level (``acceptable_tol``, 1e-9 by default) as
    well as at ``tol`` (1e-12): which of the two a solve ends with is IPOPT's path (the CPU, the
    start), not a property of the answer, so the accuracy a returned point has is the larger of
    the two. Its final primal and dual infeasibility count when larger (a solve stopped short);
    a status that is no solution and reports none is infinitely inaccurate.
    """
    it = stats.get("iterations") or {}
    final = [float(np.max(np.abs(v[-1]))) for key in ("inf_pr", "inf_du") if len(v := np.ravel(it.get(key, []))) > 0]
    accepted = [float(options.get("tol", 1e-8)), float(options.get("acceptable_tol", 1e-6))]
    if status not in ACCEPTED and not final:
        return float("inf")
    values = final + accepted
    return float(max(values)) if all(np.isfinite(values)) else float("inf")


def misfit(setup: Setup, St, rest) -> float:
    """The weighted data misfit (:attr:`SolveResult.fit`) at balanced ``S̃`` and ``rest = [tril L_R, vec N, vech P]``.

    With a cross term ``S̃`` is the Schur complement ``S̃ - ÑR̃⁻¹Ñ'`` (as :attr:`SolveResult.St`).

    Without the state term (its shooting nodes are variables of their own); the Riccati equation
    is not checked here: ``rest`` must hold the ``P`` of ``(S̃, R̃)``.
    """
    if "state" in setup.terms:
        raise InputError("misfit: the state term's nodes are not given")
    n = setup.data.B.shape[0]
    _, lay = build_nlp(setup, FREE)
    vals = lay.terms(np.concatenate([FREE.start(St, n), rest, lay.node_guess]))
    vals = vals if isinstance(vals, (list, tuple)) else [vals]
    return float(sum(setup.weights[k] * float(v) for k, v in zip(lay.term_names, vals)))


@contextlib.contextmanager
def _interrupts_kept():
    """Ctrl-C during IPOPT raises KeyboardInterrupt once the solve returns.

    Left to Python's handler, CasADi turns the interrupt into an exception inside IPOPT, which
    returns ``NonIpopt_Exception_Thrown`` as if it had failed (with a warning on stderr): the
    interrupt was lost and a sweep went on to its next case. Here the handler only notes it, so
    the interrupt takes effect when this solve ends (a trajectory fit's solves take seconds).
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler if old is None else old)
    if seen:
        raise KeyboardInterrupt


def polish(setup: Setup, main: SolveResult, rescue: bool = False) -> Polished:
    """Re-solve from ``main`` in a parametrisation of ``S`` that is regular at the optimum.

    First ``S`` free (symmetric, unconstrained): if the optimum is PSD it is the PSD-constrained
    optimum too, and Newton converges quadratically to it. If it is indefinite the constrained
    optimum lies on the boundary: re-solve on the face ``S = Q T T' Q'`` of rank ``r`` = the
    number of positive eigenvalues (``Q`` the eigenvectors of the free optimum). A candidate is
    kept only if it is feasible (PSD), IPOPT solved it and it fits the data at least as well as
    ``main`` (with ``rescue``, when ``main`` did not converge, any converged candidate is kept);
    otherwise ``main`` stands.
    """
    runs, note = [], None
    try:
        free = ipopt_solve(setup, FREE, main.St, main.rest, main.nodes, bounded=False)
        runs.append(free)
        cand = None
        if free.status in ACCEPTED:
            lam, Q = np.linalg.eigh(free.St)
            if lam[0] >= 0:
                cand, note = free, "free S (interior optimum)"
            else:
                r = int(np.sum(lam > 0))
                face = ipopt_solve(setup, SParam.face(Q[:, ::-1], r), eig_floor(free.St)[0], free.rest, free.nodes,
                                   bounded=False)
                runs.append(face)
                if face.status in ACCEPTED:
                    cand, note = face, f"rank-{r} face of the PSD cone (free optimum indefinite, " \
                                       f"λmin/λmax = {lam[0] / lam[-1]:.1e})"
                else:
                    note = f"face re-solve failed ({face.status})"
        else:
            note = f"free re-solve failed ({free.status})"
    except SolverError as exc:
        note = f"failed ({exc})"
        cand = None
    iters = sum(max(r_.iters, 0) for r_ in runs)
    if cand is not None and (rescue or cand.fit <= main.fit * (1 + 1e-9) + 1e-300):
        return Polished(cand, True, f"{note}: data misfit {main.fit:.2e} -> {cand.fit:.2e}", iters, runs)
    if cand is not None:
        note = f"{note} fits worse ({cand.fit:.2e} > {main.fit:.2e}); kept the L L' solution"
    return Polished(main, False, f"rejected: {note}", iters, runs)


def warm_start(dataset, system, mode, S0, R0, problem=None, *, cross=False, normalize=None, R_fixed=None):
    """``(S, R, N, note, family)``: the convex solution if asked for and available, else ``(S0, R0, N0)``.

    ``problem``: the fit's own problem, when ``dataset`` is its data: the ``sdp`` solve then reads
    the statistics the fit and its certificate share, instead of computing them once more.
    ``N`` is None without a cross term. With one (``cross`` truthy) the start is ``sdp``'s fit with
    the same ``cross``, ``normalize`` and ``R_fixed``, and its decision on the family the data leave
    open stands (docs/design.md §3.7): its :class:`~ioc.errors.NotIdentifiableError` is raised (as
    the trajectory fit's), whatever ``mode``; ``mode=None`` then only drops its answer as the start.
    ``family``: the dimension of the family it left open beyond the scale (``sdp``'s
    ``diagnostics["undetermined"]``), None without a cross term or where that fit failed.
    """
    N0 = None if not cross else np.zeros((S0.shape[0], R0.shape[0]))
    if mode not in (None, False, "none", "convex", True):
        raise InputError(f"warm_start must be 'convex' or None, got {mode!r}")
    if mode in (None, False, "none") and not cross:
        return S0, R0, N0, "S0/R0 (warm start off)", None
    try:
        from ...data.scaling import Scaling
        from ..problem import prepare
        from ..sdp import METHOD as SDP
    except ImportError as exc:
        return S0, R0, N0, f"S0/R0 (convex warm start unavailable: {exc})", None
    try:
        if cross:
            opts = SDP.validate({"cross": cross, "normalize": normalize, "R_fixed": R_fixed})
        else:  # without utility only the gain is determined: ask for the trace-normalised member
            opts = SDP.validate({} if dataset.has_utility else {"normalize": "trace"})
        scaling = Scaling.decades(dataset)
        if problem is not None and problem.dataset is dataset and scaling.is_identity:
            # the same units as a problem of its own (prepare() would find nothing to rescale)
            res = SDP.solve(dataclasses.replace(problem, method=SDP.name, options=opts, callback=None,
                                                scaling=scaling))
        else:
            sub, scaling = prepare(dataset, SDP, opts, system)
            res = SDP.solve(sub)
            if not scaling.is_identity:
                scaling.result(res)
        S, R = np.asarray(res.S, float), np.asarray(res.R, float)
        N = None if not cross else np.asarray(res.N, float)
        if not (np.isfinite(S).all() and np.isfinite(R).all()) or np.linalg.eigvalsh(sym(R)).min() <= 0 or (
                N is not None and not np.isfinite(N).all()):
            raise SolverError("non-finite S or R not positive definite")
    except NotIdentifiableError as exc:
        if not cross:
            return S0, R0, N0, f"S0/R0 (convex warm start failed: {' '.join(str(exc).split())})", None
        # the family the data leave open with N free: sdp's count, said as this fit's refusal
        msg = str(exc).replace("sdp: ", "trajectory: ", 1).replace("'priess' or", "'priess-relaxed' or")
        raise NotIdentifiableError(msg, dimension=exc.dimension) from None
    except (IOCError, ValueError, np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError, OverflowError) as exc:
        return S0, R0, N0, f"S0/R0 (convex warm start failed: {' '.join(str(exc).split())})", None
    family = int(res.diagnostics.get("undetermined", 0)) if cross else None
    if mode in (None, False, "none"):
        return S0, R0, N0, "S0/R0 (warm start off; sdp --cross decided the family left open)", family
    if cross:
        return sym(S), sym(R), N, "convex (sdp --cross)", family
    return eig_floor(S)[0], sym(R), N, "convex (sdp)", family
