"""The trajectory fit's own uncertainty: its Gauss–Newton sandwich over clusters of samples (docs/design.md §8).

The fit minimises ``f = Σ_t (w_t / N_t) ‖r_t‖²`` over its terms ``t`` (input, utility) subject to
the Riccati equation tying ``P`` to ``(S, R)`` (and, without utility, ``tr(R) = tr(R0)``). Both
terms are sums over samples and linear in a small coefficient vector of the unknowns:

- input: every sample's ``(u - v + K x) / Du = [x', (u - v)'] [K'; I] / Du`` (``Du`` the fit's
  balancing of the inputs, the RMS of ``u``);
- utility: ``x'Sx + u'Ru - ξ = [Fx, Fu, -ξ] [vech S; vech R; 1]``.

``K = K(S, R)`` goes through the Riccati equation: its derivative, with ``dP`` eliminated through
the Riccati equation's linearisation (``P`` is the stabilising solution, so that linearisation, a
Lyapunov operator, is invertible: :func:`gain_derivative`), gives every sample's residual Jacobian
``J_i`` in ``θ = (vech S, vech R)``. The scale (``tr(R)`` fixed) is a linear constraint: the estimate moves
in its tangent space ``T`` (:func:`tangent`), and the Gauss–Newton problem in the coordinates ``α``
of ``T`` is the least squares ``min Σ_i ‖J_i T α + r_i‖²``. The influence of a cluster of samples
is that least squares' influence ``-(T'J'JT)⁻¹ T'J_b' r_b`` with the cluster's residual corrected
for its leverage (CR3, :data:`ioc.influence.BLOCK_LEVERAGE`, as for oneshot and utility-ls: the
cluster jackknife of that least squares), mapped to ``θ`` by ``T``.

Clusters are runs of consecutive samples (:func:`sandwich_clusters`): single samples under white
measurement noise, else :data:`CLUSTER_SPAN` times as long as the scores are serially correlated
(:func:`cluster_length`). The statistics' ~48
blocks are too few: a few early blocks of a decaying trajectory carry most of the information,
and the meat from them scatters (docs/design.md §8).

Not covered, so falling back to the delta method through the reference sdp
(:func:`ioc.uncertainty.numerical_influence`, the note says why): the state term (simulated
outputs, shooting nodes), a normalisation's member of a family (``auto`` bootstraps those), and
a singular Gauss–Newton information (the data leave a direction of the cost open). An ``S`` on a
face of the PSD cone is linearised as the free optimum (conservative: the projection onto the
cone only brings the estimate closer to any PSD truth), not within the face (``face=True``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ...core.linalg import unvech, vech, vech_size
from ...equations.influence import BLOCK_LEVERAGE, Influence, leverage_corrected, leverage_scale
from ...errors import IOCError
from ...statistics.moments import sample_rows

__all__ = ["GaussNewton", "gauss_newton", "gain_derivative", "linearised", "tangent", "influence", "deleted_answers",
           "restarted", "sandwich_clusters",
           "IDENTIFIABILITY_RTOL", "CLUSTER_SPAN"]

#: The Gauss–Newton information counts as singular below this condition (of its column-scaled square root).
IDENTIFIABILITY_RTOL = 1e-7


@dataclass(frozen=True)
class GaussNewton:
    """The linearised trajectory fit at its optimum, sample by sample, in ``θ = [vech S, vech R]`` (problem units).

    Every sample has ``p`` weighted residual rows: its ``m`` input residuals (with the input term)
    and its utility residual (with the utility term; zero where ``ξ`` is not measured), so that
    the objective is ``Σ ‖r_i‖²``.

    Attributes
    ----------
    J : ndarray (N, p, q)
        Jacobian of every sample's rows with respect to ``θ`` (``q = vech_size(n) + vech_size(m)``;
        without ``R``'s columns when ``R`` is fixed).
    r : ndarray (N, p)
        The rows at the optimum.
    trajectory : ndarray of int (N,)
        Trajectory of every sample (samples in order within each).
    T : ndarray (q, d)
        Orthonormal basis of the directions the fit's active constraints leave free (:func:`tangent`).
    """

    J: np.ndarray
    r: np.ndarray
    trajectory: np.ndarray
    T: np.ndarray

    @cached_property
    def M(self) -> np.ndarray:
        """``J T`` per sample (N, p, d): the Jacobian in the coordinates of the tangent space."""
        N, p, q = self.J.shape  # one matrix product (a stack of N small ones took 45 ms at n = 12)
        return (self.J.reshape(N * p, q) @ self.T).reshape(N, p, -1)

    @cached_property
    def _information(self) -> np.ndarray:
        M2 = self.M.reshape(-1, self.M.shape[-1])  # one matrix product (einsum's loop was a third of the influence)
        return M2.T @ M2

    def information(self) -> np.ndarray:
        """The Gauss–Newton information ``T'J'JT`` (d, d)."""
        return self._information.copy()

    def covariance(self) -> np.ndarray:
        """The model-based ``T (T'J'JT)⁻¹ T'`` (for residuals of unit variance; for tests)."""
        return self.T @ np.linalg.inv(self.information()) @ self.T.T

    @cached_property
    def _scores(self) -> np.ndarray:
        out = (self.M * self.r[:, :, None]).sum(axis=1)
        out.flags.writeable = False  # shared by the deleted answers, the restart and the sandwich
        return out

    def scores(self) -> np.ndarray:
        """Every sample's score ``T'J_i' r_i`` (N, d; read-only, computed once)."""
        return self._scores


def _unit_symmetric(k: int) -> np.ndarray:
    """``E[l]`` (vech_size(k), k, k): the symmetric matrix of the ``l``-th entry of ``vech`` (both triangles)."""
    i, j = np.triu_indices(k)
    E = np.zeros((i.size, k, k))
    E[np.arange(i.size), i, j] = 1.0
    E[np.arange(i.size), j, i] = 1.0
    return E


def gain_derivative(system, S, R, P, R_fixed: bool = False) -> tuple:
    """``(K, dK)``: the gain of the value kernel ``P`` and its derivative in ``θ = [vech S, vech R]`` (m, n, q).

    ``K = R⁻¹B'P`` (discrete ``(R + B'PB)⁻¹B'PA``) with ``P`` tied to ``(S, R)`` by the Riccati
    equation, differentiated by the implicit function theorem: along ``(dS, dR)``, ``dP`` solves the
    Lyapunov equation ``A_c'dP + dP A_c + dS + K'dR K = 0`` (discrete ``A_c'dP A_c - dP + dS + K'dR K = 0``)
    with ``A_c = A - BK``, and ``dK = R⁻¹(B'dP - dR K)`` (discrete ``(R + B'PB)⁻¹(B'dP A_c - dR K)``).
    The Lyapunov operator is solved in ``vech`` coordinates (``P``'s own: the equation's upper triangle).
    ``R_fixed``: ``θ = vech S`` alone. Exact, and a few small dense solves (CasADi's Jacobian of the same
    graph took 10-20 ms to build, per fit).

    Raises
    ------
    IOCError
        The Lyapunov operator is singular (``P`` is not the stabilising solution).
    """
    A, B = system.A, system.B
    n, m = B.shape
    S, R, P = (np.asarray(X, float) for X in (S, R, P))
    discrete = system.dt is not None
    H = R + B.T @ P @ B if discrete else R
    K = np.linalg.solve(H, B.T @ P @ A if discrete else B.T @ P)
    Ac = A - B @ K
    En, Em = _unit_symmetric(n), _unit_symmetric(m)
    iu, ju = np.triu_indices(n)
    # the Lyapunov operator on vech P, column l its image of E_l (upper triangle of the equation)
    image = Ac.T @ En @ Ac - En if discrete else Ac.T @ En + En @ Ac
    C_P = image[:, iu, ju].T
    if np.linalg.cond(C_P) > 1e12:
        raise IOCError("the Riccati equation's linearisation in P is singular (P is not the stabilising solution)")
    dS = np.concatenate([En, np.zeros((0 if R_fixed else Em.shape[0], n, n))])
    dR = np.concatenate([np.zeros((En.shape[0], m, m))] + ([] if R_fixed else [Em]))
    forcing = dS + K.T @ dR @ K  # (q, n, n)
    dP = (np.linalg.solve(C_P, -forcing[:, iu, ju].T).T @ En.reshape(En.shape[0], n * n)).reshape(-1, n, n)
    rhs = (B.T @ dP @ Ac if discrete else B.T @ dP) - dR @ K
    dK = np.linalg.solve(H, rhs)  # (q, m, n)
    return K, np.moveaxis(dK, 0, -1)


def tangent(result, n: int, m: int, q: int, scale_by_trace: bool, face: bool = False) -> np.ndarray:
    """Orthonormal basis of the directions of ``[vech S, vech R]`` the fit's active constraints leave free.

    ``scale_by_trace``: ``tr(R)`` is fixed. An ``S`` on a face of the PSD cone (the polish's rank-``r``
    face, ``diagnostics["S_parametrisation"] == "face"``) moves only in the face's tangent space,
    ``Q⊥' dS Q⊥ = 0`` with ``Q⊥`` its null vectors: those ``(n-r)(n-r+1)/2`` directions are held by the
    constraint, not by the data.
    """
    rows = []
    nS = vech_size(n)
    if scale_by_trace:
        a = np.zeros(q)
        iu, ju = np.triu_indices(m)
        a[nS + np.flatnonzero(iu == ju)] = 1.0
        rows.append(a)
    if face and result.diagnostics.get("S_parametrisation") == "face":
        lam, Q = np.linalg.eigh(result.S)
        null = Q[:, lam <= 1e-9 * max(lam[-1], np.finfo(float).tiny)]
        k, l = np.triu_indices(n)
        for i, j in zip(*np.triu_indices(null.shape[1])):
            a = np.zeros(q)  # (Q⊥' dS Q⊥)_ij = Σ_{k≤l} dS_kl (q_ki q_lj + q_li q_kj) (once on the diagonal)
            a[:nS] = null[k, i] * null[l, j] + np.where(k != l, null[l, i] * null[k, j], 0.0)
            rows.append(a)
    if not rows:
        return np.eye(q)
    _, sv, Vt = np.linalg.svd(np.array(rows))
    return Vt[int(np.sum(sv > 1e-12 * sv[0])):].T


def _rows(problem):
    """Per sample: the gain regressor ``[x', (u - v)']`` and the utility row ``[Fx, Fu, -ξ]`` (0 where unmeasured)."""

    n, m = problem.n, problem.m
    Z, F, traj = [], [], []
    for j, tr in enumerate(problem.dataset):
        Zj, Uj, mask = sample_rows(tr.X, tr.U, tr.V, tr.xi)
        Fj = np.zeros((tr.k, vech_size(n) + vech_size(m) + 1))
        if Uj is not None:
            Fj[mask] = Uj
        Z.append(Zj)
        F.append(Fj)
        traj.append(np.full(tr.k, j))
    return np.vstack(Z), np.vstack(F), np.concatenate(traj)


def gauss_newton(problem, result, face: bool = False) -> GaussNewton:
    """The trajectory fit linearised at ``result`` (see the module notes).

    ``face``: on a face of the PSD cone, linearise within the face (:func:`tangent`); by default
    the free optimum's linearisation, which is conservative there (see :func:`influence`).

    Raises
    ------
    IOCError
        The fit used the state term, a normalisation other than the trace or a member of a
        family of costs (not linearised here), or the Riccati linearisation is singular.
    """
    d = result.diagnostics
    terms, weights = list(d.get("terms", ())), dict(d.get("weights", {}))
    if "state" in terms:
        raise IOCError("its Gauss–Newton sandwich covers the input and utility terms, not the state term")
    if d.get("undetermined_dimension", 0) or problem.options.get("normalize") not in (None, "trace"):
        raise IOCError("a member of a family of costs chosen by a normalisation is not linearised")
    system = problem.system
    n, m = problem.n, problem.m
    R_fixed = problem.options.get("R_fixed")
    R_fixed = None if R_fixed is None else np.asarray(R_fixed, float)
    use_input, use_utility = "input" in terms, "utility" in terms
    if not (use_input or use_utility):
        raise IOCError("the fit has no residuals to linearise")
    K, dK = gain_derivative(system, result.S, result.R if R_fixed is None else R_fixed, result.P,
                            R_fixed=R_fixed is not None)
    q = dK.shape[-1]  # [vech S, vech R]
    theta = np.concatenate([vech(result.S), vech(result.R if R_fixed is None else R_fixed), [1.0]])

    # the fit's weighted rows (its balancing and normalisations: docs/design.md §3.4, trajectory/data.py)
    Z, F, traj = _rows(problem)
    J, r = [], []
    if use_input:
        du = np.sqrt(np.mean(problem.dataset.stacked("U")[0] ** 2, axis=0))
        du = np.where(du > 0, du, 1.0)  # the RMS of U: the fit's balancing of the inputs
        scale = np.sqrt(weights.get("input", 1.0) / max(float(np.sum((Z[:, n:] / du) ** 2)), np.finfo(float).tiny))
        w = scale / du
        r.append((Z[:, :n] @ K.T + Z[:, n:]) * w)  # u - v + K x, channel by channel
        N = Z.shape[0]  # ∂(K x)_j / ∂θ for every sample, as one matrix product
        J.append((Z[:, :n] @ dK.transpose(1, 0, 2).reshape(n, m * q)).reshape(N, m, q) * w[None, :, None])
    if use_utility:
        scale = np.sqrt(weights.get("utility", 1.0) / max(float(np.sum(F[:, -1] ** 2)), np.finfo(float).tiny))
        r.append((F @ theta * scale)[:, None])  # x'Sx + u'Ru - ξ
        J.append((F[:, :q] * scale)[:, None, :])  # linear in θ
    T = tangent(result, n, m, q, scale_by_trace=not use_utility and R_fixed is None, face=face)
    return GaussNewton(np.concatenate(J, axis=1), np.concatenate(r, axis=1), traj, T)



def linearised(problem, result, face: bool = False) -> GaussNewton:
    """:func:`gauss_newton`, once per problem and answer.

    The certificate (its deleted-group answers, :func:`deleted_answers`, and its restart,
    :func:`restarted`) and the uncertainty (:func:`influence`) of one fit read the same
    linearisation; it is kept in the problem's cache under the answer it linearises.
    """
    d = result.diagnostics
    key = ("trajectory", "gauss-newton", bool(face), tuple(d.get("terms", ())),
           tuple(sorted(dict(d.get("weights", {})).items())), d.get("S_parametrisation"),
           *(np.asarray(X, float).tobytes() for X in (result.S, result.R, result.P)))
    return problem._cached(key, lambda: gauss_newton(problem, result, face))

#: Longest lag (samples) tested for serial correlation of the scores, and the test's threshold in
#: standard errors (a margin for the d components tested at every lag).
MAX_LAG, LAG_THRESHOLD = 50, 4.0

#: Clusters of correlated scores span this many times the lag at which the correlation stops being
#: significant (:func:`sandwich_clusters`). The test stops where the correlation is small, not zero:
#: under AR(1) noise at φ = 0.9 (lag-ℓ correlation 0.9^ℓ) a cluster of ``c`` samples holds only
#: ``1 - 2φ(1 - φ^c) / (c (1 - φ²))`` of the long-run variance, 58 % at ``c = 20``, 79 % at 40.
#: Measured (false_alarms.py's AR(1) grid, 8 seeds, 56 datasets, 1 % noise): coverage of the 95 %
#: intervals / median |error|/std 0.906 / 0.81 (CR2, span 1), 0.923 / 0.70 (CR3), 0.951 / 0.61 (CR3,
#: span 2), 0.952 / 0.58 (span 3), 0.954 / 0.49 (span 5); white noise (single samples) unchanged.
CLUSTER_SPAN = 2


def cluster_length(scores: np.ndarray, trajectory: np.ndarray, max_lag: int = MAX_LAG,
                   threshold: float = LAG_THRESHOLD) -> int:
    """Samples per cluster: the first lag at which the scores show no serial correlation.

    With white measurement noise every sample's score ``T'J_i'r_i`` is uncorrelated with every
    other's, and single samples are the clusters (the most of them, so the steadiest meat). Lag
    ``ℓ = 1, 2, …`` counts as correlated when some component's ``Σ_i s_i s_{i+ℓ}`` (within
    trajectories) exceeds ``threshold`` standard errors of that sum under no correlation,
    ``sqrt(Σ_i s_i² s_{i+ℓ}²)``; the first lag that does not is the cluster length (the test is
    sequential: beyond a correlated lag the products are themselves correlated and the standard
    error too short).
    """
    top = min(max_lag, scores.shape[0] - 1)
    # the trajectories apart by ``top`` zero rows: a pair across two of them then contributes nothing, and
    # every lag's sums are two products of shifted views (no masked copies of the scores)
    start = np.flatnonzero(np.r_[True, trajectory[1:] != trajectory[:-1]])
    longest = int(np.diff(np.r_[start, trajectory.size]).max()) if trajectory.size else 0
    parts = np.split(scores, start[1:])
    gap = np.zeros((max(top, 0), scores.shape[1]))
    s = np.vstack([x for part in parts for x in (part, gap)][:-1]) if len(parts) > 1 else scores
    q = s * s
    for lag in range(1, top + 1):
        if lag >= longest:  # no two samples of one trajectory this far apart
            return lag
        total = np.einsum("ij,ij->j", s[lag:], s[:-lag])
        se = np.sqrt(np.einsum("ij,ij->j", q[lag:], q[:-lag]))
        if not np.any(np.abs(total) > threshold * np.where(se > 0, se, np.inf)):
            return lag
    return max_lag + 1


def _clusters(trajectory: np.ndarray, c: int) -> np.ndarray:
    """Cluster index of every sample: runs of ``c`` consecutive samples within each trajectory."""
    start = np.flatnonzero(np.r_[True, trajectory[1:] != trajectory[:-1]])
    pos = np.arange(trajectory.size) - np.repeat(start, np.diff(np.r_[start, trajectory.size]))
    per = -(-np.diff(np.r_[start, trajectory.size]) // c)  # clusters per trajectory
    return np.repeat(np.r_[0, np.cumsum(per)[:-1]], np.diff(np.r_[start, trajectory.size])) + pos // c


def sandwich_clusters(scores: np.ndarray, trajectory: np.ndarray) -> tuple[np.ndarray, int]:
    """``(cluster, length)``: every sample's cluster of the sandwich, and the clusters' length in samples.

    Single samples where the scores show no serial correlation (:func:`cluster_length` is 1), else
    runs of :data:`CLUSTER_SPAN` times the lag at which it stops being significant, within each
    trajectory (``cluster`` (N,) consecutive indices).
    """
    c = cluster_length(scores, trajectory)
    if c > 1:
        c *= CLUSTER_SPAN
    return _clusters(trajectory, c), c


def cluster_influence(M: np.ndarray, r: np.ndarray, cluster: np.ndarray, leverage: bool | float = True) -> np.ndarray:
    """Influences ``-(M'M)⁻¹ M_b' r_b`` of the clusters of the least squares ``min Σ_i ‖M_i α + r_i‖`` at ``α = 0``.

    ``M`` (N, p, d) and ``r`` (N, p) per sample, ``cluster`` (N,) consecutive cluster indices.
    ``leverage``: every cluster's residual corrected for its leverage, ``r_b ← (I - H_bb)^{-a} r_b``
    with ``H_bb = M_b (M'M)⁻¹ M_b'`` (:func:`ioc.influence.leverage_corrected` on the stack of
    clusters): ``True`` or ½ is CR2, 1 is CR3 (then the influence is exactly the change of the answer
    when the cluster is left out), False none. Returns (clusters, d).
    """
    power = 0.5 if leverage is True else float(leverage or 0.0)
    if not 0.0 <= power <= 1.0:
        raise ValueError(f"leverage must be a bool or an exponent in [0, 1], got {leverage!r}")
    N, p, d = M.shape
    B = int(cluster.max()) + 1
    M2 = M.reshape(-1, d)
    G = M2.T @ M2
    if not power:
        s = np.zeros((B, d))
        np.add.at(s, cluster, np.einsum("npi,np->ni", M, r))
        return -s @ np.linalg.inv(G)
    # in the whitened coordinates N_i = M_i W (W W' = (M'M)⁻¹, one matrix product) the leverage is
    # H_bb = N_b N_b' and the influence -W N_b'(I - H_bb)^-a r_b; ‖N_b‖ ≤ 1, so its rounding is the QR's
    mu, V = np.linalg.eigh(G)
    W = V / np.sqrt(mu)
    Nw = (M2 @ W).reshape(N, p, d)
    # clusters as padded stacks (B, c·p, d): zero rows change neither the fit nor the leverage
    first = np.r_[0, np.flatnonzero(np.diff(cluster)) + 1]
    c = int(np.max(np.diff(np.r_[first, N])))
    slot = np.arange(N) - np.repeat(first, np.diff(np.r_[first, N]))
    Nb = np.zeros((B, c, p, d))
    rb = np.zeros((B, c, p))
    Nb[cluster, slot], rb[cluster, slot] = Nw, r
    Nb, rb = Nb.reshape(B, c * p, d), rb.reshape(B, c * p)
    if c * p <= d:
        return -np.einsum("bri,br->bi", Nb, leverage_corrected(Nb, rb, lambda v: v, power)) @ W.T
    # more rows than unknowns (clusters of correlated samples): H_bb acts through the d × d core
    # N_b'N_b = U diag(λ) U' alone, and N_b'(I - H_bb)^-a r_b = (I + U diag((1 - λ)^-a - 1) U') N_b'r_b:
    # two matrix products per cluster instead of a QR of its rows (most of the precision's CPU at n = 12)
    y = np.einsum("bri,br->bi", Nb, rb)
    lam, U = np.linalg.eigh(np.swapaxes(Nb, 1, 2) @ Nb)
    z = y + np.einsum("bij,bj->bi", U, leverage_scale(lam, power) * np.einsum("bji,bj->bi", U, y))
    return -z @ W.T


def _regular(G: np.ndarray) -> np.ndarray:
    """``G``, or an :class:`~ioc.errors.IOCError` where the Gauss–Newton information is singular."""
    col = np.sqrt(np.diag(G))
    ev = np.linalg.eigvalsh(G / np.outer(col, col)) if col.min() > 0 else np.zeros(1)
    if ev[0] <= IDENTIFIABILITY_RTOL ** 2 * ev[-1]:
        cond = np.sqrt(ev[-1] / max(ev[0], 1e-300))
        raise IOCError(f"its Gauss–Newton information is singular (condition {cond:.1e} of its square root): the "
                       "data leave a direction of the cost open")
    return G


def deleted_answers(problem, result, groups, weight: float) -> list:
    """``[(S, R)]``: the fit with each group of samples weighted by ``weight``, by its Gauss–Newton linearisation.

    The certificate's replicates of the trajectory fit (:func:`ioc.assess.certificate.certify`): a
    convex reference's changes added to the answer follow the reference's own estimator, which
    tracks the data's gain estimate more closely than this fit does, and so miss the difference
    between the two that the gain figure measures. With every sample's weight ``w_i`` (``weight`` in
    the group, else 1) the linearised fit solves ``(Σ w_i M_i'M_i) α = -Σ w_i M_i'r_i``; the change is
    that step less the whole data's (about zero at the optimum), mapped to ``θ`` by ``T``. The
    terms' balancing weights stay the fit's (a deletion's change of them is not the estimator's error).

    ``groups``: sample indices into the trajectories stacked in order (``Statistics.block_samples``).

    Raises
    ------
    IOCError
        What :func:`gauss_newton` refuses, or a singular Gauss–Newton information.
    """
    gn = linearised(problem, result)
    M, G = gn.M, _regular(gn.information())
    scores = gn.scores()
    total = scores.sum(axis=0)
    base = np.linalg.solve(G, -total)
    n, m = problem.n, problem.m
    pn = vech_size(n)
    theta = np.concatenate([vech(result.S), vech(result.R)])[:gn.J.shape[-1]]
    out = []
    for idx in groups:
        Mg = M[idx].reshape(-1, M.shape[-1])
        cut = 1.0 - weight
        step = np.linalg.solve(G - cut * (Mg.T @ Mg), -(total - cut * scores[idx].sum(axis=0))) - base
        th = theta + gn.T @ step
        R = unvech(th[pn:], m) if th.size > pn else np.asarray(result.R, float)
        out.append((unvech(th[:pn], n), R))
    return out



def restarted(problem, result) -> tuple:
    """``(S, R)``: the fit moved on from its answer by one Gauss–Newton step of its own linearisation.

    The certificate's restart (:func:`ioc.assess.certificate.certify`): a solve stopped short of its
    optimum moves on when restarted at its answer, and the precision holds that move. The step
    ``-(T'J'JT)⁻¹ T'J'r`` of the linearisation the deleted-group answers use gives that move without
    building and running IPOPT again: at the optimum it is the gradient left by the stopping test
    (IPOPT's re-solve from there moved as little), and from a solve stopped early it is where
    Gauss–Newton's model puts the optimum. With ``S`` on a face of the PSD cone (the polish's) the
    step stays in the face, which the fit keeps.

    Raises
    ------
    IOCError
        What :func:`gauss_newton` refuses, a singular Gauss–Newton information, an answer that is
        not the fit's own optimum (the convex start returned), or ``S`` kept in the ``L L'``
        parametrisation (whose optimum may be on the cone's boundary, where the free step is no
        stopping error). The certificate then re-solves from the answer.
    """
    d = result.diagnostics
    where = d.get("S_parametrisation")
    if d.get("returned") != "the fit's optimum" or where not in ("free", "face"):
        raise IOCError(f"the answer is not an interior optimum of the fit's own problem ({d.get('returned')}; "
                       f"S parametrised as {where!r})")
    gn = linearised(problem, result, face=where == "face")
    step = gn.T @ np.linalg.solve(_regular(gn.information()), -gn.scores().sum(axis=0))
    n, m = problem.n, problem.m
    pn = vech_size(n)
    theta = np.concatenate([vech(result.S), vech(result.R)])[:gn.J.shape[-1]] + step
    R = unvech(theta[pn:], m) if theta.size > pn else np.asarray(result.R, float)
    return unvech(theta[:pn], n), R

def _correction(leverage) -> str:
    power = 0.5 if leverage is True else float(leverage or 0.0)
    return {0.0: "CR1", 0.5: "CR2", 1.0: "CR3"}.get(power, f"(I - H)^-{power:g}")


def influence(problem, result, leverage: bool | float = BLOCK_LEVERAGE, face: bool = False):
    """Per-cluster influences on ``[vech S, vech R]`` of the trajectory fit (its own Gauss–Newton sandwich).

    Clusters are runs of consecutive samples (:func:`sandwich_clusters`: single samples when the
    scores show no serial correlation). ``leverage``: every cluster's residual corrected for its
    leverage (:func:`cluster_influence`; CR3 by default, :data:`~ioc.influence.BLOCK_LEVERAGE`);
    False: the CR1 factor instead.

    Raises
    ------
    IOCError
        What :func:`gauss_newton` refuses, or a singular Gauss–Newton information (the data leave
        a direction of the cost open).
    """

    gn = linearised(problem, result, face)
    M = gn.M
    _regular(gn.information())
    cluster, c = sandwich_clusters(gn.scores(), gn.trajectory)
    IF = cluster_influence(M, gn.r, cluster, leverage) @ gn.T.T
    n, m = problem.n, problem.m
    if IF.shape[1] < vech_size(n) + vech_size(m):  # R fixed: no influence on it
        IF = np.hstack([IF, np.zeros((IF.shape[0], vech_size(m)))])
    note = ("cluster sandwich of the trajectory fit's own Gauss–Newton information (the Riccati equation's "
            f"derivative through its residuals; {_correction(leverage)}, clusters of {c} sample{'s' if c > 1 else ''})")
    return Influence(IF, np.zeros((IF.shape[0], 0)), note, parameters=0 if leverage else gn.T.shape[1])
