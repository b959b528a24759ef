"""Influence functions: each block's first-order contribution to an estimate (docs/design.md §8).

For an estimate ``θ̂`` computed from block statistics, the influence of block ``b`` is the
first-order change of ``θ̂`` that block's data make, with ``θ̂ - θ ≈ Σ_b IF_b``. The cluster
sandwich over blocks, ``Cov(θ̂) ≈ Σ_b IF_b IF_b'``, is then valid for noise that is correlated
within a block (adjacent windows share their end points) and of any level per block
(heteroscedastic), and it needs no raw samples. It is what the linearized uncertainty reports
and what the certificate's gain tolerance is made of.

The expert gain's influence comes from its least squares ``K̂' = -(X'X)⁻¹X'(U - V)``; an
estimate that uses ``K̂`` adds its sensitivity to ``K̂`` times the gain's influence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import sym, sym_basis, vech
from ..core.riccati import lqr
from .likelihood import gain_sensitivities

__all__ = ["Influence", "gain_influence", "least_squares_influence", "pinv_gram", "riccati_jacobian", "BLOCK_LEVERAGE",
           "PRECISION_LEVERAGE", "leverage_scale"]

#: The leverage correction of the analytic block sandwiches (oneshot, utility-ls): CR3, the block
#: jackknife of their least squares. The errors of a block grow with its excitation (errors in the
#: variables), where CR2 (½) stays short; 3 seeds x 7 generators at 1 %, coverage of 95 % intervals
#: under AR(1) noise: oneshot 0.85 (CR1) / 0.92 (¾) / 0.96 (CR3), utility-ls 0.84 (CR2) / 0.89 / 0.95
#: (docs/design.md §8). Their intervals now take CR2 over the certificate's groups of blocks instead
#: (:data:`ioc.assess.uncertainty.GROUPED_SANDWICH`): the excess of CR3 over single blocks only made up for
#: the correlation between neighbouring short blocks.
BLOCK_LEVERAGE = 1.0
#: The leverage correction of the stated precision from the same least-squares sandwiches: CR2. The
#: precision states the root mean square error, and for a least squares with independent, equal
#: block errors ``E[r_b r_b'] = σ²(I - H_bb)``, so CR2 is unbiased for the variance, while CR3 (the
#: deletion jackknife) overstates it by about ``1/(1 - h_b)`` (Efron–Stein). The intervals take it too, over
#: the certificate's groups of blocks (over single blocks CR2 covered AR(1) noise at φ = 0.9 only 0.90-0.92:
#: the noise is correlated across neighbouring short blocks; docs/design.md §8).
PRECISION_LEVERAGE = 0.5


@dataclass
class Influence:
    """Per-block influences of the cost ``[vech S, vech R]`` and of the expert gain ``vec K̂``.

    Attributes
    ----------
    cost : ndarray (B, q)
        Influence of every block on ``[vech S, vech R]`` (the whole effect, through ``K̂`` too).
    gain : ndarray (B, m·n)
        Influence on ``K̂`` (row-major ``vec``).
    note : str
        How it was obtained.
    K, P : ndarray (B, m·n) and (B, n(n+1)/2), optional
        Influence on the result's own ``K`` (row-major ``vec``) and ``P`` (``vech``), where the
        method knows it (its unknowns hold them, or refits measured them); None otherwise. With a
        known system and ``K``, ``P`` the Riccati solution at ``(S, R)``, :mod:`ioc.uncertainty`
        derives them from ``cost`` (:func:`riccati_jacobian`).
    """

    cost: np.ndarray
    gain: np.ndarray
    note: str = ""
    #: Unknowns of the least squares the influences come from (for the small-sample correction).
    parameters: int = 1
    K: np.ndarray | None = None
    P: np.ndarray | None = None

    @property
    def blocks(self) -> int:
        return self.cost.shape[0]

    @staticmethod
    def covariance_of(rows: np.ndarray, parameters: int = 1) -> np.ndarray:
        """``Σ_b IF_b IF_b'`` with the small-sample factor ``B / (B - p)`` (``p`` unknowns).

        The residuals a sandwich is made of are shorter than the errors by the fitted degrees
        of freedom (the CR1 / HC1 correction); with 48 blocks and the 13 unknowns of a 3-state
        one-shot solve the factor is 1.37 in variance.
        """
        B = rows.shape[0]
        rows = rows - rows.mean(axis=0, keepdims=True)
        return rows.T @ rows * (B / max(B - parameters, 1))

    def cost_covariance(self) -> np.ndarray:
        return self.covariance_of(self.cost, self.parameters)


def pinv_gram(M: np.ndarray, rtol: float = None):
    """``(M'M)⁺`` through the SVD of the column-scaled ``M`` (no squared condition number).

    Returns a function ``v ↦ (M'M)⁺ v`` for vectors or column stacks.
    """
    scale = np.linalg.norm(M, axis=0)
    scale[scale == 0] = 1.0
    U, s, Vt = np.linalg.svd(M / scale, full_matrices=False)
    tol = (rtol if rtol is not None else max(M.shape) * np.finfo(float).eps) * (s[0] if s.size else 0.0)
    keep = s > tol
    V, s2 = Vt[keep].T, s[keep] ** 2

    def apply(v):  # columns of v, or of each matrix of a stack
        v = np.asarray(v, float)
        w = v / (scale[:, None] if v.ndim >= 2 else scale)
        out = V @ ((V.T @ w) / (s2[:, None] if v.ndim >= 2 else s2))
        return out / (scale[:, None] if v.ndim >= 2 else scale)

    return apply


def gain_influence(stats, K_hat: np.ndarray, leverage: bool | float = False) -> np.ndarray:
    """Influence (B, m·n) of every block on the least-squares gain ``K̂`` (eq. 7).

    ``K̂' - K' ≈ -(X'X)⁻¹ Σ_b X_b'(W_b + X_b K̂')`` with the block factors of ``[X, W]``;
    ``leverage``: every block's residual corrected for its leverage as in
    :func:`least_squares_influence`.
    """
    power = _leverage_power(leverage)
    n = stats.n
    Rz = stats.gain.total
    Rx = Rz[:, :n]
    G = Rx.T @ Rx  # X'X (small, n × n, well scaled by the data)
    coef = np.vstack([K_hat.T, np.eye(K_hat.shape[0])])  # [K̂'; I]: W + X K̂' = Z [K̂'; I]
    out = np.zeros((len(stats.gain.blocks), K_hat.size))
    for idx, Rb in _stacks(stats.gain.blocks):  # the blocks of one shape at once (B, rows, n + m)
        e = Rb @ coef
        if power:
            e = leverage_corrected(Rb[..., :n], e, lambda v: np.linalg.solve(G, v), power)
        g = np.swapaxes(Rb[..., :n], -1, -2) @ e  # X_b' e_b  (n × m)
        out[idx] = -np.swapaxes(np.linalg.solve(G, g), -1, -2).reshape(len(idx), -1)
    return out


def _stacks(blocks):
    """``(indices, stack)`` of the non-empty blocks of each shape: the per-block algebra on a stack at once."""
    shapes = {}
    for b, Rb in enumerate(blocks):
        if Rb.shape[0]:
            shapes.setdefault(Rb.shape, []).append(b)
    return [(idx, np.stack([blocks[b] for b in idx])) for idx in shapes.values()]


def _leverage_power(leverage) -> float:
    """The exponent of a ``leverage`` argument: False none, True CR2 (½), a number itself."""
    if leverage is True:
        return 0.5
    power = float(leverage or 0.0)
    if not 0.0 <= power <= 1.0:
        raise ValueError(f"leverage must be a bool or an exponent in [0, 1], got {leverage!r}")
    return power


def leverage_scale(lam: np.ndarray, power: float) -> np.ndarray:
    """``(1 - λ)^-power - 1`` of a leverage's eigenvalues ``λ``, the factor capped at 10 (:func:`leverage_corrected`).

    The cap: a block that alone determines a direction (``λ = 1``) cannot say how well the rest do.
    """
    return np.clip(1.0 - lam, 0.1 ** (1.0 / power), None) ** -power - 1.0


def leverage_corrected(Mb: np.ndarray, r: np.ndarray, solve, power: float = 0.5) -> np.ndarray:
    """``(I - H_bb)^{-power} r`` with ``H_bb = M_b (M'M)⁺ M_b'`` (on a block's reduced rows: the same as on its rows).

    One block (``Mb`` (rows, p), ``r`` (rows,) or (rows, k)) or a stack of blocks (``Mb`` (B, rows, p),
    ``r`` (B, rows)); ``solve`` applies ``(M'M)⁺`` to columns (broadcast over a stack). ``power``
    ½ is the CR2 correction of Bell and McCaffrey; 1 is CR3, the block jackknife of the least
    squares (``(M'M - M_b'M_b)⁻¹ M_b' r_b``), which also allows for errors that grow with the
    block's excitation (errors in the variables). Either factor is capped at 10.
    """
    floor = 0.1 ** (1.0 / power)  # (1 - h)^-power ≤ 10: a block that alone determines a direction
    vector = r.ndim == Mb.ndim - 1
    if vector:
        r = r[..., None]
    rows, p = Mb.shape[-2:]
    if rows <= p:
        H = Mb @ solve(np.swapaxes(Mb, -1, -2))
        w, V = np.linalg.eigh(np.eye(rows) - 0.5 * (H + np.swapaxes(H, -1, -2)))
        w = np.clip(w, floor, None) ** power
        out = V @ ((np.swapaxes(V, -1, -2) @ r) / w[..., None])
    else:
        # more rows than columns (a cluster of samples): H = Q (R (M'M)⁺ R') Q' with M_b = QR has rank ≤ p,
        # and I - H is the identity off range(Q), so only the p × p core needs an eigendecomposition
        Q, Rb = np.linalg.qr(Mb)
        T = Rb @ solve(np.swapaxes(Rb, -1, -2))
        lam, U = np.linalg.eigh(0.5 * (T + np.swapaxes(T, -1, -2)))
        scale = leverage_scale(lam, power)  # the same cap as above
        QU = Q @ U
        out = r + QU @ ((np.swapaxes(QU, -1, -2) @ r) * scale[..., None])
    return out[..., 0] if vector else out


def least_squares_influence(M: np.ndarray, theta: np.ndarray, block_rows, dM_dK=None, gain_if=None,
                            residual=None, leverage: bool | float = False) -> np.ndarray:
    """Influence (B, p) of every block on ``θ̂ = argmin ||M θ - b||``.

    Parameters
    ----------
    M : ndarray (rows, p)
        The whole (weighted) system.
    theta : ndarray (p,)
        The solution.
    block_rows : iterable of (M_b, b_b)
        Every block's rows of the same system (their sum of ``M_b'M_b`` is ``M'M``).
    dM_dK : callable(Δ) -> (dM θ̂, dM' r), optional
        When ``M`` depends on ``K̂``: for a direction ``Δ`` of ``K̂``, the change of ``M θ̂`` (rows of
        ``M``) and ``dM'`` times the residual ``r = b - M θ̂``.
    gain_if : ndarray (B, m·n), optional
        The gain's influence, with ``dM_dK``.
    residual : ndarray, optional
        ``r = b - M θ̂`` of the whole system (for ``dM_dK``).
    leverage : bool or float
        Correct every block's residual for its leverage, ``r_b ← (I - H_bb)^{-a} r_b`` with
        ``H_bb = M_b (M'M)⁺ M_b'``: a block that holds much of the excitation (the start of a
        decaying trajectory) pulls the fit towards itself, so its residual is shorter than its
        error. ``True`` or ½ is the CR2 sandwich of Bell and McCaffrey, 1 the CR3 one (the block
        jackknife, see :func:`leverage_corrected`). Then no ``B/(B - p)`` factor is applied.
    """
    power = _leverage_power(leverage)
    solve = pinv_gram(M)
    block_rows = list(block_rows)
    IF = np.zeros((len(block_rows), theta.size))
    # the blocks of one shape at once (a stack): the same algebra as block by block
    for idx, Mb in _stacks([Mb for Mb, _ in block_rows]):
        r = np.stack([block_rows[b][1] for b in idx]) - Mb @ theta
        if power:
            r = leverage_corrected(Mb, r, solve, power)
        IF[idx] = solve(np.swapaxes(Mb, -1, -2) @ r[..., None])[..., 0]
    if dM_dK is not None and gain_if is not None:
        mn = gain_if.shape[1]
        J = np.empty((theta.size, mn))
        for k in range(mn):
            delta = np.zeros(mn)
            delta[k] = 1.0
            dMtheta, dMt_r = dM_dK(delta)
            J[:, k] = solve(dMt_r - M.T @ dMtheta)
        IF = IF + gain_if @ J.T
    return IF


def riccati_jacobian(system, S, R, K=None, P=None):
    """Derivatives of the LQR gain and Riccati solution with respect to ``[vech S, vech R]``.

    Differentiating the Riccati equation at its stabilising solution, with ``A_c = A - BK``
    (docs/design.md §8), every direction ``(dS, dR)`` gives ``dP`` from one Lyapunov equation
    and ``dK`` from it::

        continuous:  A_c'dP + dP A_c + dS + K'dR K = 0        dK = R⁻¹(B'dP - dR K)
        discrete:    dP = A_c'dP A_c + dS + K'dR K           dK = (R + B'PB)⁻¹(B'dP A_c - dR K)

    (the terms in ``dK`` cancel in ``dP`` because ``K`` is optimal).

    Parameters
    ----------
    system : LinearSystem
        ``dt`` set: discrete time.
    S, R : ndarray
        The cost the derivative is taken at.
    K, P : ndarray, optional
        Its gain and Riccati solution (from :func:`ioc.riccati.lqr` when not given).

    Returns
    -------
    J_K : ndarray (m·n, q)
        ``d vec K / d θ`` (row-major ``vec``), ``θ = [vech S, vech R]``, ``q = n(n+1)/2 + m(m+1)/2``.
    J_P : ndarray (n(n+1)/2, q)
        ``d vech P / d θ``.
    """
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    if K is None or P is None:
        K, P = lqr(system, S, R)
    n, m = B.shape
    E_S, E_R = sym_basis(n), sym_basis(m)
    q = len(E_S) + len(E_R)
    dS = np.concatenate([E_S, np.zeros((len(E_R), n, n))])
    dR = np.concatenate([np.zeros((len(E_S), m, m)), E_R])
    # the cost's directions only: the system's stay (likelihood.gain_sensitivities serves both)
    dK, dP = gain_sensitivities(A, B, np.asarray(R, float), K, P, dS, dR, np.zeros((q, n, n)), np.zeros((q, n, m)),
                                getattr(system, "dt", None) is not None)
    return dK.reshape(q, -1).T, vech(sym(dP)).T
