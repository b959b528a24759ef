"""CasADi symbolic helpers of the trajectory fit.

Triangular and symmetric matrices from parameter vectors, the matrix exponential and the exact
discretisation of the closed loop, and the parametrisations of ``S`` (:class:`SParam`). CasADi
is imported inside the functions, so importing this module costs only numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...core.linalg import sym, vech, vech_size

__all__ = ["tril", "tril_values", "vech_sx", "vech_col", "sym_sx", "riccati_sx", "expm_sx", "squarings",
           "discretise_sx", "step_matrices_sx", "SParam", "CHOL", "FREE"]

#: Taylor order of the symbolic matrix exponential (after scaling to norm <= 0.1).
TAYLOR_ORDER = 12


def _placed(v, rows, cols, shape, mirror: bool = False):
    """The matrix of ``shape`` with ``v[k]`` at ``(rows[k], cols[k])`` (and at ``(cols[k], rows[k])`` if ``mirror``).

    SX or MX, as ``v``: one sparse product, so that an MX graph keeps whole-matrix operations
    (its derivatives are then built per matrix, not per entry).
    """
    import casadi as ca

    rows, cols = np.asarray(rows, int), np.asarray(cols, int)
    r, c = shape
    k = np.arange(rows.size)
    lin, src = cols * r + rows, k                 # column-major position of every entry
    if mirror:
        off = rows != cols
        lin, src = np.concatenate([lin, rows[off] * r + cols[off]]), np.concatenate([k, k[off]])
    E = ca.DM(ca.Sparsity.triplet(r * c, rows.size, lin.tolist(), src.tolist()), 1.0)
    return ca.reshape(ca.mtimes(E, v), r, c)


def _picked(M, rows, cols):
    """The entries ``M[rows[k], cols[k]]`` as a column (SX or MX, as ``M``)."""
    import casadi as ca

    r = M.shape[0]
    rows, cols = np.asarray(rows, int), np.asarray(cols, int)
    E = ca.DM(ca.Sparsity.triplet(rows.size, r * M.shape[1], np.arange(rows.size).tolist(),
                                  (cols * r + rows).tolist()), 1.0)
    return ca.mtimes(E, ca.vec(M))


def tril(v, k: int):
    """Lower-triangular k×k matrix filled row by row from the vector ``v`` (SX or MX, as ``v``)."""
    import casadi as ca

    if isinstance(v, ca.MX):
        return _placed(v, *np.tril_indices(k), (k, k))
    L = ca.SX.zeros(k, k)
    idx = 0
    for i in range(k):
        for j in range(i + 1):
            L[i, j] = v[idx]
            idx += 1
    return L


def tril_values(L) -> np.ndarray:
    """The row-wise lower triangle of ``L`` (the inverse of :func:`tril`)."""
    i, j = np.tril_indices(L.shape[0])
    return L[i, j]


def vech_sx(M, k: int) -> list:
    """Upper triangle (row-major) of the k×k symbolic ``M``, as a list of entries."""
    return [M[i, j] for i, j in zip(*np.triu_indices(k))]


def vech_col(M, k: int):
    """Upper triangle (row-major) of the k×k symbolic ``M`` as a column (SX or MX, as ``M``)."""
    import casadi as ca

    if isinstance(M, ca.MX):
        return _picked(M, *np.triu_indices(k))
    return ca.vertcat(*vech_sx(M, k))


def sym_sx(v, k: int):
    """The symmetric k×k matrix with upper triangle (row-major) ``v`` (SX or MX, as ``v``)."""
    import casadi as ca

    if isinstance(v, ca.MX):
        return _placed(v, *np.triu_indices(k), (k, k), mirror=True)
    M = ca.SX.zeros(k, k)
    for idx, (i, j) in enumerate(zip(*np.triu_indices(k))):
        M[i, j] = v[idx]
        M[j, i] = v[idx]
    return M


def riccati_sx(A, B, P, R, S, dt=None, N=None):
    """The optimal gain of the value kernel ``P`` and the Riccati residual: ``(K, residual)``.

    Continuous time (``dt`` None): ``K = R⁻¹(B'P + N')`` and the CARE ``A'P + PA - (PB + N) K + S``;
    discrete time: ``K = (R + B'PB)⁻¹(B'PA + N')`` and the DARE ``A'PA - P - (A'PB + N) K + S``
    (python-control's ``lqr`` / ``dlqr`` with the cross weight ``N``; ``N`` None: no cross term).
    """
    import casadi as ca

    if dt is None:
        PB = P @ B if N is None else P @ B + N
        K = ca.solve(R, PB.T)
        return K, A.T @ P + P @ A - PB @ K + S
    PB = P @ B
    APB = A.T @ PB if N is None else A.T @ PB + N
    K = ca.solve(R + B.T @ PB, APB.T)
    return K, A.T @ P @ A - P - APB @ K + S


def expm_sx(M, squarings: int):
    """``expm(M)`` by scaling and squaring with a Taylor polynomial (symbolic)."""
    import casadi as ca

    k = M.shape[0]
    Ms = M / (2.0 ** squarings)
    E = ca.SX.eye(k)
    for q in range(TAYLOR_ORDER, 0, -1):  # Horner: I + Ms/1 (I + Ms/2 (I + ...))
        E = ca.SX.eye(k) + (Ms @ E) / q
    for _ in range(squarings):
        E = E @ E
    return E


def squarings(norm: float, target: float) -> int:
    """Squarings that bring ``norm`` below ``target``."""
    return max(0, int(np.ceil(np.log2(max(norm, 1e-300) / target))))


def discretise_sx(Acl, B, h: float, norm0: float):
    """Exact discretisation over one sample interval for an input cubic in time.

    With ``v(s) = Σ_j q_j s^j / j!`` on ``[0, h]``:
    ``x(h) = Φ x(0) + Σ_j G_j q_j``, ``Φ = e^{Acl h}``, ``G_j = h^{j+1} φ_{j+1}(Acl h) B`` with
    ``φ_i(Z) = Σ_k Z^k / (k + i)!``. Taylor series when ``‖Acl h‖₁ ≤ 0.5`` (``norm0``, at the start,
    with a margin), else the exponential of the augmented matrix by scaling and squaring.
    Returns ``(Φ, G)``, ``G = [G_0, G_1, G_2, G_3]`` (n, 4m).
    """
    import casadi as ca

    n, m = B.shape
    if norm0 <= 0.5:
        Z = Acl * h
        Zk, Yk = ca.SX.eye(n), ca.SX(B)
        Phi = ca.SX.eye(n)
        G = [B * h, B * h ** 2 / 2, B * h ** 3 / 6, B * h ** 4 / 24]
        for k in range(1, TAYLOR_ORDER + 1):
            Zk, Yk = Zk @ Z, Z @ Yk
            Phi = Phi + Zk / math.factorial(k)
            G = [G[j] + Yk * h ** (j + 1) / math.factorial(k + j + 1) for j in range(4)]
        return Phi, ca.horzcat(*G)
    q = 4 * m
    Mc = ca.SX.zeros(n + q, n + q)
    Mc[:n, :n] = Acl
    Mc[:n, n:n + m] = B
    Mc[n:n + q - m, n + m:] = ca.SX.eye(q - m)
    E = expm_sx(Mc * h, squarings(norm0, 0.1))
    return E[:n, :n], E[:n, n:]


def step_matrices_sx(A, B, K, h: float, dt=None, norm0: float = 0.0):
    """``(Φ, G)`` of one sampling step ``x⁺ = Φ x + G q`` of the closed loop, as SX functions of ``K``.

    Continuous time: the exact discretisation of :func:`discretise_sx` for the probe's local
    cubic (``q`` its jets; ``norm0`` bounds ``‖(A - BK)h‖₁``); discrete time: the closed loop
    itself, ``Φ = A - BK`` and ``G = B`` (``q = v[k]``, the probe held over the sample).
    """
    import casadi as ca

    if dt is None:
        return discretise_sx(A - B @ K, B, h, norm0)
    return A - B @ K, ca.SX(B)


@dataclass(frozen=True, eq=False)

class SParam:
    """A parametrisation of the state weight ``S`` by a vector ``v``.

    - ``chol``: ``S = L L'``, ``L`` lower triangular (row-wise), diagonal bounded ≥ 0: PSD by
      construction, the main solve;
    - ``free``: ``S`` symmetric with ``vech S = v`` (the polish of an interior optimum);
    - ``face``: ``S = Q T T' Q'`` with ``T`` n×r lower trapezoidal: the rank-``r`` face of the
      PSD cone, regular near a rank-``r`` optimum (the polish of a boundary optimum).
    """

    kind: str
    Q: np.ndarray | None = None
    rank: int | None = None

    @classmethod
    def face(cls, Q, rank: int) -> SParam:
        return cls("face", np.asarray(Q, float), int(rank))

    def size(self, n: int) -> int:
        """Number of parameters."""
        if self.kind == "face":
            return int(np.tril_indices(n, 0, self.rank)[0].size)
        return vech_size(n)

    def sx(self, v, n: int):
        """``S`` as a symbolic matrix of its parameters ``v`` (SX or MX, as ``v``)."""
        import casadi as ca

        if self.kind == "chol":
            L = tril(v, n)
            return L @ L.T
        if self.kind == "free":
            return sym_sx(v, n)
        if isinstance(v, ca.MX):
            T = _placed(v, *np.tril_indices(n, 0, self.rank), (n, self.rank))
        else:
            T = ca.SX.zeros(n, self.rank)
            for idx, (i, j) in enumerate(zip(*np.tril_indices(n, 0, self.rank))):
                T[i, j] = v[idx]
        QT = ca.DM(self.Q) @ T
        return QT @ QT.T

    def value(self, v, n: int) -> np.ndarray:
        """``S`` from its parameters (numpy counterpart of :meth:`sx`)."""
        if self.kind == "free":
            S = np.zeros((n, n))
            S[np.triu_indices(n)] = v
            return S + np.triu(S, 1).T
        r = n if self.kind == "chol" else self.rank
        T = np.zeros((n, r))
        T[np.tril_indices(n, 0, r)] = v
        if self.kind == "face":
            T = self.Q @ T
        return T @ T.T

    def start(self, St, n: int) -> np.ndarray:
        """Parameters reproducing (the PSD part of) ``St``."""
        if self.kind == "free":
            return vech(St)
        if self.kind == "chol":
            return tril_values(np.linalg.cholesky(St + 1e-9 * max(np.trace(St) / n, 1.0) * np.eye(n)))
        Q, r = self.Q, self.rank
        M = sym(Q.T @ St @ Q)                # in Q's basis the leading r×r block carries S
        w = np.linalg.eigvalsh(M[:r, :r]).min()
        T = np.linalg.cholesky(M[:r, :r] + max(0.0, -w) * np.eye(r) + 1e-15 * np.trace(M) * np.eye(r))
        T = np.vstack([T, np.linalg.solve(T, M[:r, r:]).T])   # M ≈ T T' on the first r columns
        return T[np.tril_indices(n, 0, r)]


#: The main solve's and the interior polish's parametrisations.
CHOL = SParam("chol")
FREE = SParam("free")
