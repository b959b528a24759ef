"""How sure a fit is: elementwise standard errors and intervals for S and R (docs/design.md §7, §8).

Two estimates, both built on the block statistics (:mod:`ioc.statistics`), so that neither
touches the samples again:

``"bootstrap"`` (every method)
    A stratified block bootstrap: each resample draws, within every trajectory, as many blocks
    as it has, with replacement, and the method is fitted again on the resampled statistics
    (the QR reduction of the drawn blocks' factors). Blocks are runs of whole windows, so the
    dependence between neighbouring samples stays inside a block. Whole trajectories are not
    resampled, even when there are several: a resample without the exploratory trajectory, or
    without the expert one, is a different experiment (often not identifiable at all). Methods
    that need the raw samples (the trajectory fit) are bootstrapped through a reference convex
    method on the same data: the resample's change of the reference's answer is added to the
    method's own answer (a delta bootstrap; the result says so).
``"linearized"`` (where a method provides its influence functions)
    The cluster sandwich over blocks, ``Cov = Σ_b IF_b IF_b'`` (:mod:`ioc.influence`): noise in
    the regressors and in the right-hand side, and through the estimated gain ``K̂``.

``"auto"`` is the linearized estimate where the method has one (oneshot), the bootstrap otherwise.
Both were measured with comparisons/calibration.py: nominal 95 % intervals covered 91-93 % with
the sandwich (after the CR1 small-sample correction, at about 0.1× a fit) and 95-97 % with the
bootstrap (at 20-40× a fit).
Intervals are ``estimate ± z·std`` with ``z`` the normal quantile of the level. All of it runs
in the problem's scaled units and is mapped back with the result (:func:`to_user_units`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .errors import InputError, IOCError
from .linalg import unvech, vech_size

__all__ = ["estimate_uncertainty", "UNCERTAINTY_METHODS", "DEFAULT_SAMPLES"]

UNCERTAINTY_METHODS = ("auto", "bootstrap", "linearized")
DEFAULT_SAMPLES = 200


def check_request(uncertainty, level, samples, spec=None) -> None:
    """Argument checks (before any work)."""
    if uncertainty not in UNCERTAINTY_METHODS:
        raise InputError(f"uncertainty must be one of {UNCERTAINTY_METHODS} or None, got {uncertainty!r}")
    if uncertainty == "linearized" and spec is not None and spec.influence is None:
        raise InputError(f"method {spec.name!r} has no linearized uncertainty; use uncertainty='bootstrap'")
    if not (isinstance(level, (int, float)) and 0 < float(level) < 1):
        raise InputError(f"level must be a number strictly between 0 and 1, got {level!r}")
    if not (isinstance(samples, (int, np.integer)) and samples >= 10):
        raise InputError(f"bootstrap samples must be an integer of at least 10, got {samples!r}")


def _resample(stats, rng):
    """Statistics of one stratified block resample (blocks drawn within each trajectory)."""
    from .statistics import BlockFactors

    index = []
    for j in np.unique(stats.block_trajectory):
        mine = np.flatnonzero(stats.block_trajectory == j)
        index.extend(rng.choice(mine, size=mine.size, replace=True))
    index = np.asarray(index)

    def draw(f):
        return BlockFactors(f.blocks, f.combined(index), f.rows)

    return replace(stats, windows=draw(stats.windows), utility=draw(stats.utility), gain=draw(stats.gain),
                   samples=int(stats.samples))


def _bootstrap(problem, result, spec, samples, seed, callback):
    from .certificate import _reference

    stats = problem.statistics()
    S, R = result.S, result.R
    ref, opts = _reference(problem, spec, S, R)
    if ref is None:
        raise InputError(f"{spec.name}: no method works from these data's statistics alone, so they cannot be "
                         "bootstrapped")
    base = None
    if ref is not spec:
        base = problem.with_statistics(stats).solve_with(ref, opts)
    rng = np.random.default_rng(seed)
    draws_S, draws_R, failed = [], [], 0
    for i in range(samples):
        st = _resample(stats, rng)
        try:
            r = problem.with_statistics(st).solve_with(ref, opts)
        except (IOCError, np.linalg.LinAlgError, ValueError):
            failed += 1
            continue
        Sb, Rb = r.S, r.R
        if base is not None:
            Sb, Rb = S + (Sb - base.S), R + (Rb - base.R)
        draws_S.append(Sb)
        draws_R.append(Rb)
        if callback is not None:
            callback(i + 1, samples, "bootstrap")
    if len(draws_S) < max(10, samples // 2):
        raise IOCError(f"{spec.name}: the bootstrap failed on {failed} of {samples} resamples: the data are too "
                       "short or too weakly excited to resample (record longer trajectories)")
    note = "stratified block bootstrap" + ("" if base is None else f" through the reference method {ref.name!r}")
    return np.std(draws_S, axis=0, ddof=1), np.std(draws_R, axis=0, ddof=1), len(draws_S), failed, note


def _linearized(problem, result, spec):
    inf = spec.influence(problem, result)
    cov = inf.cost_covariance()
    n, m = problem.n, problem.m
    pn = vech_size(n)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return unvech(sd[:pn], n), unvech(sd[pn:], m), inf.blocks, 0, inf.note


def estimate_uncertainty(problem, result, spec, method="auto", level=0.95, samples=DEFAULT_SAMPLES, seed=0,
                         callback=None) -> dict:
    """The ``uncertainty`` entry of a result, in the problem's (scaled) units.

    Returns a dict with ``method``, ``level``, ``samples``, ``S_std``, ``R_std`` and a ``note``
    (the intervals are added by :func:`to_user_units` after the mapping back).
    """
    if problem.dataset is None:
        raise InputError("uncertainty needs data: a fit from a given gain alone has no sampling error to estimate")
    # auto: the sandwich where the method has one (oneshot, unnormalised: coverage 0.91-0.93 with the
    # CR1 correction, at 0.1x a fit), else the bootstrap (0.95-0.97, at 20-40x a fit); both measured
    # with comparisons/calibration.py
    chosen = method
    if method == "auto":
        chosen = "linearized" if spec.influence is not None and _linearizable(problem) else "bootstrap"
    if chosen == "linearized":
        if spec.influence is None:
            raise InputError(f"method {spec.name!r} has no linearized uncertainty; use uncertainty='bootstrap'")
        S_std, R_std, count, failed, note = _linearized(problem, result, spec)
    else:
        S_std, R_std, count, failed, note = _bootstrap(problem, result, spec, samples, seed, callback)
    return {"method": chosen, "level": float(level), "samples": int(count), "S_std": S_std, "R_std": R_std,
            "failed": int(failed), "note": note}


def _linearizable(problem) -> bool:
    """The sandwich is of the unconstrained least squares: no normalisation member, no fixed R."""
    return problem.options.get("normalize") is None and problem.options.get("R_fixed") is None


def to_user_units(unc: dict, result, scaling) -> dict:
    """Map the standard errors back with the result and add the intervals ``estimate ± z·std``."""
    from scipy.stats import norm

    S_std, R_std = unc["S_std"], unc["R_std"]
    if scaling is not None and not scaling.is_identity:
        # the maps are elementwise products with positive factors: a standard error maps like its matrix
        S_std = np.abs(scaling.state_weight(S_std, inverse=True))
        R_std = np.abs(scaling.input_weight(R_std, inverse=True))
    z = float(norm.ppf(0.5 + unc["level"] / 2))
    out = {"method": unc["method"], "level": unc["level"], "samples": unc["samples"], "S_std": S_std,
           "R_std": R_std, "S_lower": result.S - z * S_std, "S_upper": result.S + z * S_std,
           "R_lower": result.R - z * R_std, "R_upper": result.R + z * R_std}
    return out
