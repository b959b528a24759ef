"""The data-driven equations of every model-free method, written once (docs/design.md §3).

**The Bellman window equation.** For behaviour data ``(x, u)`` of ``dx/dt = Ax + Bu`` (or
``x⁺ = Ax + Bu``), an evaluation gain ``K`` with value kernel ``P`` for the cost ``(S, R)``,
``e = u + K x`` and ``G = B'P`` (continuous) or ``G = B'P(A - BK)``, ``H = B'PB`` (discrete), each
window ``[t_a, t_b]`` satisfies (eq. 10–11 of the paper, rewritten in ``G``)::

    <δxx, P> + <Ixx, S + K'RK> - 2 <Ixu + Ixx K', G'> [- <Iee, H>] = 0                 (B)

with ``δxx = x_b x_b' - x_a x_a'`` and the window moments ``Ixx = ∫xx'``, ``Ixu = ∫xu'`` (sums
over the samples in discrete time, where ``Iee = Σ ee'`` brings in ``Iuu = Σ uu'``). Every
equation of the model-free methods is (B) with some of ``(P, S, R, G, H)`` unknown:

- off-policy policy evaluation (paper eq. 11–12): ``(S, R, K)`` known, unknowns ``P`` and
  ``G = R K⁺`` (continuous; the next gain is ``K⁺ = R⁻¹G``) or ``P, G, H`` (discrete;
  ``K⁺ = (R + H)⁻¹(G + HK)``);
- the fixed point of the iteration (docs/design.md §3.2): ``K = K̂`` and ``G = R K̂``, unknowns
  ``P, S, R`` (and ``H``): the one-shot equation ``<δxx, P> + <Ixx, S - K̂'RK̂> - 2<Ixu, K̂'R> [...] = 0``;
- cost extraction (paper eq. 19, with the end-point differences ``δxx`` on the right-hand side):
  ``P = 𝒫`` and ``K = 𝒦`` known, ``G = R𝒦``, unknowns ``S, R`` (and ``H``).

:func:`bellman_coefficients` writes (B) once, as the coefficient matrices of the features;
the systems below take their columns from it by evaluating it on a basis of the unknowns.

**The utility rows.** Every sample with a measured utility gives ``<xx', S> + <uu', R> = ξ``
(:func:`ioc.core.linalg.utility_features`).

A coefficient vector ``c`` acts on a window's feature row ``f = [svec δxx, svec Ixx, vec Ixu
(, svec Iuu)]`` (``svec``: the upper triangle with off-diagonals doubled), so every window
equation is ``F @ c = 0`` and its least squares can be posed on the QR-reduced features.
"""

from __future__ import annotations

import functools

import numpy as np

from ..core.linalg import sym, sym_basis, unvech, vech, vech_size

__all__ = ["feature_size", "functional", "bellman_coefficients", "policy_evaluation_system",
           "cost_extraction_system", "fixed_point_system", "fixed_point_utility_system", "fixed_point_utility_rows",
           "feature_block_scales",
           "is_discrete_features", "implied_gain_from_data",
           "gain_basis"]

_EPS = np.finfo(float).eps


def feature_size(n: int, m: int, discrete: bool = False) -> int:
    """Length of a window's feature row."""
    return 2 * vech_size(n) + n * m + (vech_size(m) if discrete else 0)


def functional(n: int, m: int, A1=None, A2=None, A3=None, A4=None, discrete: bool = False) -> np.ndarray:
    """Coefficients ``c`` with ``F @ c = <δxx, A1> + <Ixx, A2> + <Ixu, A3> + <Iuu, A4>``.

    Works over a leading batch axis (``A1`` of shape (k, n, n) gives ``c`` of shape (k, d)).
    """
    p = vech_size(n)
    batch = next((a.shape[:-2] for a in (A1, A2, A3, A4) if a is not None and np.ndim(a) > 2), ())
    c = np.zeros(batch + (feature_size(n, m, discrete),))
    if A1 is not None:
        c[..., :p] = vech(sym(A1))
    if A2 is not None:
        c[..., p:2 * p] = vech(sym(A2))
    if A3 is not None:
        c[..., 2 * p:2 * p + n * m] = np.asarray(A3, float).reshape(batch + (n * m,))
    if A4 is not None:
        if not discrete:
            raise ValueError("an Iuu coefficient needs discrete-time features")
        c[..., 2 * p + n * m:] = vech(sym(A4))
    return c


def _tr(M):
    return np.swapaxes(M, -1, -2)


def bellman_coefficients(K, *, P=None, S=None, R=None, G=None, H=None):
    """Coefficients ``(A1, A2, A3, A4)`` of the terms of (B) whose matrices are given.

    Each argument may carry a leading batch axis; a missing one is a zero term, so the result
    is linear in each of ``P, S, R, G, H`` (for fixed ``K``) and the columns of any system are
    evaluations on a basis. ``H`` (discrete time) adds ``-<Iee, H>``, ``Iee = Σ (u + Kx)(u + Kx)'``.
    """
    K = np.asarray(K, float)
    A1 = P
    A2 = 0.0
    if S is not None:
        A2 = A2 + S
    if R is not None:
        A2 = A2 + K.T @ R @ K
    A3 = None
    if G is not None:
        KG = K.T @ G
        A2 = A2 - (KG + _tr(KG))                 # -2 <Ixx K', G'> = -<Ixx, 2 sym(K'G)>
        A3 = -2.0 * _tr(G)                       # -2 <Ixu, G'>
    A4 = None
    if H is not None:                            # -<Iee, H>, Iee = Iuu + K Iux + Ixu K' + K Ixx K'
        A2 = A2 - K.T @ H @ K
        A3 = (0.0 if A3 is None else A3) - 2.0 * (K.T @ H)
        A4 = -H
    return A1, (None if np.isscalar(A2) else A2), A3, A4


def _columns(n, m, discrete, coefficients):
    """Columns (d, k) of a batch of coefficient tuples (each with a leading axis k)."""
    A1, A2, A3, A4 = coefficients
    return functional(n, m, A1, A2, A3, A4, discrete).T


def gain_basis(m: int, n: int) -> np.ndarray:
    """Basis ``E_ai`` (m·n, m, n) of ``m × n`` matrices in row-major ``vec`` order."""
    E = np.zeros((m * n, m, n))
    E[np.arange(m * n), np.repeat(np.arange(m), n), np.tile(np.arange(n), m)] = 1.0
    return E


def policy_evaluation_system(K, R, S, discrete: bool = False):
    """``(C, c0)`` of off-policy policy evaluation at gain ``K`` for the cost ``(S, R)``.

    Continuous time: unknowns ``[vech P, vec K⁺]`` (the paper's eq. 12, ``G = R K⁺``).
    Discrete time: unknowns ``[vech P, vec G, vech H]``. The window rows are ``F @ (C θ - c0) = 0``.
    """
    K, R, S = (np.asarray(a, float) for a in (K, R, S))
    m, n = K.shape
    parts = [_columns(n, m, discrete, bellman_coefficients(K, P=sym_basis(n)))]
    if discrete:
        parts.append(_columns(n, m, discrete, bellman_coefficients(K, G=gain_basis(m, n))))
        parts.append(_columns(n, m, discrete, bellman_coefficients(K, H=sym_basis(m))))
    else:
        parts.append(_columns(n, m, discrete, bellman_coefficients(K, G=R @ gain_basis(m, n))))
    c0 = -functional(n, m, *bellman_coefficients(K, S=S, R=R), discrete=discrete)
    return np.hstack(parts), c0


def cost_extraction_system(K_kernel, P_kernel, discrete: bool = False):
    """``(C, c0)`` of the cost-extraction window equation for unknowns ``[vech S, vech R (, vech H)]``."""
    K = np.asarray(K_kernel, float)
    m, n = K.shape
    Em = sym_basis(m)
    parts = [_columns(n, m, discrete, bellman_coefficients(K, S=sym_basis(n))),
             _columns(n, m, discrete, bellman_coefficients(K, R=Em, G=Em @ K))]
    if discrete:
        parts.append(_columns(n, m, discrete, bellman_coefficients(K, H=Em)))
    c0 = -functional(n, m, *bellman_coefficients(K, P=np.asarray(P_kernel, float)), discrete=discrete)
    return np.hstack(parts), c0


def fixed_point_system(K, discrete: bool = False, cross: bool = False):
    """``C`` of the homogeneous one-shot window equation for unknowns ``[vech P, vech S, vech R (, vech H)]``.

    ``cross``: the cost ``x'Sx + 2x'Nu + u'Ru`` with ``vec N`` (row-major) appended to the unknowns.
    At the fixed point ``G = RK̂ - N'`` in both time domains (the optimal gain is ``R⁻¹(B'P + N')``,
    resp. ``(R + H)⁻¹(B'PA + N')``); the stage cost under ``K̂`` adds ``-2 sym(NK̂)`` to the ``Ixx``
    coefficient, which ``G``'s share cancels, so ``N`` enters as ``2 <Ixu, N>`` alone.
    """
    K = np.asarray(K, float)
    # a fit and its certificate ask for the same few gains many times over (each refit's rank decision
    # against its noise, the figures): the system is a function of K alone, kept read-only
    return _fixed_point_system(K.tobytes(), K.shape, bool(discrete), bool(cross))


@functools.lru_cache(maxsize=64)
def _fixed_point_system(key: bytes, shape: tuple, discrete: bool, cross: bool) -> np.ndarray:
    K = np.frombuffer(key, float).reshape(shape)
    m, n = K.shape
    Em = sym_basis(m)
    parts = [_columns(n, m, discrete, bellman_coefficients(K, P=sym_basis(n))),
             _columns(n, m, discrete, bellman_coefficients(K, S=sym_basis(n))),
             _columns(n, m, discrete, bellman_coefficients(K, R=Em, G=Em @ K))]
    if discrete:
        parts.append(_columns(n, m, discrete, bellman_coefficients(K, H=Em)))
    if cross:
        parts.append(functional(n, m, A3=2.0 * gain_basis(n, m), discrete=discrete).T)
    C = np.hstack(parts)
    C.flags.writeable = False
    return C


def fixed_point_utility_system(Rf, Ru, K, utility_weight: float = 1.0, cross: bool = False):
    """The one-shot least squares on ``θ = [vech P, vech S, vech R (, vech H)]`` (docs/design.md §3.2).

    Rows: the QR-reduced fixed-point window equations ``Rf C θ = 0`` and, when ``Ru`` (the
    triangular factor of ``[Fx, Fu, -ξ]``, with ``cross`` of ``[Fx, Fu, 2 X⊗U, -ξ]`` and ``vec N``
    appended to ``θ``) is given, the utility rows ``Ru[:, :-1] θ_SR =
    -Ru[:, -1]``. Each block is divided by its Frobenius scale (the utility block further
    multiplied by ``utility_weight``).

    Returns
    -------
    M, b : ndarray
    scales : ndarray
        Per-column size without cancellation (block-wise, see
        :func:`feature_block_scales`), for a scale-aware rank.
    block_norms : (float, float)
        The Frobenius scales of the window and utility blocks: a utility weight ``w`` relative to
        plain stacking of the two blocks is ``utility_weight = w · un / wn`` here.
    """
    return fixed_point_utility_rows(Rf, Ru, K, cross)(utility_weight)


def fixed_point_utility_rows(Rf, Ru, K, cross: bool = False):
    """``system(utility_weight)``: :func:`fixed_point_utility_system` at any weight, its blocks formed once.

    A fit that reweights the utility rows (oneshot's two-step weighting) asks for the system at two
    weights; the window block, the utility block and their scales do not depend on the weight.

    Examples
    --------
    >>> import numpy as np
    >>> from ioc.equations.bellman import fixed_point_utility_rows, fixed_point_utility_system
    >>> rng = np.random.default_rng(0)
    >>> Rf, Ru, K = rng.standard_normal((20, 15)), rng.standard_normal((9, 8)), rng.standard_normal((1, 3))
    >>> system = fixed_point_utility_rows(Rf, Ru, K)
    >>> all(np.array_equal(a, b) for a, b in zip(system(2.0)[:3], fixed_point_utility_system(Rf, Ru, K, 2.0)[:3]))
    True
    """
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    pn, pm = vech_size(n), vech_size(m)
    C = fixed_point_system(K, is_discrete_features(Rf.shape[1], n, m), cross)  # discrete: + vech H
    Mw = Rf @ C
    scale_w = feature_block_scales(Rf, C, n, m)
    wn = max(np.linalg.norm(scale_w), 1e-300)
    if Ru is None or Ru.shape[0] == 0:
        return lambda utility_weight=1.0: (Mw / wn, np.zeros(Mw.shape[0]), scale_w / wn, (wn, None))
    Mu = np.zeros((Ru.shape[0], C.shape[1]))
    Mu[:, pn:2 * pn + pm] = Ru[:, :pn + pm]
    if cross:  # the factor of [Fx, Fu, 2 X⊗U, -ξ]: the cross features go with vec N, the last unknowns
        Mu[:, -n * m:] = Ru[:, pn + pm:-1]
    un0 = max(np.linalg.norm(Mu), 1e-300)
    col_u = np.linalg.norm(Mu, axis=0)

    def system(utility_weight=1.0):
        un = un0 / utility_weight
        M = np.vstack([Mw / wn, Mu / un])
        b = np.concatenate([np.zeros(Mw.shape[0]), -Ru[:, -1] / un])
        scales = np.sqrt((scale_w / wn) ** 2 + (col_u / un) ** 2)
        return M, b, scales, (wn, un0)

    return system


def feature_block_scales(reduced_moments: np.ndarray, C: np.ndarray, n: int, m: int | None = None) -> np.ndarray:
    """Per column of ``C``, the sum over the δxx/Ixx/Ixu(/Iuu) feature blocks of each block's norm.

    On pure expert data ``Ixu + Ixx K'`` cancels: the column is tiny although each block is
    not. Measuring columns against this scale exposes the cancellation.
    """
    p = vech_size(n)
    d = C.shape[0]
    if m is None:  # continuous-time features: 2p + nm columns
        cuts = [0, p, 2 * p, d]
    else:
        cuts = [0, p, 2 * p, 2 * p + n * m] + ([d] if d > 2 * p + n * m else [])
    return sum(np.linalg.norm(reduced_moments[:, a:b] @ C[a:b], axis=0) for a, b in zip(cuts[:-1], cuts[1:]))


def is_discrete_features(d: int, n: int, m: int) -> bool:
    """Whether window features of width ``d`` carry the discrete-time ``Iuu`` block."""
    return d == feature_size(n, m, True) and d != feature_size(n, m, False)


def implied_gain_from_data(Rf: np.ndarray, K0: np.ndarray, S: np.ndarray, R: np.ndarray, discrete: bool,
                           iterations: int = 30, noise_factor: np.ndarray | None = None):
    """The optimal gain of ``(S, R)`` by off-policy policy iteration on window moments from ``K0``.

    Returns ``None`` when the window equations do not determine the policy evaluation (no
    exploratory data). Each step solves the policy-evaluation least squares of
    :func:`ioc.equations.policy_evaluation_system` on the reduced features ``Rf``.

    ``noise_factor`` (the factor of the rows' noise, ``Rn'Rn ≈ E[N'N]``) makes each step a
    bias-compensated least squares on the Gram ``Rf'Rf - Rn'Rn``: the end-point products and
    integrals of noisy states are regressors with noise, and plain least squares shrinks the
    kernel towards zero (docs/design.md §4.5).
    """
    K = np.asarray(K0, float)
    m, n = K.shape
    pn, pm = vech_size(n), vech_size(m)
    try:
        np.linalg.cholesky(sym(R))  # the policy improvement needs R ≻ 0
    except np.linalg.LinAlgError:
        return None
    gram = None
    if noise_factor is not None and noise_factor.size:
        gram = Rf.T @ Rf - noise_factor.T @ noise_factor
    for _ in range(iterations):
        C, c0 = policy_evaluation_system(K, R, S, discrete)
        M, b = Rf @ C, Rf @ c0
        sv = np.linalg.svd(M, compute_uv=False)
        if sv.size < M.shape[1] or sv[-1] <= M.shape[1] * _EPS * 1e2 * sv[0]:
            return None
        theta = None
        if gram is not None:
            H = C.T @ gram @ C
            try:
                np.linalg.cholesky(sym(H))  # the compensated Gram must stay positive definite
                theta = np.linalg.solve(sym(H), C.T @ gram @ c0)
            except np.linalg.LinAlgError:
                theta = None
        if theta is None:
            theta = np.linalg.lstsq(M, b, rcond=None)[0]
        if discrete:
            G = theta[pn:pn + m * n].reshape(m, n)
            H = unvech(theta[pn + m * n:pn + m * n + pm], m)
            K_new = np.linalg.solve(sym(R) + H, G + H @ K)
        else:
            K_new = theta[pn:pn + m * n].reshape(m, n)
        step = np.linalg.norm(K_new - K)
        K = K_new
        if not np.isfinite(step) or step <= 1e2 * _EPS * max(np.linalg.norm(K), 1.0):
            break
    return K if np.all(np.isfinite(K)) else None
