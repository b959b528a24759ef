"""Forward oracle: python-control's LQR with our naming (and in python-control's, when called so).

python-control's ``lqr(A, B, Q, R)`` and ``dlqr(A, B, Q, R)`` return ``(K, S, E)`` where ``S``
is the Riccati solution. Here the state weight is ``S`` (as in the paper) and the Riccati
solution is ``P``: ``lqr(system, S, R)`` returns ``(K, P)``. Called as python-control's
``lqr(A, B, Q, R)`` or ``lqr(sys, Q, R)`` with a ``control.StateSpace``, :func:`lqr` answers as it
does, ``(K, S, E)``. Weights are symmetrised first: python-control's own symmetry check is
absolute and rejects matrices that are symmetric up to rounding when their entries are large.

Without slycot, python-control solves both equations with SciPy's ``solve_continuous_are`` /
``solve_discrete_are`` and forms the gain with one ``numpy.linalg.solve``; :func:`lqr` makes
exactly those calls (the same numbers to the last bit: ``tests/model_test.py`` compares them with
``control.lqr`` / ``control.dlqr``), because importing python-control (scipy.signal, matplotlib)
would dominate a command line fit's start-up (docs/design.md §6.1).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, overload

import numpy as np

from ..errors import SolverError
from .linalg import sym

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from .hints import SystemLike

__all__ = ["lqr", "gain_error", "stable_gain"]


@overload
def lqr(system: SystemLike, S: ArrayLike, R: ArrayLike, /, *,
        N: ArrayLike | None = None) -> tuple[np.ndarray, np.ndarray]: ...
@overload
def lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, N: ArrayLike = ...,
        /) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
@overload
def lqr(sys: Any, Q: ArrayLike, R: ArrayLike, N: ArrayLike = ..., /) -> tuple[np.ndarray, ...]: ...
def lqr(*args: Any, N: ArrayLike | None = None) -> tuple[np.ndarray, ...]:
    """Optimal gain and Riccati solution for a quadratic cost, in ioc's or python-control's calling convention.

    The forward oracle of every method: the recovered cost is judged by the gain it implies.

    - ``K, P = lqr(system, S, R)`` (ioc's): ``system`` a :class:`~ioc.data.model.LinearSystem`,
      ``(A, B)`` or ``(A, B, dt)``; ``S`` the state weight, ``P`` the Riccati solution;
      ``lqr(system, S, R, N=N)`` with a cross weight.
    - ``K, S, E = lqr(A, B, Q, R[, N])`` or ``lqr(sys, Q, R[, N])`` with ``sys`` a
      ``control.StateSpace`` (python-control's): ``Q`` the state weight, ``S`` the Riccati
      solution, ``E`` the closed-loop eigenvalues, ``N`` an optional cross weight
      (``x'Qx + 2x'Nu + u'Ru``) — the same numbers as ``control.lqr``.

    A discrete-time system (``dt`` set, or a StateSpace with ``dt > 0``) is solved as
    python-control's ``dlqr`` (the DARE), a continuous-time one as ``lqr`` (the CARE).

    Parameters
    ----------
    system : LinearSystem, (A, B), (A, B, dt) or control.StateSpace
        Or ``A, B`` as two arguments (python-control's form).
    S : array_like, shape (n, n)
        State weight (python-control's ``Q``), symmetric positive semidefinite.
    R : array_like, shape (m, m)
        Input weight, symmetric positive definite; a scalar for ``m = 1``.
    N : array_like, shape (n, m), optional
        Cross weight of ``x'Sx + 2x'Nu + u'Ru``: the fifth positional argument in python-control's
        form, the keyword ``N=`` in ioc's. Then ``K = R⁻¹(B'P + N')`` (continuous) or
        ``K = (R + B'PB)⁻¹(B'PA + N')`` (discrete).

    Returns
    -------
    K : ndarray, shape (m, n)
        Optimal gain of ``u = -K x``.
    P : ndarray, shape (n, n)
        Stabilising solution of ``A'P + PA - P B R⁻¹ B'P + S = 0`` (continuous) or
        ``A'PA - P - A'PB (R + B'PB)⁻¹ B'PA + S = 0`` (discrete); python-control's ``S``.
    E : ndarray, shape (n,)
        Closed-loop eigenvalues (python-control's form only).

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

    python-control's convention, with its names and its three results:

    >>> import control
    >>> K, S, E = ioc.lqr(A, B, np.eye(2), 1.0)
    >>> K2, S2, E2 = control.lqr(A, B, np.eye(2), 1.0)
    >>> bool(np.allclose(K, K2) and np.allclose(S, S2) and np.allclose(np.sort_complex(E), np.sort_complex(E2)))
    True
    >>> K, S, E = ioc.lqr(control.ss(A, B, np.eye(2), 0), np.eye(2), 1.0)
    """
    import scipy.linalg as sl

    pycontrol = len(args) in (4, 5) or (len(args) in (3, 4) and _is_statespace(args[0]))
    if N is not None and pycontrol:
        raise TypeError("lqr: pass the cross weight N positionally in python-control's form")
    if pycontrol and _is_statespace(args[0]):
        system, S, R, *rest = args
        A, B = system.A, system.B
        dt = getattr(system, "dt", 0)
        if dt is True:
            raise SolverError("the StateSpace is discrete-time with an unspecified sampling period (dt=True)",
                              status="lqr-failed")
        dt = dt or None
    elif pycontrol:
        A, B, S, R, *rest = args
        dt = None
    elif len(args) == 3:
        system, S, R = args
        rest = [] if N is None else [N]
        A, B, dt = _system_parts(system)
    else:
        raise TypeError(f"lqr takes (system, S, R), (A, B, Q, R[, N]) or (StateSpace, Q, R[, N]); got {len(args)} "
                        "arguments")
    S = sym(np.atleast_2d(np.asarray(S, dtype=float)))
    R = sym(np.atleast_2d(np.asarray(R, dtype=float)))
    try:
        A, B = np.array(A, float, ndmin=2), np.array(B, float, ndmin=2)
        N = np.zeros((S.shape[0], R.shape[1])) if not rest else np.array(rest[0], float, ndmin=2)
        if dt is None:  # python-control's care(), method="scipy"
            P = sl.solve_continuous_are(A, B, S, R, s=N if rest else None)
            K = np.linalg.solve(R, B.T @ P + N.T)
        else:  # python-control's dare() with its cross weight N (zero unless given)
            P = sl.solve_discrete_are(A, B, S, R, e=None, s=N)
            K = np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A + N.T)
    except Exception as exc:  # SciPy raises ValueError / LinAlgError (no stabilising solution, bad shapes)
        kind = "LQR" if dt is None else "discrete LQR"
        raise SolverError(f"{kind} re-solve failed: {exc}", status="lqr-failed") from None
    K, P = np.asarray(K), sym(np.asarray(P))
    if pycontrol:
        return K, P, np.linalg.eigvals(A - B @ K)
    return K, P


#: Relative CARE residual beyond which :func:`stable_gain` hands the problem to :func:`lqr`'s solver.
SCHUR_RESIDUAL = 1e-10


def _system_parts(system) -> tuple:
    """``(A, B, dt)`` of a system or an ``(A, B[, dt])`` tuple (``dt`` None in continuous time, 0 too)."""
    if hasattr(system, "A"):
        return system.A, system.B, getattr(system, "dt", None) or None
    return system[0], system[1], (system[2] if len(system) == 3 else None) or None


def stable_gain(system, S, R) -> np.ndarray:
    """``K`` of :func:`lqr` (``lqr(system, S, R)[0]``) from the Hamiltonian's ordered Schur form directly.

    SciPy's ``solve_continuous_are`` checks and balances its arguments and solves a generalised
    eigenproblem: about a millisecond at n = 3, where this one Schur decomposition takes a tenth of
    that. The certificate asks for about twenty such gains of nearby costs (issue 32). The answer is
    :func:`lqr`'s to rounding; discrete-time systems, an indefinite stable subspace and a residual
    above :data:`SCHUR_RESIDUAL` (relative) go to :func:`lqr` itself, whose errors it raises.

    Examples
    --------
    >>> import numpy as np
    >>> import ioc
    >>> from ioc.core.riccati import stable_gain
    >>> A, B = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    >>> bool(np.allclose(stable_gain((A, B), np.eye(2), 1.0), ioc.lqr((A, B), np.eye(2), 1.0)[0]))
    True
    """
    import scipy.linalg as sl

    A, B, dt = _system_parts(system)
    if dt is not None:
        return lqr(system, S, R)[0]
    S = sym(np.atleast_2d(np.asarray(S, dtype=float)))
    R = sym(np.atleast_2d(np.asarray(R, dtype=float)))
    A, B = np.asarray(A, float), np.asarray(B, float)
    n = A.shape[0]
    try:
        G = B @ np.linalg.solve(R, B.T)
        _, U, stable = sl.schur(np.block([[A, -G], [-S, -A.T]]), sort="lhp")
        if stable == n:
            P = sym(np.linalg.solve(U[:n, :n].T, U[n:, :n].T).T)  # U21 U11⁻¹
            K = np.linalg.solve(R, B.T @ P)
            residual = np.abs(A.T @ P + P @ A - P @ G @ P + S).max()
            size = max(np.abs(A.T @ P).max(), np.abs(S).max(), np.finfo(float).tiny)
            if np.all(np.isfinite(K)) and residual <= SCHUR_RESIDUAL * size:
                return K
    except (np.linalg.LinAlgError, ValueError):
        pass
    return lqr(system, S, R)[0]


def _is_statespace(obj) -> bool:
    """A python-control StateSpace (``A``, ``B`` and ``dt``), not one of ours."""
    return (hasattr(obj, "A") and hasattr(obj, "B") and hasattr(obj, "C") and not isinstance(obj, np.ndarray))


def gain_error(K: ArrayLike, K_ref: ArrayLike) -> float:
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
