"""Baseline: utility regression (docs/design.md §3.5).

With utility measured on exploratory samples, ``ξ = <xx', S> + <uu', R>`` alone is a linear
regression on ``(vech(xx'), vech(uu'))`` (with off-diagonal features doubled) that identifies
``S`` and ``R``. On pure expert samples ``u = -K x``, so ``vech(uu')`` is a linear function of
``vech(xx')``: the regressor has rank at most ``n(n+1)/2`` and ``m(m+1)/2`` directions are
left open — the method refuses such data with :class:`NotIdentifiableError`.

``cross=True``: the cost ``x'Sx + 2x'Nu + u'Ru``, with ``2 vec(xu')`` among the regressors
(``nm`` more unknowns; on expert samples they too are functions of ``vech(xx')``).
"""

from __future__ import annotations

import numpy as np

from ..core.linalg import eig_floor, unvech, vech, vech_size
from ..core.riccati import lqr
from ..equations.identifiability import DATA_RTOL, utility_rank
from ..equations.influence import BLOCK_LEVERAGE, Influence, gain_influence, least_squares_influence
from ..errors import NotIdentifiableError
from ..result import IOCResult
from ..statistics.noise import KAPPA
from . import options as opt
from .cone import PSD_RTOL, cones_ok, invalid_cost_note
from .problem import Method

__all__ = ["METHOD"]


def _solve(problem) -> IOCResult:
    """Least-squares regression of the measured utility on the quadratic features.

    Needs utility samples on at least one exploratory trajectory. When the system is known,
    ``K`` and ``P`` come from ``lqr`` on the recovered cost; otherwise ``K`` is the estimated
    expert gain and ``P`` is None. Raises :class:`NotIdentifiableError` with no utility, utility
    only on pure expert samples, or a rank-deficient regressor.
    """
    dataset, system = problem.dataset, problem.system
    rtol = DATA_RTOL
    n, m = dataset.n, dataset.m
    pn, pm = vech_size(n), vech_size(m)
    cross = bool(problem.options.get("cross"))
    needed = pn + pm + (n * m if cross else 0)
    st = problem.statistics()
    q = st.utility_count
    if q == 0:
        # every direction is open, the scale among them: the family's dimension up to scale is one less
        raise NotIdentifiableError("utility-ls: not identifiable: no utility ξ is measured in the data "
                                   f"(the regression has {needed} unknowns and no equations)", dimension=needed - 1)
    Ru = problem.reduced_cross_utility() if cross else problem.reduced_utility()  # one QR of [Fx, Fu, -ξ]
    noise = st.utility_noise
    if cross:  # the cross features' noise is not tracked: theirs counts as none (the others' still bounds the rank)
        noise = np.hstack([noise[:, :-1], np.zeros((noise.shape[0], n * m)), noise[:, -1:]])
    report = utility_rank(Ru, needed, rtol=rtol, noise=None if problem.keep_weak else noise)
    if st.exploratory_utility == 0:
        rank = min(report.rank, pn)
        raise NotIdentifiableError(
            f"utility-ls: not identifiable: all {q} utility samples come from pure expert trajectories "
            f"(u = -K x), so the regressor (vech xx', vech uu') has rank {rank} of the {needed} needed and leaves a "
            f"{needed - rank}-dimensional family of costs open"
            + (f" (numerical rank {report.rank} comes from measurement noise)" if report.rank > rank else "")
            + "; measure the utility on exploratory (probed) samples", dimension=needed - rank)
    if report.rank < needed:
        raise NotIdentifiableError(
            f"utility-ls: not identifiable: the utility regressor has rank {report.rank} of the {needed} needed "
            f"({needed - report.rank}-dimensional family open); measure the utility on more varied samples",
            dimension=needed - report.rank)
    problem.progress(0, 1, "least squares")
    F = Ru[:, :-1]
    scale = np.linalg.norm(F, axis=0)
    scale[scale == 0] = 1.0
    theta, *_ = np.linalg.lstsq(F / scale, -Ru[:, -1], rcond=None)
    theta = theta / scale
    S, R = unvech(theta[:pn], n), unvech(theta[pn:pn + pm], m)
    N = theta[pn + pm:].reshape(n, m).copy() if cross else None
    warnings = []
    # eigenvalues below zero by no more than rounding and the utility's noise explain are zero (a
    # singular S); only a larger violation means the data say something no cost can. Rounding is
    # floored where the convex methods floor it (PSD_RTOL): a least squares of condition c loses
    # more than c·eps in its small eigenvalues.
    size = max(np.abs(np.linalg.eigvalsh(S)).max(), np.abs(np.linalg.eigvalsh(R)).max(), 1e-300)
    allowed = max(PSD_RTOL, KAPPA * problem.relative_noise()["utility"]
                  + 1e2 * np.finfo(float).eps * report.condition) * size
    low_S, low_R = np.linalg.eigvalsh(S).min(), np.linalg.eigvalsh(R).min()
    eig = cones_ok(None, S, R)[4]
    S, _ = eig_floor(S, 0.0)
    R_floor = 1e-8 * max(np.abs(np.linalg.eigvalsh(R)).max(), 1e-300)
    R, _ = eig_floor(R, R_floor)
    clipped_S, clipped_R = low_S < -allowed, low_R < R_floor - allowed
    if cross:  # the whole block [[S, N], [N', R]] ⪰ 0: N shrunk onto it where the regression leaves it
        N, shrunk = _block_feasible(S, R, N, allowed)
        if shrunk:
            warnings.append("the regression's cross weight N made [[S, N], [N', R]] indefinite, by more than the "
                            "utility's noise and rounding explain; shrank N onto the cone")
    if clipped_S or clipped_R:  # beyond what the utility's noise explains: not noise, a utility no valid cost has
        warnings.append(invalid_cost_note("the regression's estimate", eig)
                        + ", by more than the utility's noise and rounding explain; projected "
                        + " and ".join(x for x, c in (("S onto S ⪰ 0", clipped_S), ("R onto R ≻ 0", clipped_R)) if c))
    resid = float(np.linalg.norm(Ru @ np.concatenate([theta, [1.0]])) / max(np.linalg.norm(Ru[:, -1]), 1e-300))
    if N is not None:
        theta = np.concatenate([vech(S), vech(R), N.ravel()])
    diagnostics = {"rank": report.rank, "needed": needed, "condition": report.condition,
                   "utility_samples": q, "exploratory_samples": st.exploratory_utility,
                   "relative_residual": resid}
    if system is not None and problem.answer_only:  # a certificate's refit reads S and R alone
        K, P = None, None
    elif system is not None:
        K, P = lqr(system, S, R, N=N)
        diagnostics["K_source"] = "lqr on the recovered cost (system known)"
    else:
        K, P = problem.gain(), None
        diagnostics["K_source"] = "estimated expert gain K̂ (no system)"
    problem.progress(1, 1, "done")
    return IOCResult("utility-ls", S, R, P, K, converged=True, iterations=None, warnings=warnings,
                     diagnostics=diagnostics, N=N)


def _block_feasible(S, R, N, allowed):
    """``(N', shrunk)``: ``N`` scaled by the largest ``c ≤ 1`` with ``[[S, cN], [cN', R]] ⪰ 0`` (to ``allowed``).

    The block is PSD iff ``S - c² N R⁻¹ N' ⪰ 0``: ``c² ≤ 1 / λmax(S^+ N R⁻¹ N')`` on the range of S.
    """
    W = np.block([[S, N], [N.T, R]])
    if np.linalg.eigvalsh((W + W.T) / 2).min() >= -allowed:
        return N, False
    T = N @ np.linalg.solve(R, N.T)
    lam = np.linalg.eigvals(np.linalg.pinv(S) @ T).real.max()
    c = min(1.0, 1.0 / np.sqrt(lam)) if lam > 0 else 0.0
    return c * N, True


def _influence(problem, result, leverage: float = BLOCK_LEVERAGE):
    """Per-block influence of the utility regression (docs/design.md §8).

    ``θ̂ = argmin ||F θ + (-ξ)||`` over the blocks' factors of ``[Fx, Fu, -ξ]``: the influence of
    block ``b`` is ``(F'F)⁻¹ F_b' r_b``, with ``r_b`` corrected for the block's leverage (CR3,
    :data:`~ioc.equations.influence.BLOCK_LEVERAGE`: under noise proportional to the signal, or
    errors in the variables, a block's error grows with its excitation; ``leverage`` is the power
    of ``(I - H_bb)^-1``, CR2 for the stated precision). Noise in the states and
    inputs (inside ``F``) and in ``ξ`` both reach the residual ``r_b``, so the sandwich covers the
    errors in the variables; the
    estimate does not use ``K̂`` (no gain term). The projection onto the cones is not linearised
    (it is inactive on identifiable data).
    """

    if result.N is not None:
        raise NotIdentifiableError("utility-ls: the linearized influence of a fit with a cross term is not "
                                   "implemented; use uncertainty='bootstrap'")
    st = problem.statistics()
    Ru = problem.reduced_utility()
    theta = np.concatenate([vech(result.S), vech(result.R)])
    blocks = [(Rb[:, :-1], -Rb[:, -1]) for Rb in st.utility.blocks]
    IF = least_squares_influence(Ru[:, :-1], theta, blocks, leverage=leverage)
    K_if = None  # with a system K is the Riccati solution at (S, R): ioc.uncertainty differentiates it
    if problem.system is None:  # the result's K is K̂ (a given gain has no sampling error)
        K_if = (gain_influence(st, result.K, leverage=leverage) if problem.options.get("gain") is None
                else np.zeros((st.blocks, result.K.size)))
    kind = "CR3, the block jackknife" if leverage == 1 else f"leverage power {leverage:g}"
    return Influence(IF, np.zeros((st.blocks, 0)), f"cluster sandwich ({kind}) of the utility regression over blocks",
                     parameters=0, K=K_if)


METHOD = Method("utility-ls", "baseline: regress the measured utility on (xx', uu')", model_based=False,
                needs_probe=False, options=(opt.GAIN_ESTIMATOR, opt.GAIN, opt.CROSS), solve=_solve, discrete=True,
                influence=_influence)
