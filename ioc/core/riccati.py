"""Forward oracle: python-control's LQR with our naming.

python-control's ``lqr(A, B, Q, R)`` and ``dlqr(A, B, Q, R)`` return ``(K, S, E)`` where ``S``
is the Riccati solution. Here the state weight is ``S`` (as in the paper) and the Riccati
solution is ``P``. Weights are symmetrised first: python-control's own symmetry check is
absolute and rejects matrices that are symmetric up to rounding when their entries are large.

Without slycot, python-control solves both equations with SciPy's ``solve_continuous_are`` /
``solve_discrete_are`` and forms the gain with one ``numpy.linalg.solve``; :func:`lqr` makes
exactly those calls (the same numbers to the last bit: ``tests/model_test.py`` compares them with
``control.lqr`` / ``control.dlqr``), because importing python-control (scipy.signal, matplotlib)
would dominate a command line fit's start-up (docs/design.md §6.1).
"""

from __future__ import annotations

import numpy as np

from ..errors import SolverError
from .linalg import sym

__all__ = ["lqr", "gain_error"]


def lqr(system, S, R):
    """Optimal gain and Riccati solution for the cost ``(S, R)`` on ``system``.

    The forward oracle of every method: the recovered cost is judged by the gain it implies.

    Parameters
    ----------
    system : LinearSystem or (A, B)
        A discrete-time :class:`~ioc.data.model.LinearSystem` (``dt`` set) is solved as
        python-control's ``dlqr`` (the DARE), a continuous-time one as ``lqr`` (the CARE).
    S : array_like, shape (n, n)
        State weight (python-control's ``Q``), symmetric positive semidefinite.
    R : array_like, shape (m, m)
        Input weight, symmetric positive definite; a scalar for ``m = 1``.

    Returns
    -------
    K : ndarray, shape (m, n)
        Optimal gain of ``u = -K x``.
    P : ndarray, shape (n, n)
        Stabilising solution of ``A'P + PA - P B R⁻¹ B'P + S = 0`` (continuous) or
        ``A'PA - P - A'PB (R + B'PB)⁻¹ B'PA + S = 0`` (discrete); python-control's ``S``.

    Raises
    ------
    SolverError
        No stabilising solution, or shapes that do not fit (``status="lqr-failed"``).

    See Also
    --------
    gain_error : Relative distance of two gains.
    ioc.QuadraticCost.lqr : The same for a cost object.
    control.lqr, control.dlqr : python-control's solvers (``Q`` for ``S``, ``S`` for ``P``).
    scipy.linalg.solve_continuous_are, scipy.linalg.solve_discrete_are : The Riccati solvers used.

    Examples
    --------
    The double integrator with ``S = I`` and ``R = 1`` has the gain ``[1, √3]``:

    >>> import numpy as np
    >>> import ioc
    >>> A = np.array([[0.0, 1.0], [0.0, 0.0]])
    >>> B = np.array([[0.0], [1.0]])
    >>> K, P = ioc.lqr((A, B), np.eye(2), 1.0)
    >>> np.round(K, 4)
    array([[1.    , 1.7321]])
    >>> bool(np.allclose(K, B.T @ P))
    True

    A discrete-time system (``dt`` set) is solved with the DARE:

    >>> sampled = ioc.LinearSystem(np.eye(2) + 0.1 * A, 0.1 * B, dt=0.1)
    >>> K, P = ioc.lqr(sampled, np.eye(2), 1.0)
    >>> np.round(K, 4)
    array([[0.917 , 1.6821]])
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
    """Relative gain error ``||K - K_ref|| / ||K_ref||`` (Frobenius norms).

    Parameters
    ----------
    K : array_like, shape (m, n)
        The gain to judge, e.g. ``result.K`` of :func:`ioc.fit`.
    K_ref : array_like, shape (m, n)
        The reference gain, e.g. the expert's (:func:`ioc.estimate_gain`) or the truth's.

    Returns
    -------
    float
        ``0`` for equal gains; a zero ``K_ref`` counts as the smallest positive norm.

    See Also
    --------
    lqr : The gain of a cost.
    estimate_gain : The expert's gain from data.

    Examples
    --------
    >>> import ioc
    >>> f"{ioc.gain_error([[1.0, 2.0]], [[1.0, 2.1]]):.3g}"
    '0.043'
    >>> ioc.gain_error([[1.0, 2.0]], [[1.0, 2.0]])
    0.0
    """
    K_ref = np.asarray(K_ref, float)
    return float(np.linalg.norm(np.asarray(K, float) - K_ref) / max(np.linalg.norm(K_ref), np.finfo(float).tiny))
