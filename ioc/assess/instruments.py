"""A given discrete-time system against the data's instrumental-variable estimate of ``[A B]``.

The one-step least squares of ``x⁺ - x = (A - I) x + B u`` carries an errors-in-variables bias:
the state's noise sits on both sides, with weight ``A ≈ I`` against a parameter ``A - I`` of the
sample scale, so 1 % noise biases ``A - I`` by up to 10 % (docs/design.md §4.5, *system*). The
known probe ``v`` is exogenous: independent of the measurement noise, whatever its colour, level
or tails. Instruments made from it alone are therefore uncorrelated with the equation's error, and
the estimate they give is consistent: its allowance is its own spread, not a bias.

The instruments are the closed loop's noise-free response to the probe, ``x̂⁺ = (A - B K̂) x̂ + B v``
under the given system and the estimated gain (any deterministic function of the probe would
do; this one is nearly collinear with the states where the system is right, so it is strong),
started from the first measured sample (whose noise enters no equation used), and the probe.
The equations are summed over overlapping runs of ``L`` steps, ``x_{s+L} - x_s = (A - I) Σx + B Σu``:
exact at any length in discrete time, with a signal growing as ``L`` against the same noise
(measured on white-probed digital loops at 1 % noise: the estimate's error 0.7-2.2 % of ``[A - I, B]``
at one step, 0.2-0.5 % at 25-50).

The estimate's spread is the delete-a-group jackknife, exact here (the estimate without a group is
a rank-``n + m`` update of the cross-moment). The instruments' strength is not spread evenly over
time: a loop's transient from its initial state (much larger than the probe's response, and under
proportional noise much noisier) sits in the first group of each trajectory, which then carries up to
96 % of the cross-moment in some direction (its *leverage*). The estimate fits such a group's
residual away, so influences taken from the residuals at the estimate (the infinitesimal jackknife)
miss that group's noise: on a transient-dominated digital loop (proportional 1 % noise) the spread was
6x too small and the certificate refused the true system in 13 of 30 noise redraws. Deleting the
group keeps its noise in full (conservative, Efron-Stein); with balanced groups it is the same
as the residuals' influences.

Weak instruments (a probe buried under the noise) are told by the first stage ``R ≈ Z Π``'s strength,
an F per regressor from the same jackknife (:data:`STRONG`): there the estimate's bias and spread are
not those of its linearisation, and the check falls back to the least squares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .jackknife import GROUPS, influence_covariance

_TINY = np.finfo(float).tiny

__all__ = ["SystemInstruments", "system_instruments", "closed_loop_response"]

#: The longest run of steps the equations sum over; a run stays within a quarter of a jackknife
#: group, so that neighbouring groups share few samples (their influences are taken as independent).
MAX_STEPS = 32
#: Below this reciprocal condition of the (column-scaled) instrument cross-moment the instruments
#: do not determine ``[A B]``: the check falls back to the least squares. The cross-moment without any
#: one group is held to the same floor: instruments whose strength is all in one group are weak, as
#: their spread cannot be told from the other groups.
WEAK = 1e-10
#: Below this first-stage strength (``SystemInstruments.strength``, an F) the instruments are weak: the estimate's
#: bias and spread are no longer those of its linearisation, and the check falls back to the least squares. Stock
#: and Yogo's rule of thumb.
STRONG = 10.0


@dataclass(frozen=True)
class SystemInstruments:
    """The instrumental-variable estimate of ``[A' ; B']`` (``A - I``) and what the jackknife needs.

    Attributes
    ----------
    theta : ndarray, shape (n + m, n)
    influences : ndarray, shape (groups, n (n + m))
        Each group's influence on ``theta`` (raveled column by column, as the certificate's system figure).
    strata : ndarray of int
        The trajectory of each group.
    metric : ndarray
        ``kron(I_n, R'R)`` of the summed regressors ``R = [Σx, Σu]``, in the same order.
    figure : ndarray, shape (n (n + m),)
        The given system's ``[A' - I ; B']`` minus ``theta``, in the same order.
    residual, size : float
        ``‖R θ - Y‖`` and ``‖Y‖`` of the summed equations.
    steps : int
        The run length ``L``.
    leverage : float
        The largest share of the cross-moment one group carries (the largest eigenvalue modulus of
        ``M_g M⁻¹``): near 1 where one group holds nearly all of the instruments' strength in some direction.
    strength : float
        The first stage's strength: the smallest over the regressors of ``1 / var((Π⁻¹ δΠ)_jj)``, ``Π`` the
        first stage ``R ≈ Z Π`` and ``δΠ`` its jackknife spread (one regressor: the first-stage F).
    """

    theta: np.ndarray
    influences: np.ndarray
    strata: np.ndarray
    metric: np.ndarray
    figure: np.ndarray
    residual: float
    size: float
    steps: int
    leverage: float
    strength: float


def closed_loop_response(F: np.ndarray, G: np.ndarray, W: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States ``x_{k+1} = F x_k + G w_k`` from ``x_0 = x0`` for inputs ``W`` (k, m): (k, n), vectorised.

    Through the complex Schur form ``F = Q T Q*``: each mode, from the last, is a first-order
    recursion (``scipy.signal.lfilter``) driven by the input and the modes after it.
    """
    from scipy.linalg import schur
    from scipy.signal import lfilter

    T, Q = schur(np.asarray(F, float), output="complex")
    k, n = W.shape[0], F.shape[0]
    C = W[:-1] @ (Q.conj().T @ G).T  # the input of each mode, steps 0 .. k-2
    q0 = Q.conj().T @ x0
    modes = np.empty((k, n), complex)
    for i in range(n - 1, -1, -1):  # a loop over modes, not samples
        drive = C[:, i] + modes[:-1, i + 1:] @ T[i, i + 1:]
        modes[:, i] = lfilter([1.0], [1.0, -T[i, i]], np.concatenate([[q0[i]], drive]))
    return (modes @ Q.T).real


def _groups(rows: list, groups: int) -> list:
    """Contiguous row ranges per trajectory, in proportion to its rows (at least two where it can)."""
    total = max(sum(rows), 1)
    out = []
    for j, r in enumerate(rows):
        g = int(np.clip(round(groups * r / total), min(2, r), r))
        edges = np.linspace(0, r, g + 1).round().astype(int)
        out += [(j, a, b) for a, b in zip(edges[:-1], edges[1:]) if b > a]
    return out


def _deleted_influences(A, C, X, strata):
    """``(G_h - 1)/G_h (X - X_(-g))`` per group ``g`` of the estimate ``X = (Σ A_g)⁻¹ Σ C_g`` (``A``, ``C``: per group).

    The delete-a-group jackknife, exact for a linear estimator: ``X - X_(-g) = (A - A_g)⁻¹ (A_g X - C_g)``.
    The factor makes :func:`~ioc.assess.jackknife.influence_covariance`'s ``G_h/(G_h - 1)`` the jackknife's
    ``(G_h - 1)/G_h``. Not ``A⁻¹ (A_g X - C_g)`` (the infinitesimal jackknife): a group of high leverage has its
    residual fitted away, and its noise would be missed (module notes).
    """
    per = np.bincount(strata)[strata]
    return np.linalg.solve(A.sum(axis=0) - A, A @ X - C) * ((per - 1) / np.maximum(per, 1))[:, None, None]


def system_instruments(dataset, system, K, groups: int = GROUPS, strong: float | None = None) \
        -> SystemInstruments | None:
    """The given discrete-time ``system``'s instrumental-variable check data, or None where it does not apply.

    ``dataset`` (in memory, discrete time) must carry a probe on at least one trajectory; ``K`` is the
    expert's estimated gain (m, n). None without a probe, where the closed loop ``A - B K`` under the
    given system is not stable (its response to the probe would grow without bound), or where the
    instruments do not determine ``[A B]``: the cross-moment (or the cross-moment without any one group)
    is singular, or the first stage's strength is below ``strong`` (default :data:`STRONG`; 0 keeps weak
    instruments, whose strength is then in ``SystemInstruments.strength``).
    """
    trajs = getattr(dataset, "trajectories", None)
    if trajs is None or system is None or system.dt is None or not any(tr.is_exploratory for tr in trajs):
        return None
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    n, m = B.shape
    F = A - B @ np.asarray(K, float)
    if not np.all(np.isfinite(F)) or np.max(np.abs(np.linalg.eigvals(F))) >= 1.0:
        return None
    counts = [tr.k for tr in trajs]
    nominal = _groups([max(k - 2, 0) for k in counts], groups)
    shortest = min((b - a for _, a, b in nominal), default=0)
    L = int(np.clip(shortest // 4, 1, MAX_STEPS))
    p = n + m
    rows = [max(k - 1 - L, 0) for k in counts]
    parts = _groups(rows, groups)
    # per group, the moments of its summed rows [Z, R, Y] (one group's rows at a time: memory stays that of
    # the samples)
    ZR, ZY, ZZ = np.zeros((len(parts), p, p)), np.zeros((len(parts), p, n)), np.zeros((len(parts), p, p))
    RR, RY, YY = np.zeros((p, p)), np.zeros((p, n)), 0.0
    responses = {}
    for g, (j, a, b) in enumerate(parts):
        tr = trajs[j]
        X, U = np.asarray(tr.X, float), np.asarray(tr.U, float)
        V = np.zeros_like(U) if tr.V is None else np.asarray(tr.V, float)
        if j not in responses:
            responses = {j: closed_loop_response(F, B, V, X[0])}
        Xh = responses[j]
        # the runs j = s+1 .. s+L for starts s in [a, b): sample 0's noise (in the instruments' free response)
        # enters no equation
        lo, hi = a + 1, b + L
        Zc = np.cumsum(np.vstack([np.zeros((1, p)), np.hstack([Xh[lo:hi], V[lo:hi]])]), axis=0)
        Rc = np.cumsum(np.vstack([np.zeros((1, p)), np.hstack([X[lo:hi], U[lo:hi]])]), axis=0)
        Z, R = Zc[L:] - Zc[:-L], Rc[L:] - Rc[:-L]
        Y = X[a + 1 + L:b + 1 + L] - X[a + 1:b + 1]
        ZR[g], ZY[g], ZZ[g] = Z.T @ R, Z.T @ Y, Z.T @ Z
        RR += R.T @ R
        RY += R.T @ Y
        YY += float(np.sum(Y * Y))
    if not parts:
        return None
    M, Q = ZR.sum(axis=0), ZZ.sum(axis=0)
    # the cross-moments' conditioning with each column at unit size (the states' and inputs' units apart), with
    # and without each group in turn (the delete-a-group estimates below need each)
    d = np.sqrt(np.abs(np.diag(M)))
    d = np.where(d > 0, d, 1.0)
    q = np.sqrt(np.where(np.diag(Q) > 0, np.diag(Q), 1.0))
    sv = np.linalg.svd(np.concatenate([(np.concatenate([M[None], M - ZR]) / np.outer(d, d)),
                                       np.concatenate([Q[None], Q - ZZ]) / np.outer(q, q)]), compute_uv=False)
    if not sv.size or not np.all(np.isfinite(sv)) or np.any(sv[:, -1] <= WEAK * sv[:, 0]):
        return None
    strata = np.array([j for j, _, _ in parts])
    # the first stage R ≈ Z Π: each regressor's strength given the others, 1 / var((Π⁻¹ δΠ)_jj) -- the relative
    # error of the part of its fitted value that the other regressors' do not explain (one regressor: the
    # first-stage F, π² / var π)
    Pi = np.linalg.solve(Q, M)
    rel = np.linalg.solve(Pi, _deleted_influences(ZZ, ZR, Pi, strata))
    cov, _ = influence_covariance(np.diagonal(rel, axis1=1, axis2=2), strata)
    strength = float(1.0 / max(np.max(np.diag(cov)), _TINY))
    if strength < (STRONG if strong is None else strong):
        return None
    theta = np.linalg.solve(M, ZY.sum(axis=0))
    influences = _deleted_influences(ZR, ZY, theta, strata).transpose(0, 2, 1).reshape(len(parts), -1)
    leverage = float(np.max(np.abs(np.linalg.eigvals(ZR @ np.linalg.inv(M)))))
    residual = float(np.sqrt(max(np.sum(theta * (RR @ theta)) - 2 * np.sum(theta * RY) + YY, 0.0)))
    given = np.vstack([(A - np.eye(n)).T, B.T])
    return SystemInstruments(theta, influences, strata, np.kron(np.eye(n), RR), (given - theta).ravel(order="F"),
                             residual, max(float(np.sqrt(YY)), _TINY), L, leverage, strength)
