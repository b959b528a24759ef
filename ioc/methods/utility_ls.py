"""Baseline: utility regression (DESIGN §3.5).

With utility measured on exploratory samples, ``ξ = <xx', S> + <uu', R>`` alone is a linear
regression on ``(vech(xx'), vech(uu'))`` (with off-diagonal features doubled) that identifies
``S`` and ``R``. On pure expert samples ``u = -K x``, so ``vech(uu')`` is a linear function of
``vech(xx')``: the regressor has rank at most ``n(n+1)/2`` and ``m(m+1)/2`` directions are
left open — the method refuses such data with :class:`NotIdentifiableError`.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import NotIdentifiableError
from ..gain import estimate_gain
from ..identifiability import DATA_RTOL, utility_rank
from ..linalg import eig_floor, unvech, vech_size
from ..lqr import lqr
from ..model import LinearSystem
from ..moments import utility_rows
from ..normalize import normalized
from ..result import IOCResult

__all__ = ["fit_utility_ls", "cli_kwargs"]


@normalized
def fit_utility_ls(dataset, system=None, *, callback=None, rtol: float = DATA_RTOL, gain_estimator: str = "ls"
                   ) -> IOCResult:
    """Least-squares regression of the measured utility on the quadratic features.

    Parameters
    ----------
    dataset : Dataset
        Needs utility samples on at least one exploratory trajectory.
    system : optional
        When known (here or ``dataset.system``), ``K`` and ``P`` come from ``lqr`` on the
        recovered cost; otherwise ``K`` is the estimated expert gain and ``P`` is None.
    callback : callable, optional
    rtol : float
        Relative singular-value threshold for the regressor's rank.
    gain_estimator : {"ls", "tls"}
        For ``K`` when no system is known.

    Returns
    -------
    IOCResult

    Raises
    ------
    NotIdentifiableError
        No utility measured, utility only on pure expert samples, or a rank-deficient regressor.
    """
    t0 = time.perf_counter()
    system = LinearSystem.coerce(system)
    if system is None:
        system = dataset.system
    n, m = dataset.n, dataset.m
    pn, pm = vech_size(n), vech_size(m)
    needed = pn + pm
    rows = utility_rows(dataset)
    if rows.count == 0:
        raise NotIdentifiableError("utility-ls: not identifiable: no utility ξ is measured in the data "
                                   f"(the regression has {needed} unknowns and no equations)", dimension=needed)
    Ru = rows.reduced()  # one QR of [Fx, Fu, -ξ], for the rank and the solve
    report = utility_rank(rows, rtol=rtol, reduced=Ru)
    if not rows.exploratory.any():
        rank = min(report.rank, pn)
        raise NotIdentifiableError(
            f"utility-ls: not identifiable: all {rows.count} utility samples come from pure expert trajectories "
            f"(u = -K x), so the regressor (vech xx', vech uu') has rank {rank} of the {needed} needed and leaves a "
            f"{needed - rank}-dimensional family of costs open"
            + (f" (numerical rank {report.rank} comes from measurement noise)" if report.rank > rank else "")
            + "; measure the utility on exploratory (probed) samples", dimension=needed - rank)
    if report.rank < needed:
        raise NotIdentifiableError(
            f"utility-ls: not identifiable: the utility regressor has rank {report.rank} of the {needed} needed "
            f"({needed - report.rank}-dimensional family open); measure the utility on more varied samples",
            dimension=needed - report.rank)
    if callback:
        callback(0, 1, "least squares")
    F = Ru[:, :-1]
    scale = np.linalg.norm(F, axis=0)
    scale[scale == 0] = 1.0
    theta, *_ = np.linalg.lstsq(F / scale, -Ru[:, -1], rcond=None)
    theta = theta / scale
    S, R = unvech(theta[:pn], n), unvech(theta[pn:], m)
    warnings = []
    S, clipped_S = eig_floor(S, 0.0)
    R_floor = 1e-8 * max(np.abs(np.linalg.eigvalsh(R)).max(), 1e-300)
    R, clipped_R = eig_floor(R, R_floor)
    if clipped_S or clipped_R:
        warnings.append("the regression's estimate was not a valid cost (noisy utility); projected "
                        + " and ".join(x for x, c in (("S onto S ⪰ 0", clipped_S), ("R onto R ≻ 0", clipped_R)) if c))
    resid = float(np.linalg.norm(Ru @ np.concatenate([theta, [1.0]])) / max(np.linalg.norm(rows.xi), 1e-300))
    diagnostics = {"rank": report.rank, "needed": needed, "condition": report.condition,
                   "utility_samples": rows.count, "exploratory_samples": int(rows.exploratory.sum()),
                   "relative_residual": resid}
    if system is not None:
        K, P = lqr(system, S, R)
        diagnostics["K_source"] = "lqr on the recovered cost (system known)"
    else:
        K, P = estimate_gain(dataset, gain_estimator), None
        diagnostics["K_source"] = "estimated expert gain K̂ (no system)"
    if callback:
        callback(1, 1, "done")
    return IOCResult("utility-ls", S, R, P, K, converged=True, iterations=None, seconds=time.perf_counter() - t0,
                     warnings=warnings, diagnostics=diagnostics)


def cli_kwargs(args) -> dict:
    """``fit_utility_ls`` keyword arguments from parsed ``ioc fit`` arguments."""
    kw = {}
    if getattr(args, "gain_estimator", None) is not None:
        kw["gain_estimator"] = args.gain_estimator
    return kw
