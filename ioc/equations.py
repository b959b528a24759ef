"""The window equations of DESIGN §3 as linear maps on the window-moment features.

Every window equation is a linear functional of the window's moments,
``<δxx, A1> + <Ixx, A2> + <Ixu, A3>``, i.e. ``F @ c`` with ``F = WindowMoments.features()``
and ``c = [vech(A1), vech(A2), vec(A3)]``. Each unknown contributes one such column, so a
least-squares system is ``F @ C @ θ = F @ c0`` and can be solved on the QR-reduced moments
``Rf`` (``WindowMoments.reduced()``) at a cost independent of the data length.

- :func:`policy_evaluation_system` — off-policy PI (eq. 11–12, DESIGN §3.1 step 2)::

      <δxx, P> - 2 tr(R K⁺ (Ixu + Ixx K')) = -<Ixx, S + K'R K>        unknowns vech(P), vec(K⁺)

- :func:`cost_extraction_system` — batch LS on the cost (eq. 19, DESIGN §3.1 step 4,
  with the end-point differences ``δxx`` on the right-hand side, not ``Ixx``)::

      <Ixx, S> - 2 tr(R 𝒦 (Ixu + ½ Ixx 𝒦')) = -<δxx, 𝒫>                  unknowns vech(S), vech(R)

- :func:`fixed_point_system` — the one-shot convex IOC (DESIGN §3.2)::

      <δxx, P> + <Ixx, S> - 2 tr(R K (Ixu + ½ Ixx K')) = 0              unknowns vech(P), vech(S), vech(R)
"""

from __future__ import annotations

import numpy as np

from .linalg import sym, triu, vech, vech_size

__all__ = ["feature_size", "functional", "p_columns", "s_columns", "r_columns", "kplus_columns",
           "policy_evaluation_system", "cost_extraction_system", "fixed_point_system"]


def feature_size(n: int, m: int) -> int:
    return 2 * vech_size(n) + n * m


def functional(n: int, m: int, A1=None, A2=None, A3=None) -> np.ndarray:
    """Column ``c`` with ``F @ c = <δxx, A1> + <Ixx, A2> + <Ixu, A3>`` (A1, A2 symmetrised)."""
    p = vech_size(n)
    c = np.zeros(feature_size(n, m))
    if A1 is not None:
        c[:p] = vech(sym(A1))
    if A2 is not None:
        c[p:2 * p] = vech(sym(A2))
    if A3 is not None:
        c[2 * p:] = np.asarray(A3, float).reshape(-1)
    return c


def p_columns(n: int, m: int) -> np.ndarray:
    """Columns of ``<δxx, P>`` over ``vech(P)``."""
    p = vech_size(n)
    C = np.zeros((feature_size(n, m), p))
    C[:p] = np.eye(p)
    return C


def s_columns(n: int, m: int) -> np.ndarray:
    """Columns of ``<Ixx, S>`` over ``vech(S)``."""
    p = vech_size(n)
    C = np.zeros((feature_size(n, m), p))
    C[p:2 * p] = np.eye(p)
    return C


def r_columns(K: np.ndarray) -> np.ndarray:
    """Columns of ``-2 tr(R K (Ixu + ½ Ixx K'))`` over ``vech(R)`` (K of shape (m, n))."""
    K = np.asarray(K, float)
    m, n = K.shape
    cols = []
    for a, b in zip(*triu(m)):
        # N_ab = Σ_i K_ai Ixu_ib + ½ Σ_ij K_ai Ixx_ij K_bj ;  tr(R N) counts N_ab + N_ba for a < b
        A2 = np.outer(K[a], K[b])
        A3 = np.zeros((n, m))
        A3[:, b] += K[a]
        if a != b:
            A2 = A2 + np.outer(K[b], K[a])
            A3[:, a] += K[b]
        cols.append(-2.0 * functional(n, m, A2=0.5 * A2, A3=A3))
    return np.stack(cols, axis=1)


def kplus_columns(K: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Columns of ``-2 tr(R K⁺ (Ixu + Ixx K'))`` over ``vec(K⁺)`` (row-major, K⁺ of shape (m, n))."""
    K, R = np.asarray(K, float), np.asarray(R, float)
    m, n = K.shape
    G = K.T @ R  # (n, m): (Ixx K'R)_ia = <Ixx, e_i G[:, a]'>
    cols = []
    for a in range(m):
        for i in range(n):
            A2 = np.zeros((n, n))
            A2[i] = G[:, a]
            A3 = np.zeros((n, m))
            A3[i] = R[:, a]  # (Ixu R)_ia = Σ_b Ixu_ib R_ba
            cols.append(-2.0 * functional(n, m, A2=A2, A3=A3))
    return np.stack(cols, axis=1)


def policy_evaluation_system(K, R, S):
    """``(C, c0)`` of the PI window equation for unknowns ``[vech(P), vec(K⁺)]``."""
    K = np.asarray(K, float)
    m, n = K.shape
    C = np.hstack([p_columns(n, m), kplus_columns(K, R)])
    c0 = functional(n, m, A2=-(np.asarray(S, float) + K.T @ R @ K))
    return C, c0


def cost_extraction_system(K_kernel, P_kernel):
    """``(C, c0)`` of the cost-extraction window equation for unknowns ``[vech(S), vech(R)]``."""
    K_kernel = np.asarray(K_kernel, float)
    m, n = K_kernel.shape
    C = np.hstack([s_columns(n, m), r_columns(K_kernel)])
    c0 = functional(n, m, A1=-np.asarray(P_kernel, float))
    return C, c0


def fixed_point_system(K):
    """``C`` of the homogeneous one-shot window equation for unknowns ``[vech(P), vech(S), vech(R)]``."""
    K = np.asarray(K, float)
    m, n = K.shape
    return np.hstack([p_columns(n, m), s_columns(n, m), r_columns(K)])
