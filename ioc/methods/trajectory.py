"""Trajectory fit of the cost (DESIGN §3.4): a nonlinear program solved by IPOPT through CasADi.

Decision variables (all in balanced units, see below)

- ``L_S`` lower triangular with a non-negative diagonal, ``S = L_S L_S'``;
- ``L_R`` lower triangular with a non-negative diagonal, ``R = L_R L_R' + εI``
  (or ``R`` fixed when ``R_fixed`` is given);
- ``P`` symmetric, tied to ``(S, R)`` by the CARE imposed as equality constraints on its upper
  triangle, ``A'P + PA - P B R⁻¹ B'P + S = 0``; the gain is ``K = R⁻¹ B'P``;
- with the state objective, the gain ``K`` lifted to its own variables (tied by ``K R = B'P``
  through ``K = R⁻¹B'P``) and the states at the multiple-shooting nodes.

Polish. ``S = L_S L_S'`` keeps ``S`` PSD but is degenerate on the boundary of the PSD cone (a
singular ``S``: the objective is flat to fourth order in a vanishing diagonal of ``L_S``) and
ill-conditioned near it, where IPOPT converges sublinearly. A second solve from IPOPT's answer
with ``S`` free (kept if its optimum is PSD) or on the rank-``r`` face ``S = Q T T' Q'`` (if not)
is regular there and exact on noise-free data; it is kept only if it fits the data at least as
well.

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

The state term's Hessian is Gauss-Newton by default (``hessian=``).

Warm start: the convex SDP solution (:func:`ioc.methods.sdp.fit_sdp`) when available, else
``S0``/``R0``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from .. import options as opt
from ..errors import InputError, IOCError, NotIdentifiableError, SolverError
from ..linalg import eig_floor, qr_reduce, sym, vech, vech_size
from ..model import Dataset, LinearSystem, Trajectory, matrix_option
from ..moments import utility_rows
from ..result import IOCResult
from ..riccati import gain_error, lqr
from . import Method

__all__ = ["fit_trajectory", "OBJECTIVES", "DEFAULT_IPOPT_OPTIONS", "gain_family_dimension", "METHOD"]

#: Values of ``objective``: which of the input (a) and state (b) terms are switched on.
OBJECTIVES = {"input": ("input",), "state": ("state",), "both": ("input", "state")}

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
_ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: With the state term, ``polish="auto"`` re-solves only when ``λmin(S) ≤ _POLISH_RATIO · λmax(S)``
#: (near the PSD boundary) or IPOPT did not report ``Solve_Succeeded``.
_POLISH_RATIO = 1e-3

#: Taylor order of the symbolic matrix exponential (after scaling to norm <= 0.1).
_TAYLOR_ORDER = 12


# --------------------------------------------------------------------------------------------
# data preparation (numpy only)
# --------------------------------------------------------------------------------------------

@dataclass
class _Scaled:
    """The problem in balanced units ``x = D x̃``, ``u = E ũ``, cost ``c``·(S, R)."""

    A: np.ndarray
    B: np.ndarray
    d: np.ndarray
    e: np.ndarray
    c: float
    trajectories: list
    input_factor: np.ndarray | None = None    # triangular factor of [X̃, W̃], W = U - V
    input_norm: float = 1.0
    utility_factor: np.ndarray | None = None  # triangular factor of [Fx, Fu, -ξ̃]
    utility_norm: float = 1.0
    groups: list = field(default_factory=list)
    state_norm: float = 1.0

    def to_scaled(self, S, R, P=None):
        D, E = self.d, self.e
        out = [self.c * S * np.outer(D, D), self.c * R * np.outer(E, E)]
        if P is not None:
            out.append(self.c * P * np.outer(D, D))
        return out

    def from_scaled(self, St, Rt, Pt):
        D, E = self.d, self.e
        return (sym(St / np.outer(D, D) / self.c), sym(Rt / np.outer(E, E) / self.c),
                sym(Pt / np.outer(D, D) / self.c))


def _rms(Y):
    r = np.sqrt(np.mean(np.asarray(Y) ** 2, axis=0))
    return np.where(r > 0, r, 1.0)


def _input_jets(V: np.ndarray, h: float) -> np.ndarray:
    """Derivatives ``[v, v', v'', v''']`` at the start of every sample interval (k-1, 4m).

    On interval ``[t_j, t_{j+1}]`` the probe is the cubic through the samples ``j-1 .. j+2``
    (shifted inwards at the ends; quadratic/linear for 3/2 samples).
    """
    k, m = V.shape
    p = min(3, k - 1)
    steps = np.arange(k - 1)
    j0 = np.clip(steps - 1, 0, k - 1 - p)
    off = j0 - steps  # the points sit at τ = off, off+1, ..., off+p (in units of h)
    jets = np.zeros((k - 1, 4 * m))
    for o in np.unique(off):
        tau = o + np.arange(p + 1)
        coef = np.linalg.inv(np.vander(tau, p + 1, increasing=True))  # values -> monomial coefficients
        fact = np.array([np.prod(np.arange(1, q + 1)) / h ** q for q in range(p + 1)])
        deriv = fact[:, None] * coef  # (p+1, p+1): values -> derivatives at τ = 0
        sel = np.flatnonzero(off == o)
        idx = j0[sel][:, None] + np.arange(p + 1)  # (s, p+1)
        vals = V[idx]  # (s, p+1, m)
        der = np.einsum("qp,spm->sqm", deriv, vals)  # (s, p+1, m)
        jets[sel, :(p + 1) * m] = der.reshape(sel.size, -1)
    return jets


def _shooting_groups(trajs, n, m, L):
    """Multiple-shooting layout of the state term, one group per sampling step ``h``.

    Every trajectory is cut into segments of ``L`` steps (the last one zero-padded and masked);
    segment ``j`` starts at node ``j`` and its last simulated state must equal node ``j + 1``.
    """
    groups = {}
    for tr in trajs:
        if not tr.is_uniform:
            raise InputError(f"the state objective needs uniformly sampled trajectories; trajectory "
                             f"{tr.name!r} is not (use objective='input')")
        h = float((tr.t[-1] - tr.t[0]) / (tr.k - 1))
        N = tr.k - 1
        nseg = -(-N // L)
        pad = nseg * L - N
        V = tr.V if tr.V is not None else np.zeros((tr.k, m))
        jets = np.vstack([_input_jets(V, h), np.zeros((pad, 4 * m))])
        target = np.vstack([tr.X[1:], np.zeros((pad, n))])
        mask = np.concatenate([np.ones(N), np.zeros(pad)])
        key = f"{h:.12g}"
        g = groups.setdefault(key, {"h": h, "Q": [], "X": [], "mask": [], "nodes": [], "first": [],
                                    "cont_node": [], "cont_seg": [], "nseg": 0})
        base = g["nseg"]
        g["Q"].append(jets.T)
        g["X"].append(target.T)
        g["mask"].append(mask)
        g["nodes"].append(tr.X[np.arange(nseg) * L].T)
        g["first"].append(base)
        g["cont_node"].append(base + np.arange(1, nseg))
        g["cont_seg"].append(base + np.arange(nseg - 1))
        g["nseg"] += nseg
    out = []
    for g in groups.values():
        out.append({
            "h": g["h"], "L": L, "nseg": g["nseg"],
            "Q": np.hstack(g["Q"]), "X": np.hstack(g["X"]),
            "mask": np.tile(np.concatenate(g["mask"]), (n, 1)),
            "nodes": np.hstack(g["nodes"]), "first": np.array(g["first"], int),
            "cont_node": np.concatenate(g["cont_node"]).astype(int),
            "cont_seg": np.concatenate(g["cont_seg"]).astype(int),
        })
    return out


def _prepare(dataset, system, R_init, *, use_input, use_state, use_utility, L):
    """Balance the data and precompute every data-dependent quantity of the objective."""
    n, m = dataset.n, dataset.m
    X, U = dataset.stacked("X", "U")
    d, e = _rms(X), _rms(U)
    if use_utility:
        xi = np.concatenate([tr.xi[tr.utility_mask] for tr in dataset if tr.xi is not None])
        c = 1.0 / float(_rms(xi[:, None])[0])
    else:  # the scale is fixed by tr(R) or R itself: make the warm-start R̃ of order one
        c = m / float(np.trace(R_init * np.outer(e, e)))
    trajs = [Trajectory(tr.t, tr.X / d, tr.U / e, None if tr.V is None else tr.V / e,
                        None if tr.xi is None else c * tr.xi, name=tr.name) for tr in dataset]
    sc = _Scaled(A=system.A * d[None, :] / d[:, None], B=system.B * e[None, :] / d[:, None], d=d, e=e, c=c,
                 trajectories=trajs)
    if use_input:
        blocks = (np.hstack([tr.X, tr.expert_input]) for tr in trajs)
        sc.input_factor = qr_reduce(blocks)
        sc.input_norm = max(float(sum(np.sum(tr.expert_input ** 2) for tr in trajs)), np.finfo(float).tiny)
    if use_utility:
        rows = utility_rows(Dataset(tuple(trajs)))
        sc.utility_factor = rows.reduced()
        sc.utility_norm = float(np.sum(rows.xi ** 2))
    if use_state:
        sc.groups = _shooting_groups(trajs, n, m, L)
        sc.state_norm = max(float(sum(np.sum(g["X"] ** 2) for g in sc.groups)), np.finfo(float).tiny)
    return sc


def gain_family_dimension(system, K, R_fixed: bool = False) -> int:
    """Dimension of the costs ``(S, R)`` with the same gain ``K``, after fixing the scale.

    The pairs ``(P, R)`` with ``B'P = R K`` form a linear space (``S`` then follows from the
    CARE): its dimension less one for the scale (:func:`ioc.identifiability.model_based_nullity`)
    or, with ``R`` fixed, the dimension of ``{P : B'P = 0}``.
    """
    from ..optimality import model_based_nullity

    system = LinearSystem.coerce(system)
    if not R_fixed:
        return model_based_nullity(system, K) - 1
    B = system.B
    n = B.shape[0]
    cols = []
    for i, j in zip(*np.triu_indices(n)):
        E = np.zeros((n, n))
        E[i, j] = E[j, i] = 1.0
        cols.append((B.T @ E).ravel())
    sv = np.linalg.svd(np.array(cols).T, compute_uv=False)
    return len(cols) - int(np.sum(sv > 1e-10 * sv[0]))


# --------------------------------------------------------------------------------------------
# the nonlinear program (CasADi)
# --------------------------------------------------------------------------------------------

def _tril(ca, v, k):
    """Lower-triangular k×k SX matrix filled row by row from the vector ``v``."""
    L = ca.SX.zeros(k, k)
    idx = 0
    for i in range(k):
        for j in range(i + 1):
            L[i, j] = v[idx]
            idx += 1
    return L


def _tril_values(L):
    i, j = np.tril_indices(L.shape[0])
    return L[i, j]


def _vech_sx(M, k):
    return [M[i, j] for i, j in zip(*np.triu_indices(k))]


def _expm_sx(ca, M, squarings: int):
    """``expm(M)`` by scaling and squaring with a Taylor polynomial (symbolic)."""
    k = M.shape[0]
    Ms = M / (2.0 ** squarings)
    E = ca.SX.eye(k)
    for q in range(_TAYLOR_ORDER, 0, -1):  # Horner: I + Ms/1 (I + Ms/2 (I + ...))
        E = ca.SX.eye(k) + (Ms @ E) / q
    for _ in range(squarings):
        E = E @ E
    return E


def _squarings(norm: float, target: float) -> int:
    return max(0, int(np.ceil(np.log2(max(norm, 1e-300) / target))))


def _discretise_sx(ca, Acl, B, h: float, norm0: float):
    """Exact discretisation over one sample interval for an input cubic in time.

    With ``v(s) = Σ_j q_j s^j / j!`` on ``[0, h]``:
    ``x(h) = Φ x(0) + Σ_j G_j q_j``, ``Φ = e^{Acl h}``, ``G_j = h^{j+1} φ_{j+1}(Acl h) B`` with
    ``φ_i(Z) = Σ_k Z^k / (k + i)!``. Taylor series when ``‖Acl h‖₁ ≤ 0.5`` (``norm0``, at the start,
    with a margin), else the exponential of the augmented matrix by scaling and squaring.
    Returns ``(Φ, G)``, ``G = [G_0, G_1, G_2, G_3]`` (n, 4m).
    """
    n, m = B.shape
    if norm0 <= 0.5:
        Z = Acl * h
        Zk, Yk = ca.SX.eye(n), ca.SX(B)
        Phi = ca.SX.eye(n)
        G = [B * h, B * h ** 2 / 2, B * h ** 3 / 6, B * h ** 4 / 24]
        for k in range(1, _TAYLOR_ORDER + 1):
            Zk, Yk = Zk @ Z, Z @ Yk
            Phi = Phi + Zk / math.factorial(k)
            G = [G[j] + Yk * h ** (j + 1) / math.factorial(k + j + 1) for j in range(4)]
        return Phi, ca.horzcat(*G)
    q = 4 * m
    Mc = ca.SX.zeros(n + q, n + q)
    Mc[:n, :n] = Acl
    Mc[:n, n:n + m] = B
    Mc[n:n + q - m, n + m:] = ca.SX.eye(q - m)
    E = _expm_sx(ca, Mc * h, _squarings(norm0, 0.1))
    return E[:n, :n], E[:n, n:]


def _S_size(S_param, n: int) -> int:
    """Number of parameters of ``S`` in the parametrisation ``S_param``."""
    if S_param[0] == "face":
        return int(np.tril_indices(n, 0, S_param[2])[0].size)
    return vech_size(n)


def _S_sx(ca, S_param, v, n):
    """``S`` as an SX matrix of its parameters ``v``.

    - ``("chol",)``: ``S = L L'``, ``L`` lower triangular (row-wise), diagonal bounded ≥ 0: PSD by
      construction, the main solve;
    - ``("free",)``: ``S`` symmetric with ``vech S = v`` (the polish of an interior optimum);
    - ``("face", Q, r)``: ``S = Q T T' Q'`` with ``T`` n×r lower trapezoidal: the rank-``r`` face
      of the PSD cone, regular near a rank-``r`` optimum (the polish of a boundary optimum).
    """
    kind = S_param[0]
    if kind == "chol":
        L = _tril(ca, v, n)
        return L @ L.T
    if kind == "free":
        S = ca.SX.zeros(n, n)
        for idx, (i, j) in enumerate(zip(*np.triu_indices(n))):
            S[i, j] = v[idx]
            S[j, i] = v[idx]
        return S
    Q, r = S_param[1], S_param[2]
    T = ca.SX.zeros(n, r)
    for idx, (i, j) in enumerate(zip(*np.tril_indices(n, 0, r))):
        T[i, j] = v[idx]
    QT = ca.DM(Q) @ T
    return QT @ QT.T


def _S_np(S_param, v, n) -> np.ndarray:
    """``S`` from its parameters (numpy counterpart of :func:`_S_sx`)."""
    kind = S_param[0]
    if kind == "free":
        S = np.zeros((n, n))
        S[np.triu_indices(n)] = v
        return S + np.triu(S, 1).T
    r = n if kind == "chol" else S_param[2]
    T = np.zeros((n, r))
    T[np.tril_indices(n, 0, r)] = v
    if kind == "face":
        T = S_param[1] @ T
    return T @ T.T


def _S_start(S_param, St, n) -> np.ndarray:
    """Parameters of ``S_param`` reproducing (the PSD part of) ``St``."""
    kind = S_param[0]
    if kind == "free":
        return vech(St)
    if kind == "chol":
        return _tril_values(np.linalg.cholesky(St + 1e-9 * max(np.trace(St) / n, 1.0) * np.eye(n)))
    Q, r = S_param[1], S_param[2]
    M = sym(Q.T @ St @ Q)                # in Q's basis the leading r×r block carries S
    w = np.linalg.eigvalsh(M[:r, :r]).min()
    T = np.linalg.cholesky(M[:r, :r] + max(0.0, -w) * np.eye(r) + 1e-15 * np.trace(M) * np.eye(r))
    T = np.vstack([T, np.linalg.solve(T, M[:r, r:]).T])   # M ≈ T T' on the first r columns
    return T[np.tril_indices(n, 0, r)]


def _build_nlp(ca, sc: _Scaled, *, terms, weights, R_fixed_t, trace_target, eps, K_init_t, parallelization,
               free_x0=False, prox=None, S_param=("chol",), gauss_newton=False):
    """The NLP of DESIGN §3.4 in balanced units.

    Returns ``(nlp, layout)`` with ``nlp = {"x", "f", "g"}`` for ``nlpsol`` and ``layout`` the
    slices, bounds and term functions needed to set it up and read it back.
    """
    A, B = sc.A, sc.B
    n, m = B.shape
    nS, nR = vech_size(n), vech_size(m)

    # θ = [parameters of S (see _S_parts), tril L_R (unless R is fixed), vech P]
    nSp = _S_size(S_param, n)
    theta = ca.SX.sym("theta", nSp + (0 if R_fixed_t is not None else nR) + nS)
    S = _S_sx(ca, S_param, theta[:nSp], n)
    if R_fixed_t is None:
        L_R = _tril(ca, theta[nSp:nSp + nR], m)
        R = L_R @ L_R.T + ca.SX(eps)
    else:
        R = ca.SX(R_fixed_t)
    p = theta[theta.shape[0] - nS:]
    P = ca.SX.zeros(n, n)
    for idx, (i, j) in enumerate(zip(*np.triu_indices(n))):
        P[i, j] = p[idx]
        P[j, i] = p[idx]
    K = ca.solve(R, B.T @ P)                                  # K = R⁻¹ B'P
    care = A.T @ P + P @ A - P @ B @ K + S                      # A'P + PA - P B R⁻¹ B'P + S
    g_theta = [ca.vertcat(*_vech_sx(care, n))]                  # upper triangle only
    if trace_target is not None:                                # scale: tr(R) fixed (original units)
        g_theta.append(ca.sum1(ca.diag(R) / (sc.e ** 2 * sc.c * trace_target)) - 1.0)

    f_terms = {}
    if "input" in terms:                                        # (a) Σ‖u - v + K x‖² / Σ‖u - v‖²
        Z = ca.vertcat(K.T, ca.SX.eye(m))                        # [X̃, W̃] [K'; I] = W̃ + X̃K'
        f_terms["input"] = ca.sumsqr(ca.SX(sc.input_factor) @ Z) / sc.input_norm
    if "utility" in terms:                                      # (c) Σ(x'Sx + u'Ru - ξ)² / Σξ²
        z = ca.vertcat(*_vech_sx(S, n), *_vech_sx(R, m), 1.0)
        f_terms["utility"] = ca.sumsqr(ca.SX(sc.utility_factor) @ z) / sc.utility_norm

    # the state term sees θ only through K (m·n numbers): pass K to the segments
    disc = [K] if "state" in terms else []
    core = ca.Function("core", [theta], [ca.vertcat(*g_theta)] + list(f_terms.values()) + disc)

    # MX level: θ, shooting nodes, the mapped simulation
    th = ca.MX.sym("theta", theta.shape[0])
    out = core(th)
    out = out if isinstance(out, (list, tuple)) else [out]
    g_list, k_out = [out[0]], 1
    f_val = {name: out[k_out + i] for i, name in enumerate(f_terms)}
    k_out += len(f_terms)
    node_syms, node_slices, node_guess, node_fixed = [], [], [], []
    offset = theta.shape[0]
    if "state" in terms:
        # K lifted to its own variables (tied to θ by K = R⁻¹B'P): the simulation then depends on
        # (node, K) only, so the Hessian of the state term has n + mn directions, not n + dim θ
        k_var = ca.MX.sym("K", m * n)
        K_mx = ca.reshape(k_var, m, n)
        g_list.append(ca.vec(K_mx - out[k_out]))
        node_syms.append(k_var)
        node_guess.append(np.asarray(K_init_t, float).T.ravel())  # column-major, as ca.reshape
        offset += m * n
        # one shooting segment: the exact discretisation (Φ, G) of the closed loop for the local
        # cubic probe, then L steps x⁺ = Φx + Gq from the segment's node; an SX function of (node, K)
        q = 4 * m
        Ksym = ca.SX.sym("K", m, n)
        norm_cl = np.linalg.norm(A - B @ K_init_t, 1)
        xk, qk = ca.SX.sym("x", n), ca.SX.sym("q", q)
        Phi, G = ca.SX.sym("Phi", n, n), ca.SX.sym("G", n, q)
        step = ca.Function("step", [xk, qk, Phi, G], [Phi @ xk + G @ qk])
        err, resid = 0, []
        for gi, gr in enumerate(sc.groups):
            L, nseg, h = gr["L"], gr["nseg"], gr["h"]
            disc_fn = ca.Function("disc", [Ksym], list(_discretise_sx(ca, A - B @ Ksym, B, h, 2 * norm_cl * h)))
            s0, Qs = ca.MX.sym("s", n), ca.MX.sym("Q", q, L)
            Xs, Ms = ca.MX.sym("X", n, L), ca.MX.sym("M", n, L)
            Ph, Gm = ca.MX.sym("Phi", n, n), ca.MX.sym("G", n, q)
            Xhat = step.mapaccum("steps", L)(s0, Qs, Ph, Gm)
            res = (Xhat - Xs) * Ms
            segment = ca.Function("segment", [s0, Qs, Xs, Ms, Ph, Gm],
                                  [Xhat[:, L - 1], ca.sumsqr(res), res]).expand()
            segments = segment.map("segments", parallelization, nseg, [4, 5], [1])
            nodes = ca.MX.sym(f"nodes{gi}", n, nseg)
            # the discretisation depends on K only: once per group, shared by every segment
            Phi_K, G_K = disc_fn(K_mx)
            x_end, seg_err, seg_res = segments(nodes, ca.DM(gr["Q"]), ca.DM(gr["X"]), ca.DM(gr["mask"]), Phi_K, G_K)
            err = err + seg_err
            resid.append(ca.vec(seg_res))
            if gr["cont_node"].size:                              # continuity between segments
                g_list.append(ca.vec(nodes[:, gr["cont_node"].tolist()] - x_end[:, gr["cont_seg"].tolist()]))
            node_syms.append(ca.vec(nodes))
            node_slices.append(slice(offset, offset + n * nseg))
            node_guess.append(gr["nodes"].T.ravel())
            fixed = np.zeros((nseg, n), bool)
            fixed[gr["first"]] = not free_x0                      # simulated from the first sample
            node_fixed.append(fixed.ravel())
            offset += n * nseg
        f_val["state"] = err / sc.state_norm
    f = sum(weights[name] * f_val[name] for name in f_val)
    if prox is not None:
        f = f + prox[1] * ca.sumsqr(th - prox[0]) / max(float(np.sum(prox[0] ** 2)), 1.0)
    x = ca.vertcat(th, *node_syms)
    nlp = {"x": x, "f": f, "g": ca.vertcat(*g_list)}
    hess_lag = None
    if gauss_newton and "state" in terms:
        # Gauss-Newton for the output error: its Hessian 2 J'J (J = ∂ residuals / ∂(nodes, K)), with
        # the curvature of the continuity constraints dropped (their multipliers vanish with the
        # residuals); the exact Hessian of everything else (input, utility, CARE, K = R⁻¹B'P)
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", nlp["g"].shape[0])
        g_cheap = ca.vertcat(out[0], g_list[1])                  # CARE (+ trace) and K = R⁻¹B'P
        lag = lam_f * (f - weights["state"] * f_val["state"]) + ca.dot(lam_g[:g_cheap.shape[0]], g_cheap)
        J = ca.jacobian(ca.vertcat(*resid), x)
        H = ca.hessian(lag, x)[0] + (2 * weights["state"] / sc.state_norm) * lam_f * ca.mtimes(J.T, J)
        hess_lag = ca.Function("nlp_hess_l", [x, ca.MX.sym("p", 0), lam_f, lam_g], [ca.triu(H)])
    layout = {
        "n_theta": theta.shape[0], "nS": nS, "nSp": nSp, "nR": 0 if R_fixed_t is not None else nR,
        "hess_lag": hess_lag,
        "node_slices": node_slices,
        "node_guess": np.concatenate(node_guess) if node_guess else np.zeros(0),
        "node_fixed": np.concatenate(node_fixed) if node_fixed else np.zeros(0, bool),
        "terms": ca.Function("terms", [x], list(f_val.values())), "term_names": list(f_val),
        "n_g_theta": int(sum(gg.shape[0] for gg in g_theta)),
    }
    return nlp, layout


def _ipopt_solve(prob, S_param, St_start, rest0, nodes0, *, bounded):
    """Build the NLP with the parametrisation ``S_param`` of ``S`` and solve it with IPOPT.

    ``rest0`` are the starting ``[tril L_R, vech P]`` (balanced), ``nodes0`` the shooting nodes
    (``None``: the measured states). ``bounded`` keeps the diagonals of ``L_S`` and ``L_R``
    non-negative (the main solve); the polish is unbounded (its ``S`` is checked afterwards and
    ``R = L_R L_R' + εI`` is positive definite for any sign). Returns a dict with the status, the
    iterations, the solution and the balanced ``(S̃, R̃, P̃)``; IPOPT's exceptions become
    :class:`SolverError`.
    """
    ca, sc = prob["ca"], prob["sc"]
    n, m = sc.B.shape
    theta0 = np.concatenate([_S_start(S_param, St_start, n), rest0])
    prox = None if prob["prox_weight"] is None else (theta0, prob["prox_weight"])
    nlp, lay = _build_nlp(ca, sc, terms=prob["terms"], weights=prob["weights"], R_fixed_t=prob["R_fixed_t"],
                          trace_target=prob["trace_target"], eps=prob["eps"], K_init_t=prob["K_init_t"],
                          parallelization=prob["parallelization"], free_x0=prob["free_x0"], prox=prox,
                          S_param=S_param, gauss_newton=prob["gauss_newton"])
    nSp, nS, nR, nth = lay["nSp"], lay["nS"], lay["nR"], lay["n_theta"]
    x0 = np.concatenate([theta0, lay["node_guess"] if nodes0 is None else nodes0])
    lbx = np.full(x0.size, -np.inf)
    ubx = np.full(x0.size, np.inf)
    if bounded:
        if S_param[0] == "chol":
            lbx[np.cumsum(np.arange(1, n + 1)) - 1] = 0.0  # the diagonal in the row-wise tril vector
        if nR:
            lbx[nSp + np.cumsum(np.arange(1, m + 1)) - 1] = 0.0
    for sl, fixed in zip(lay["node_slices"], np.split(lay["node_fixed"], np.cumsum(
            [s.stop - s.start for s in lay["node_slices"]])[:-1]) if lay["node_slices"] else []):
        idx = np.arange(sl.start, sl.stop)[fixed]
        lbx[idx] = ubx[idx] = x0[idx]
    ng = nlp["g"].shape[0]
    nlp_opts = {"ipopt": prob["opts"], "print_time": False, "error_on_fail": False, "expand": prob["expand"],
                "show_eval_warnings": False}
    if lay["hess_lag"] is not None:
        nlp_opts["hess_lag"] = lay["hess_lag"]
    solver = ca.nlpsol("trajectory", "ipopt", nlp, nlp_opts)
    t0 = time.perf_counter()
    try:
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.zeros(ng), ubg=np.zeros(ng))
    except RuntimeError as exc:
        raise SolverError(f"trajectory: IPOPT failed: {' '.join(str(exc).split())}", status="error") from None
    stats = solver.stats()
    xs = np.asarray(sol["x"]).ravel()
    if nR:
        LR = np.zeros((m, m))
        LR[np.tril_indices(m)] = xs[nSp:nSp + nR]
        Rt = LR @ LR.T + prob["eps"]
    else:
        Rt = prob["R_fixed_t"]
    Pt = np.zeros((n, n))
    Pt[np.triu_indices(n)] = xs[nth - nS:nth]
    vals = lay["terms"](xs)
    vals = vals if isinstance(vals, (list, tuple)) else [vals]
    return {"status": str(stats.get("return_status", "unknown")), "iters": int(stats.get("iter_count", -1)),
            "seconds": time.perf_counter() - t0, "xs": xs, "lay": lay, "S_param": S_param,
            "St": sym(_S_np(S_param, xs[:nSp], n)), "Rt": Rt, "Pt": Pt + np.triu(Pt, 1).T,
            # the data misfit (without the proximal pull), to compare parametrisations
            "fit": float(sum(prob["weights"][k] * float(v) for k, v in zip(lay["term_names"], vals))),
            "n_variables": int(x0.size), "n_constraints": int(ng)}


def _polish(prob, main, rescue=False):
    """Re-solve from ``main`` in a parametrisation of ``S`` that is regular at the optimum.

    First ``S`` free (symmetric, unconstrained): if the optimum is PSD it is the PSD-constrained
    optimum too, and Newton converges quadratically to it. If it is indefinite the constrained
    optimum lies on the boundary: re-solve on the face ``S = Q T T' Q'`` of rank ``r`` = the
    number of positive eigenvalues (``Q`` the eigenvectors of the free optimum). A candidate is
    kept only if it is feasible (PSD), IPOPT solved it and it fits the data at least as well as
    ``main`` (with ``rescue``, when ``main`` did not converge, any converged candidate is kept);
    otherwise ``main`` stands. Returns ``(best, note, iterations)``.
    """
    nth = main["lay"]["n_theta"]
    runs, note = [], None
    try:
        free = _ipopt_solve(prob, ("free",), main["St"], main["xs"][main["lay"]["nSp"]:nth], main["xs"][nth:],
                      bounded=False)
        runs.append(free)
        cand = None
        if free["status"] in _ACCEPTED:
            lam, Q = np.linalg.eigh(free["St"])
            if lam[0] >= 0:
                cand, note = free, "free S (interior optimum)"
            else:
                r = int(np.sum(lam > 0))
                Q = Q[:, ::-1]
                face = _ipopt_solve(prob, ("face", Q, r), eig_floor(free["St"])[0], free["xs"][free["lay"]["nSp"]:nth],
                              free["xs"][nth:], bounded=False)
                runs.append(face)
                if face["status"] in _ACCEPTED:
                    cand, note = face, f"rank-{r} face of the PSD cone (free optimum indefinite, " \
                                       f"λmin/λmax = {lam[0] / lam[-1]:.1e})"
                else:
                    note = f"face re-solve failed ({face['status']})"
        else:
            note = f"free re-solve failed ({free['status']})"
    except SolverError as exc:
        note = f"failed ({exc})"
        cand = None
    iters = sum(max(r_["iters"], 0) for r_ in runs)
    if cand is not None and (rescue or cand["fit"] <= main["fit"] * (1 + 1e-9) + 1e-300):
        best = dict(cand)
        best["polish_runs"] = runs
        return best, f"{note}: data misfit {main['fit']:.2e} -> {cand['fit']:.2e}", iters
    main = dict(main)
    main["polish_runs"] = runs
    if cand is not None:
        note = f"{note} fits worse ({cand['fit']:.2e} > {main['fit']:.2e}); kept the L L' solution"
    return main, f"rejected: {note}", iters


# --------------------------------------------------------------------------------------------
# warm start
# --------------------------------------------------------------------------------------------

def _warm_start(dataset, system, mode, S0, R0):
    """``(S, R, note)``: the convex solution if asked for and available, else ``(S0, R0)``."""
    if mode in (None, False, "none"):
        return S0, R0, "S0/R0 (warm start off)"
    if mode not in ("convex", True):
        raise InputError(f"warm_start must be 'convex' or None, got {mode!r}")
    try:
        from .sdp import fit_sdp
    except ImportError as exc:
        return S0, R0, f"S0/R0 (convex warm start unavailable: {exc})"
    try:
        # without utility only the gain is determined: ask for the trace-normalised member
        res = fit_sdp(dataset, system, **({} if dataset.has_utility else {"normalize": "trace"}))
        S, R = np.asarray(res.S, float), np.asarray(res.R, float)
        if not (np.isfinite(S).all() and np.isfinite(R).all()) or np.linalg.eigvalsh(sym(R)).min() <= 0:
            raise SolverError("non-finite S or R not positive definite")
    except (IOCError, ValueError, np.linalg.LinAlgError) as exc:
        return S0, R0, f"S0/R0 (convex warm start failed: {' '.join(str(exc).split())})"
    return eig_floor(S)[0], sym(R), "convex (sdp)"


# --------------------------------------------------------------------------------------------
# the method
# --------------------------------------------------------------------------------------------

def _fit(dataset, system, progress, *, objective="input", utility="auto", weights=None,
         warm_start="convex", S0=None, R0=None, normalize=None, R_fixed=None,
         shooting_interval=50, eps=1e-10, max_iter=None, tol=None, ipopt_options=None,
         presolve=True, polish="auto", hessian="gauss-newton", free_x0=False,
         parallelization="serial", expand=False) -> IOCResult:
    """Fit ``(S, R)`` to what was observed: inputs, states and utility (DESIGN §3.4).

    Parameters
    ----------
    dataset : Dataset
    system : LinearSystem, control.StateSpace or (A, B), optional
        The dynamics (model-based method); defaults to ``dataset.system``.
    callback : callable, optional
        ``callback(i, total, note)`` progress hook (stages: warm start, build, IPOPT, check).
    objective : {"input", "state", "both"}
        Which of (a) the input residuals and (b) the state output error to fit. The default
        ``"input"`` is as accurate as the others in the noise sweep of docs/trajectory.md and
        about ten times faster; (b) does not use the measured ``u`` at all.
    utility : {"auto", True, False}
        (c) the utility residuals: on whenever the data carry utility (``"auto"``).
    weights : dict, optional
        Weights of the terms ``"input"``, ``"state"``, ``"utility"`` (default 1 each; each
        term is normalised by the sum of squares of the data it fits).
    warm_start : {"convex", None}
        ``"convex"``: start from :func:`ioc.methods.sdp.fit_sdp` when it is importable and
        succeeds, else from ``S0``/``R0`` (``diagnostics["warm_start"]`` says which).
    S0, R0 : array_like or float, optional
        Starting cost (default identity); a scalar means that multiple of ``I``.
    R_fixed : array_like, optional
        Keep ``R`` fixed at this value (a restriction when m > 1).
    shooting_interval : int
        Samples per multiple-shooting segment of the state objective.
    eps : float
        ``R = L_R L_R' + εI`` in balanced units.
    max_iter, tol : optional
        IPOPT's ``max_iter`` and ``tol`` (shortcuts for ``ipopt_options``).
    ipopt_options : dict, optional
        Passed to IPOPT (override the quiet, tight defaults ``DEFAULT_IPOPT_OPTIONS``).
    presolve : bool
        With the state term on, first fit the input (and utility) terms from the start and
        start the full problem from that fit: the output error is not convex in ``K`` and has
        local minima away from the data's gain.
    polish : {"auto", True, False}
        Re-solve from IPOPT's answer in a parametrisation of ``S`` that is regular at the optimum
        (``S`` free if its optimum is PSD, else the face of the PSD cone of the right rank) and
        keep it if it is PSD and fits the data at least as well. ``S = L L'`` is degenerate on
        the boundary of the PSD cone (singular ``S``) and ill-conditioned near it: there IPOPT
        converges sublinearly or stops at a loose point. ``"auto"``: always without the state term
        (the re-solve costs little, independent of the data length); with it, only near the
        boundary (``λmin(S) ≤ 1e-3 λmax(S)``) or when IPOPT did not report ``Solve_Succeeded``.
        If the main solve fails (e.g. ``Maximum_Iterations_Exceeded``) the polish is tried from
        where it stopped, and the failure is raised only if that does not converge either.
        ``diagnostics["polish"]`` says what happened.
    hessian : {"gauss-newton", "exact"}
        Hessian of the state term given to IPOPT: Gauss-Newton ``2 J'J`` of its residuals (the
        curvature of the continuity constraints dropped; the other terms and constraints keep
        their exact Hessian) or CasADi's exact one. Both reach the same optimum (same gradients
        and constraints); Gauss-Newton is about 1.5-2 times faster per solve.
    free_x0 : bool
        Estimate each trajectory's initial state instead of simulating from its first
        (measured, possibly noisy) sample.
    parallelization : {"serial", "thread", "openmp"}
        How CasADi evaluates the shooting segments.
    expand : bool
        Expand the whole NLP to SX (faster iterations, much slower set-up for long data).
    normalize : {None, "trace", "priess", "fixed"}
        Without utility only the gain is determined. ``None``: raise
        :class:`~ioc.errors.NotIdentifiableError` naming the dimension of the family of costs with
        that gain (the scale alone is fixed by ``tr(R) = tr(R0)``); ``"trace"`` (``tr(R) = tr(R0)``),
        ``"priess"`` (``R ⪰ I``) or ``"fixed"`` (``R = R_fixed``): return the member nearest the start
        with a warning.

    Returns
    -------
    IOCResult
        ``K``, ``P`` are python-control's re-solve for the recovered ``(S, R)``. Diagnostics:
        ``return_status``, ``iter_count``, ``objective_terms`` (final value of each term),
        ``solve_seconds``, ``warm_start``, ``care_residual``, ``gain_consistency``.

    Raises
    ------
    InputError
        Missing system, bad options.
    NotIdentifiableError
        No utility and the gain leaves a family of costs (``normalize=None``).
    SolverError
        IPOPT failed (its return status is in the message), or it converged to a
        non-stabilising Riccati solution.
    """
    n, m = dataset.n, dataset.m
    if objective not in OBJECTIVES:
        raise InputError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")
    if utility not in ("auto", True, False):
        raise InputError(f"utility must be 'auto', True or False, got {utility!r}")
    if utility is True and not dataset.has_utility:
        raise InputError("utility=True but the data carry no measured utility (xi)")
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

    # 1. start
    progress(0, 4, "warm start")
    S_init, R_init, ws_note = _warm_start(dataset, system, warm_start, S0, R0)
    if Rfix is not None:
        if not use_utility:  # same gain: rescale the start to R's scale
            S_init = S_init * np.trace(Rfix) / np.trace(R_init)
        R_init = Rfix
    elif not use_utility:
        scale = (1.0 / np.linalg.eigvalsh(R_init).min() if normalize == "priess"
                 else np.trace(R0) / np.trace(R_init))
        S_init, R_init = S_init * scale, R_init * scale
    try:
        K_init, P_init = lqr(system, S_init, R_init)
    except SolverError:
        S_init = S_init + 1e-6 * max(np.trace(S_init) / n, 1.0) * np.eye(n)
        K_init, P_init = lqr(system, S_init, R_init)

    family_dim = 0
    if not use_utility:
        family_dim = dim = gain_family_dimension(system, K_init, R_fixed=Rfix is not None)
        if dim > 0:
            msg = (f"trajectory: without measured utility the data determine only the gain K; the costs "
                   f"giving that gain form a {dim}-dimensional family after fixing the scale")
            if ambiguous == "raise":
                raise NotIdentifiableError(msg + "; measure the utility xi on some samples (or pass normalize="
                                           "'trace', 'priess' or 'fixed' to accept one member)", dimension=dim)
            warnings.append(msg + "; the returned (S, R) is one member of it (the one nearest the start)")

    # the output error is not convex in K: start it where the input (and utility) fit ends
    presolve_note, presolve_iters = None, 0
    if presolve and "state" in terms:
        try:
            pre = _fit(dataset, system, lambda *a: None, objective="input", utility=utility, weights=weights,
                       warm_start=None, S0=S_init, R0=R_init, normalize=normalize or "trace", R_fixed=R_fixed,
                       eps=eps, tol=tol, ipopt_options=ipopt_options, polish=False)
            S_init, R_init, K_init, P_init = pre.S, pre.R, pre.K, pre.P
            presolve_iters = pre.iterations
            presolve_note = f"input fit: {pre.iterations} iterations, {pre.diagnostics['return_status']}"
        except SolverError as exc:
            presolve_note = f"input fit failed ({exc}); starting from the warm start"

    # 2. build
    progress(1, 4, "building the NLP")
    import casadi as ca

    sc = _prepare(dataset, system, R_init, use_input="input" in terms, use_state="state" in terms,
                  use_utility="utility" in terms, L=int(shooting_interval))
    St0, Rt0, Pt0 = sc.to_scaled(S_init, R_init, P_init)
    Rfix_t = None if Rfix is None else sc.to_scaled(np.zeros((n, n)), Rfix)[1]
    trace_target = None if (use_utility or Rfix is not None or normalize == "priess") else float(np.trace(R0))
    # R ⪰ I (Priess) without utility: R̃ = L L' + c E² in balanced units, else L L' + εI
    R_floor = sc.to_scaled(np.zeros((n, n)), np.eye(m))[1] if (normalize == "priess" and not use_utility) \
        else eps * np.eye(m)
    K_init_t = (K_init * sc.d[None, :]) / sc.e[:, None]
    rest0 = [] if Rfix is not None else [_tril_values(np.linalg.cholesky(Rt0 - R_floor + 1e-12 * np.eye(m)))]
    rest0 = np.concatenate(rest0 + [vech(Pt0)])
    opts = dict(DEFAULT_IPOPT_OPTIONS)
    if max_iter is not None:
        opts["max_iter"] = int(max_iter)
    if tol is not None:
        opts["tol"] = float(tol)
    opts.update(ipopt_options or {})
    prob = dict(ca=ca, sc=sc, terms=terms, weights=w, R_fixed_t=Rfix_t, trace_target=trace_target, eps=R_floor,
                K_init_t=K_init_t, parallelization=parallelization, free_x0=free_x0, opts=opts, expand=expand,
                # an undetermined family (accepted with a normalize rule): a faint pull towards the
                # start makes the member unique (the one nearest the start) and the KKT system regular
                prox_weight=1e-8 if family_dim > 0 else None, gauss_newton=hessian == "gauss-newton")

    # 3. solve: S = L L' (PSD by construction)
    progress(2, 4, "IPOPT")
    main = _ipopt_solve(prob, ("chol",), St0, rest0, None, bounded=True)
    status, iters = main["status"], main["iters"]
    failed = status not in _ACCEPTED
    fail_msg = (f"trajectory: IPOPT did not solve the problem: return status {status} after {iters} "
                f"iterations")
    if failed and (polish is False or not np.isfinite(main["xs"]).all()):
        raise SolverError(fail_msg, status=status)

    # polish: S = L L' is degenerate on the boundary of the PSD cone (the objective is flat to
    # fourth order in a vanishing diagonal of L) and ill-conditioned near it, where IPOPT creeps
    # (sublinearly, or stops at a loose point); re-solve in a parametrisation that is regular at
    # the optimum and keep the result only if it is PSD and fits the data at least as well
    lam = np.linalg.eigvalsh(main["St"])
    near = lam[0] <= _POLISH_RATIO * max(lam[-1], np.finfo(float).tiny)
    if polish is True or failed:
        run = True
    elif polish == "auto":  # the state term makes a re-solve cost as much as the solve: only where needed
        run = "state" not in terms or near or status != "Solve_Succeeded"
    else:
        run = False
    best, polish_iters = main, 0
    polish_note = "off" if polish is False else "not needed (state term on, S well inside the PSD cone)"
    if run:
        best, polish_note, polish_iters = _polish(prob, main, rescue=failed)
    if failed:
        if best is main or best.get("S_param") == ("chol",):
            raise SolverError(f"{fail_msg}; the polish from there did not converge either ({polish_note})",
                              status=status)
        warnings.append(f"the S = L L' solve stopped with {status} after {iters} iterations; the polish from "
                        f"there converged ({best['status']})")
    status = best["status"]
    if status != "Solve_Succeeded":
        warnings.append(f"IPOPT stopped at its acceptable level ({status})")

    # 4. read back and check with the forward oracle
    progress(3, 4, "checking")
    St, Rt, Pt, lay, xs = best["St"], best["Rt"], best["Pt"], best["lay"], best["xs"]
    solve_seconds = main["seconds"] + sum(c["seconds"] for c in best.get("polish_runs", []))
    S, R, P_fit = sc.from_scaled(St, Rt, Pt)
    if Rfix is not None:
        R = Rfix
    if not (np.isfinite(S).all() and np.isfinite(R).all() and np.isfinite(P_fit).all()):
        raise SolverError("trajectory: IPOPT returned non-finite values", status="non-finite")
    K_fit = np.linalg.solve(R, system.B.T @ P_fit)
    closed = np.linalg.eigvals(system.A - system.B @ K_fit).real.max()
    if closed >= 0:
        raise SolverError(f"trajectory: IPOPT converged to a non-stabilising Riccati solution (closed-loop "
                          f"eigenvalue real part {closed:.3g}); try another start", status="non-stabilising")
    K, P = lqr(system, S, R)
    care = system.A.T @ P_fit + P_fit @ system.A - P_fit @ system.B @ K_fit + S
    term_vals = lay["terms"](xs)
    term_vals = term_vals if isinstance(term_vals, (list, tuple)) else [term_vals]
    diagnostics = {
        "return_status": status,
        "iter_count": iters,
        "objective": objective,
        "terms": terms,
        "weights": {t: w[t] for t in terms},
        "objective_terms": {name: float(v) for name, v in zip(lay["term_names"], term_vals)},
        "solve_seconds": solve_seconds,
        "warm_start": ws_note,
        "presolve": presolve_note,
        "presolve_iterations": presolve_iters,
        "polish": polish_note,
        "polish_iterations": polish_iters,
        "S_parametrisation": best["S_param"][0],
        "undetermined_dimension": family_dim,
        "scale": "utility" if use_utility else ("R fixed" if Rfix is not None else "R ⪰ I" if normalize == "priess"
                                                else f"tr(R) = {np.trace(R0):g}"),
        "care_residual": float(np.linalg.norm(care) / max(np.linalg.norm(S), np.linalg.norm(P_fit), 1e-300)),
        "gain_consistency": gain_error(K_fit, K),
        "closed_loop_max_real": float(np.linalg.eigvals(system.A - system.B @ K).real.max()),
        "n_variables": int(main["n_variables"]),
        "n_constraints": int(main["n_constraints"]),
        "shooting_segments": int(sum(g["nseg"] for g in sc.groups)),
        "samples": int(dataset.n_samples),
    }
    progress(4, 4, status)
    return IOCResult("trajectory", S=S, R=R, P=P, K=K, converged=True, iterations=iters + presolve_iters + polish_iters,
                     warnings=warnings, diagnostics=diagnostics)


def _solve(problem) -> IOCResult:
    o = opt.resolve_normalization(dict(problem.options), "trajectory")
    return _fit(problem.dataset, problem.system, problem.progress, **o)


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
    opt.S0, opt.R0, opt.NORMALIZE, opt.R_FIXED,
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

METHOD = Method("trajectory", "CasADi/IPOPT fit of inputs, states and utility", model_based=True, needs_probe=False,
                options=OPTIONS, solve=_solve)


def fit_trajectory(data, system=None, **options) -> IOCResult:
    """``ioc.fit(data, "trajectory", system, **options)`` (the same pipeline)."""
    from ..pipeline import fit

    return fit(data, "trajectory", system, **options)
