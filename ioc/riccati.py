"""Forward oracle: python-control's LQR with our naming.

python-control's ``lqr(A, B, Q, R)`` and ``dlqr(A, B, Q, R)`` return ``(K, S, E)`` where ``S``
is the Riccati solution. Here the state weight is ``S`` (as in the paper) and the Riccati
solution is ``P``. Weights are symmetrised first: python-control's own symmetry check is
absolute and rejects matrices that are symmetric up to rounding when their entries are large.
"""

from __future__ import annotations

import numpy as np

from .errors import SolverError
from .linalg import sym

__all__ = ["lqr", "gain_error"]


def lqr(system, S, R):
    """Optimal gain and Riccati solution for the cost ``(S, R)`` on ``system``.

    Parameters
    ----------
    system : LinearSystem or (A, B)
        A discrete-time :class:`~ioc.model.LinearSystem` (``dt`` set) is solved with ``dlqr``
        (the DARE), a continuous-time one with ``lqr`` (the CARE).
    S : array_like, shape (n, n)
        State weight (python-control's ``Q``).
    R : array_like, shape (m, m)

    Returns
    -------
    K : ndarray, shape (m, n)
    P : ndarray, shape (n, n)
        Stabilising solution of ``A'P + PA - P B R⁻¹ B'P + S = 0`` (continuous) or
        ``A'PA - P - A'PB (R + B'PB)⁻¹ B'PA + S = 0`` (discrete); python-control's ``S``.
    """
    import control

    A, B = (system.A, system.B) if hasattr(system, "A") else system
    dt = getattr(system, "dt", None)
    S = sym(np.atleast_2d(S))
    R = sym(np.atleast_2d(R))
    try:
        solve = control.lqr if dt is None else control.dlqr
        K, P, _ = solve(np.asarray(A, float), np.asarray(B, float), S, R)
    except Exception as exc:  # python-control raises ControlArgument / ValueError / LinAlgError
        kind = "LQR" if dt is None else "discrete LQR"
        raise SolverError(f"{kind} re-solve failed: {exc}", status="lqr-failed") from None
    return np.asarray(K), sym(np.asarray(P))


def gain_error(K, K_ref) -> float:
    """Relative gain error ``||K - K_ref|| / ||K_ref||`` (Frobenius)."""
    K_ref = np.asarray(K_ref, float)
    return float(np.linalg.norm(np.asarray(K, float) - K_ref) / max(np.linalg.norm(K_ref), np.finfo(float).tiny))
