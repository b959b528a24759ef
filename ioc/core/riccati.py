"""Forward oracle: python-control's LQR with our naming.

python-control's ``lqr(A, B, Q, R)`` and ``dlqr(A, B, Q, R)`` return ``(K, S, E)`` where ``S``
is the Riccati solution. Here the state weight is ``S`` (as in the paper) and the Riccati
solution is ``P``. Weights are symmetrised first: python-control's own symmetry check is
absolute and rejects matrices that are symmetric up to rounding when their entries are large.

Without slycot, python-control solves both equations with SciPy's ``solve_continuous_are`` /
``solve_discrete_are`` and forms the gain with one ``numpy.linalg.solve``; :func:`lqr` makes
exactly those calls (the same numbers to the last bit: ``tests/model_test.py`` compares them with
``control.lqr`` / ``control.dlqr``), because importing python-control (scipy.signal, matplotlib)
costs about 2.5 s of a command line fit's start-up (issue 14).
"""

from __future__ import annotations

import numpy as np

from ..errors import SolverError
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
    import scipy.linalg as sl

    A, B = (system.A, system.B) if hasattr(system, "A") else system
    dt = getattr(system, "dt", None)
    S = sym(np.atleast_2d(S))
    R = sym(np.atleast_2d(R))
    try:
        A, B = np.array(A, float, ndmin=2), np.array(B, float, ndmin=2)
        if dt is None:  # python-control's care(), method="scipy"
            P = sl.solve_continuous_are(A, B, S, R)
            K = np.linalg.solve(R, B.T @ P)
        else:  # python-control's dare() with its zero cross weight N
            N = np.zeros((S.shape[0], R.shape[1]))
            P = sl.solve_discrete_are(A, B, S, R, e=None, s=N)
            K = np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A + N.T)
    except Exception as exc:  # SciPy raises ValueError / LinAlgError (no stabilising solution, bad shapes)
        kind = "LQR" if dt is None else "discrete LQR"
        raise SolverError(f"{kind} re-solve failed: {exc}", status="lqr-failed") from None
    return np.asarray(K), sym(np.asarray(P))


def gain_error(K, K_ref) -> float:
    """Relative gain error ``||K - K_ref|| / ||K_ref||`` (Frobenius)."""
    K_ref = np.asarray(K_ref, float)
    return float(np.linalg.norm(np.asarray(K, float) - K_ref) / max(np.linalg.norm(K_ref), np.finfo(float).tiny))
