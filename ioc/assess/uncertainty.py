"""How sure a fit is: elementwise standard errors and intervals for S and R, K and P (docs/design.md §7, §8).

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
    method's own answer (a delta bootstrap; the result says so). The standard error is the
    resamples' interquartile range / 1.349, not their standard deviation (heavy tails, see
    :func:`_robust_scale`).
``"linearized"`` (every method)
    The cluster sandwich over blocks, ``Cov = B/(B-p) Σ_b IF_b IF_b'`` (:mod:`ioc.influence`):
    noise in the regressors and in the right-hand side, and through the estimated gain ``K̂``.
    The influences are analytic where the method provides them (oneshot, utility-ls; the
    trajectory fit's own Gauss–Newton sandwich over clusters of samples,
    :mod:`ioc.methods.trajectory.uncertainty`) and numerical otherwise (:func:`numerical_influence`:
    the derivative of the answer with respect to one block's weight, by central differences of
    refits; sdp, hippocampal, and the trajectory fit through its reference sdp where its own
    sandwich does not apply, e.g. with the state term); sdp and hippocampal take the block
    jackknife instead (:data:`JACKKNIFE_METHODS`).

The result's ``K`` and ``P`` get the same estimate in the same pass (:func:`gain_rows`): the
refits' own ``K`` and ``P`` where the estimate comes from refits (bootstrap, jackknife, central
differences), the delta method through the Riccati equation where the influences are analytic
and ``K``, ``P`` are the LQR solution at ``(S, R)`` of a known system
(:func:`ioc.influence.riccati_jacobian`), and the method's own influences of them where its
unknowns hold them (oneshot's ``P`` and ``K̂`` without a system). Where a result has no ``P`` (or
the estimate cannot reach it) its keys are None.

``"auto"`` is the linearized estimate, and the bootstrap where it cannot be had (a normalisation
or a fixed ``R``, or a refit that fails: the note says which); its calibration is in
docs/design.md §8.
Intervals are ``estimate ± q·std`` with ``q`` Student's t quantile at each entry's degrees of freedom
for a sandwich, the normal one otherwise; a least squares' analytic sandwich (oneshot, utility-ls) is
taken at CR2 over the certificate's groups of blocks (:data:`GROUPED_SANDWICH`), and an analytic
sandwich's ``std`` (and sdp's and hippocampal's jackknife's, :data:`BIASED_JACKKNIFE`) holds the
certificate's bias estimate in quadrature (the pipeline passes it). All of it runs in the problem's scaled
units and is mapped back with the result (:func:`to_user_units`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..core.linalg import unvech, vech, vech_size
from ..core.parallel import map_cases
from ..core.qr import qr_factor
from ..core.riccati import lqr
from ..equations.influence import PRECISION_LEVERAGE, Influence, riccati_jacobian
from ..equations.likelihood import identified_system, system_bias
from ..errors import InputError, IOCError
from ..methods import get_method
from ..statistics.blocks import BlockFactors
from .certificate import reference
from .jackknife import grouped_statistics

__all__ = ["estimate_uncertainty", "numerical_influence", "UNCERTAINTY_METHODS", "DEFAULT_SAMPLES",
           "BIASED_JACKKNIFE"]

UNCERTAINTY_METHODS = ("auto", "bootstrap", "linearized", "fisher")
#: Methods whose solve leaves the observed Fisher information of its likelihood (``extras["fisher"]``).
FISHER_METHODS = ("mle",)
DEFAULT_SAMPLES = 200


def check_request(uncertainty, level, samples, spec=None) -> None:
    """Argument checks (before any work)."""
    if uncertainty not in UNCERTAINTY_METHODS:
        raise InputError(f"uncertainty must be one of {UNCERTAINTY_METHODS} or None, got {uncertainty!r}")
    if not (isinstance(level, (int, float)) and 0 < float(level) < 1):
        raise InputError(f"level must be a number strictly between 0 and 1, got {level!r}")
    if not (isinstance(samples, (int, np.integer)) and samples >= 10):
        raise InputError(f"bootstrap samples must be an integer of at least 10, got {samples!r}")
    if uncertainty == "fisher" and spec is not None and spec.name not in FISHER_METHODS:
        raise InputError(f"uncertainty='fisher' is the observed Fisher information of a likelihood: method "
                         f"{spec.name!r} has none (it applies to {', '.join(FISHER_METHODS)}); use 'auto', "
                         "'linearized' or 'bootstrap'")


def _resample(stats, rng):
    """Statistics of one stratified block resample (blocks drawn within each trajectory)."""

    index = []
    for j in np.unique(stats.block_trajectory):
        mine = np.flatnonzero(stats.block_trajectory == j)
        index.extend(rng.choice(mine, size=mine.size, replace=True))
    index = np.asarray(index)

    def draw(f):
        return BlockFactors(f.blocks, f.combined(index), f.rows)

    linear = {}
    if getattr(stats, "linear_factors", None) is not None:  # the system-check rows, for a system identified again
        factors = draw(stats.linear_factors)
        linear = {"linear_factors": factors, "linear": factors.total}
    # the specification test's factor too: a fit with a cross term takes its utility rows from it
    spec = None if stats.specification is None else draw(stats.specification)
    return replace(stats, windows=draw(stats.windows), utility=draw(stats.utility), gain=draw(stats.gain),
                   specification=spec, samples=int(stats.samples), **linear)


def _identified(problem) -> bool:
    """Whether the problem's system is its data's own estimate (``system="identify"``)."""
    if problem.system is None or problem.dataset is None:
        return False
    stats = problem.statistics()
    system = identified_system(stats, system_bias(stats))
    return system is not None and np.allclose(np.hstack([system.A, system.B]),
                                              np.hstack([problem.system.A, problem.system.B]), rtol=1e-10, atol=0.0)


def _refit(case) -> dict:
    """One refit of a resample or a reweighting (a sweep case: module level, so workers can run it)."""

    problem, name, opts, stats = case["options"][:4]
    if len(case["options"]) > 4 and case["options"][4]:  # an identified system: identified again from these data
        # the whole data's bias estimate (a resample's fresh-noise rows are the whole data's: system_bias)
        system = identified_system(stats, system_bias(problem.statistics()))
        if system is None:
            return {"failed": "the resampled data do not determine A, B"}
        problem = replace(problem, system=system)
    try:
        r = problem.with_statistics(stats).solve_with(get_method(name), opts)
    except (IOCError, np.linalg.LinAlgError, ValueError) as exc:
        return {"failed": " ".join(str(exc).split())}
    return {"S": r.S, "R": r.R, "K": r.K, "P": r.P, "N": r.N}


def refit_all(problem, ref, opts, statistics, backend="processes", scheduler=None, callback=None, label="refit",
              reidentify: bool = False):
    """``ref`` refitted on each of ``statistics`` (resampled or reweighted sets), in order.

    ``reidentify``: the problem's system is the data's own estimate (``system="identify"``), and
    each refit identifies it again from its set, so that its spread is in the refits'.

    The refits are cases of :func:`ioc.core.parallel.map_cases`: joblib processes by default,
    Dask with ``backend="dask"``, ``"serial"`` in this process. On the local backends a pilot of
    two refits keeps the rest in this process when workers would not pay for their start-up (a
    one-shot refit takes milliseconds, a hippocampal one a second). Returns one ``(S, R, K, P, N)``
    (``P`` and ``N`` may be None) or ``None`` (the refit failed) per set.
    """

    base = problem.with_statistics(problem.statistics())  # without the caller's callback and caches
    cases = [{label: i, "options": (base, ref.name, opts, st, reidentify)} for i, st in enumerate(statistics)]
    records = map_cases(_refit, cases, backend=backend, scheduler=scheduler)
    out = []
    for i, rec in enumerate(records):
        if rec["status"] != "ok":  # not a failed fit but a crash of the refit: never hidden
            raise IOCError(f"{ref.name}: {label} {i} crashed: {rec['error']}")
        out.append(None if "failed" in rec else (rec["S"], rec["R"], rec["K"], rec["P"], rec.get("N")))
        if callback is not None:
            callback(i + 1, len(records), label)
    return out


def _bootstrap(problem, result, spec, samples, seed, callback, backend="processes", scheduler=None):

    stats = problem.statistics()
    S, R = result.S, result.R
    ref, opts = reference(problem, spec, S, R)
    if ref is None:
        raise InputError(f"{spec.name}: no method works from these data's statistics alone, so they cannot be "
                         "bootstrapped")
    base = None
    if ref is not spec:
        base = problem.with_statistics(stats).solve_with(ref, opts)
    rng = np.random.default_rng(seed)
    resamples = [_resample(stats, rng) for _ in range(samples)]  # drawn here: the same whichever backend
    fits = [f for f in refit_all(problem, ref, opts, resamples, backend, scheduler, callback, "bootstrap",
                                 _identified(problem)) if f is not None]
    failed = samples - len(fits)
    if len(fits) < max(10, samples // 2):
        raise IOCError(f"{spec.name}: the bootstrap failed on {failed} of {samples} resamples: the data are too "
                       "short or too weakly excited to resample (record longer trajectories)")
    own = {"S": S, "R": R, "K": result.K, "P": result.P, "N": result.N}
    ref_base = None if base is None else {"S": base.S, "R": base.R, "K": base.K, "P": base.P, "N": base.N}
    std = {}
    for i, key in enumerate(("S", "R", "K", "P", "N")):
        draws = [f[i] for f in fits]
        if not _measured(own[key], draws + ([] if ref_base is None else [ref_base[key]])):
            std[key] = None
            continue
        if ref_base is not None:  # the delta bootstrap: the resample's change of the reference's answer
            draws = [own[key] + (d - ref_base[key]) for d in draws]
        std[key] = _robust_scale(draws)
    note = "stratified block bootstrap" + ("" if base is None else f" through the reference method {ref.name!r}")
    return std, len(fits), failed, note


def _measured(value, refits) -> bool:
    """Whether every refit has the result's matrix (``P`` is None without a system for some methods)."""
    return value is not None and all(d is not None and np.shape(d) == np.shape(value) for d in refits)


def _robust_scale(draws) -> np.ndarray:
    """Interquartile range / 1.349 of the resamples (the standard deviation of a normal).

    Not their standard deviation: resampling the blocks of a decaying trajectory drops or doubles
    the few early blocks that carry most of the excitation, so the resampled estimates are
    heavy-tailed and their standard deviation overstates the spread (docs/design.md §8).
    """
    q75, q25 = np.percentile(np.asarray(draws), [75, 25], axis=0)
    return (q75 - q25) / 1.3489795


#: Relative change of one block's weight in the numerical influence (central differences). Large
#: enough that a method's own solver tolerance (an iteration's stopping rule) stays far below the
#: change it measures, small enough that the second-order error (ε²) is negligible.
INFLUENCE_STEP = 0.1


def _weighted(f, loo, b: int, weight: float):
    """Factors with block ``b``'s rows scaled by ``sqrt(weight)`` (from its leave-one-out factor)."""

    if f.blocks[b].shape[0] == 0:
        return f
    return BlockFactors(f.blocks, qr_factor(np.vstack([loo[b], np.sqrt(weight) * f.blocks[b]]), f.d), f.rows)


#: Methods whose intervals take their analytic least-squares sandwich at CR2 (the unbiased variance of a least
#: squares, :data:`~ioc.equations.influence.PRECISION_LEVERAGE`, as their stated precision) over the
#: certificate's contiguous groups of blocks (:func:`~ioc.assess.jackknife.grouped_statistics`), with the
#: certificate's bias added to the half-width (:func:`to_user_units`). Over single blocks at CR3 they were
#: too wide on white noise (the deletion jackknife overstates the variance by ``1/(1 - h)``) and right under
#: AR(1) noise only because that excess made up for the correlation between neighbouring short blocks; CR2
#: over single blocks covered AR(1) 0.90-0.92 (docs/design.md §8).
GROUPED_SANDWICH = ("oneshot", "utility-ls")

#: Methods whose numerical sandwich is the block jackknife, not central differences: their answers
#: rest on a few high-leverage blocks (the early blocks of a decaying trajectory), whose errors grow
#: with their excitation; the jackknife corrects for it, as CR3 does for the analytic sandwiches
#: of oneshot and utility-ls, with B refits instead of 2B (hippocampal under AR(1) noise: 95 %
#: intervals covered 0.69 with central differences, 0.94 with the jackknife; docs/design.md §8).
JACKKNIFE_METHODS = ("sdp", "hippocampal")

#: Methods whose block jackknife's standard errors also hold the certificate's bias estimate in quadrature, as
#: an analytic sandwich's do (the pipeline adds it): the replicates spread about the answer, and the answer's
#: errors-in-variables bias, which they do not see, is a third to a half of its spread on short records (sdp's
#: ``R``, white and t₃ noise at 1 %: mean error -0.44 and -0.23 of the spread, the certificate's bias estimate
#: within 20 % of it; hippocampal's R under per-channel noise: coverage 0.884 → 0.958 with it, on the same fits;
#: docs/design.md §8).
BIASED_JACKKNIFE = ("sdp", "hippocampal")


def numerical_influence(problem, result, spec, step: float = INFLUENCE_STEP, callback=None, jackknife=None,
                        backend="processes", scheduler=None):
    """Per-block influences of any method that works from the block statistics, by refitting.

    The influence of block ``b`` is the derivative of the estimate with respect to that block's
    weight, ``IF_b = dθ̂/dw_b`` at ``w = 1``, taken by central differences (the block's factor
    scaled by ``sqrt(1 ± ε)``; each refit starts at the answer where the method takes a start).
    For a least squares this is exactly ``(M'M)⁻¹ M_b' r_b``, the analytic influence
    (:func:`ioc.influence.least_squares_influence`); for any smooth estimator it is the
    influence its sandwich is made of, the estimated gain's share included (the gain's rows are
    weighted with the rest). A method that needs the raw samples (the trajectory fit) takes the
    influences of its reference convex method (the note says so).
    """

    stats = problem.statistics()
    ref, opts = reference(problem, spec, result.S, result.R)
    if ref is None:
        raise InputError(f"{spec.name}: no method works from these data's statistics alone, so its influence "
                         "cannot be computed")
    if ref is not spec:  # the reference's own answer must be smooth in the data too
        reason = _not_linearizable(problem, problem.with_statistics(stats).solve_with(ref, opts))
        if reason:
            raise IOCError(f"{spec.name}: the influences of the reference method {ref.name!r} do not apply: {reason}")
    if jackknife is None:
        jackknife = ref.name in JACKKNIFE_METHODS
    reidentify = _identified(problem)  # the system identified again from each set: its spread is the answer's
    kinds = ("windows", "utility", "gain") + (("linear_factors",) if reidentify else ())
    loo = {k: getattr(stats, k).leave_one_out() for k in kinds}
    weights = (0.0,) if jackknife else (1.0 + step, 1.0 - step)
    moved = [b for b in range(stats.blocks) if any(getattr(stats, k).blocks[b].shape[0] for k in kinds)]
    sets = [replace(stats, **{k: _weighted(getattr(stats, k), loo[k], b, w) for k in kinds})
            for b in moved for w in weights]
    if reidentify:
        sets = [replace(st, linear=st.linear_factors.total) for st in sets]
    fits = refit_all(problem, ref, opts, sets, backend, scheduler, callback, "influence", reidentify)
    for i, fitted in enumerate(fits):
        if fitted is None:
            raise IOCError(f"{spec.name}: the refit with block {moved[i // len(weights)]}'s weight changed by "
                           f"{step:g} failed; the estimate is not smooth in the data here")
    # [vech S, vech R] and, in the same refits, the result's K (row-major) and P (vech) where every refit has them
    have_P = _measured(result.P, [f[3] for f in fits])
    sizes = (vech_size(problem.n) + vech_size(problem.m), result.K.size, vech_size(problem.n) if have_P else 0)

    def flat(S, R, K, P, N=None):
        return np.concatenate([vech(S), vech(R), np.ravel(K)] + ([vech(P)] if have_P else []))

    base = flat(result.S, result.R, result.K, result.P)
    ends = np.array([flat(*f) for f in fits]).reshape(len(moved), len(weights), -1)
    rows = np.zeros((stats.blocks, base.size))
    if jackknife:  # θ̂ - θ̂_(b), scaled so that the centred sum is the jackknife's (B-1)/B Σ (θ̂_(b) - θ̄)²
        rows[moved] = np.sqrt((stats.blocks - 1) / stats.blocks) * (ends[:, 0] - base)
    else:
        rows[moved] = (ends[:, 0] - ends[:, 1]) / (2 * step)
    cost, K_rows, P_rows = np.split(rows, np.cumsum(sizes)[:2], axis=1)
    note = "cluster sandwich over blocks from numerical influences (refits with one block's weight changed)"
    if ref is not spec:
        note += f", those of the reference method {ref.name!r}"
    if jackknife:
        note = ("cluster sandwich over blocks from the block jackknife (refits with one block left out)"
                + note[note.index(")") + 1:])
    return Influence(cost, np.zeros((stats.blocks, 0)), note, parameters=0 if jackknife else _parameters(problem, ref),
                     K=K_rows, P=P_rows if have_P else None)


def _parameters(problem, spec) -> int:
    """Unknowns of the least squares behind a method's estimate (for the CR1 factor)."""
    pn, pm = vech_size(problem.n), vech_size(problem.m)
    return pn + pm if spec.name in ("utility-ls", "sdp") else 2 * pn + pm


def _trajectory_influence(problem, result, spec, callback=None, backend="processes", scheduler=None):
    """The trajectory fit's own Gauss–Newton sandwich; the delta through its reference sdp only if that fails."""
    try:
        return spec.influence(problem, result)
    except IOCError as exc:
        inf = numerical_influence(problem, result, spec, callback=callback, backend=backend, scheduler=scheduler)
        inf.note += f" (its own Gauss–Newton sandwich failed: {' '.join(str(exc).split())})"
        return inf


def _linearized(problem, result, spec, callback=None, backend="processes", scheduler=None, leverage=None):
    if result.N is not None:  # the influences would hold the cross term's rows fixed
        raise IOCError(f"{spec.name}: the linearized uncertainty of a fit with a cross term is not implemented; "
                       "uncertainty='bootstrap' (or 'auto') resamples it")

    if spec.name == "trajectory":
        inf = _trajectory_influence(problem, result, spec, callback, backend, scheduler)
    elif spec.influence is not None and leverage is None and spec.name in GROUPED_SANDWICH:
        # the intervals: CR2 over the certificate's contiguous groups of blocks (see GROUPED_SANDWICH)
        grouped = problem.with_statistics(grouped_statistics(problem.statistics()))
        inf = spec.influence(grouped, result, leverage=PRECISION_LEVERAGE)
        inf.note += f", over {grouped.statistics().blocks} contiguous groups of blocks"
    elif spec.influence is not None:
        inf = spec.influence(problem, result, **({} if leverage is None else {"leverage": leverage}))
    else:
        inf = numerical_influence(problem, result, spec, callback=callback, backend=backend, scheduler=scheduler)
    K_rows, P_rows = gain_rows(problem, result, inf)
    n, m = problem.n, problem.m
    pn = vech_size(n)

    def std(rows):  # the same small-sample factor (and the leverage correction already in the rows) for all
        return np.sqrt(np.clip(np.diag(Influence.covariance_of(rows, inf.parameters)), 0.0, None))

    sd, dof = std(inf.cost), effective_dof(inf.cost)
    out = {"S": unvech(sd[:pn], n), "R": unvech(sd[pn:], m),
           "K": None if K_rows is None else std(K_rows).reshape(result.K.shape),
           "P": None if P_rows is None else unvech(std(P_rows), n)}
    out["dof"] = {"S": unvech(dof[:pn], n), "R": unvech(dof[pn:], m),
                  "K": None if K_rows is None else effective_dof(K_rows).reshape(result.K.shape),
                  "P": None if P_rows is None else unvech(effective_dof(P_rows), n)}
    return out, inf.blocks, 0, inf.note


def effective_dof(rows: np.ndarray) -> np.ndarray:
    """Satterthwaite's degrees of freedom of each column's sandwich variance ``Σ_b a_b``, ``a_b = IF_b²``.

    ``2 E[V]² / Var[V]`` with ``Var[a_b] = 2 v_b²`` for a normal influence of variance ``v_b``,
    estimated by ``a_b² / 3``: ``3 (Σ a_b)² / Σ a_b²``, at most ``B - 1``. Equal blocks give about
    ``B``; a few blocks that carry the excitation (the start of a decaying trajectory) give few,
    so the intervals use Student's t there (the small-sample correction of cluster sandwiches,
    Imbens and Kolesár 2016; docs/design.md §8).
    """
    rows = np.asarray(rows, float)
    B = rows.shape[0]
    a = np.square(rows - rows.mean(axis=0, keepdims=True))
    total, square = a.sum(axis=0), np.square(a).sum(axis=0)
    dof = 3.0 * np.square(total) / np.where(square > 0, square, np.inf)
    return np.clip(np.where(square > 0, dof, B - 1), 1.0, max(B - 1, 1))


def gain_rows(problem, result, inf):
    """Per-block influences on the result's ``K`` (row-major) and ``P`` (``vech``), each None where unknown.

    The method's own (``inf.K``, ``inf.P``: refits, or the unknowns that hold them) where it has
    them; else, with a known system and ``K``, ``P`` the LQR solution at ``(S, R)``, the delta
    method: the Riccati solution's derivative (:func:`ioc.influence.riccati_jacobian`) times the
    influences on ``[vech S, vech R]``. A linear map of the rows, so the sandwich of the rows is
    ``J Cov J'`` with the same small-sample factor.
    """
    K_rows, P_rows = inf.K, inf.P
    if (K_rows is None or P_rows is None and result.P is not None) and problem.system is not None:

        K, P = result.K, result.P
        if not _riccati_solution(problem.system, result.S, result.R, K, P):

            try:  # the result's K may be the LQR gain with another P (or none)
                K, P = lqr(problem.system, result.S, result.R)
            except IOCError:  # no stabilising solution at the estimate: nothing to differentiate
                return K_rows, P_rows
        J_K, J_P = riccati_jacobian(problem.system, result.S, result.R, K, P)
        if K_rows is None and _same(result.K, K):
            K_rows = inf.cost @ J_K.T
        if P_rows is None and _same(result.P, P):
            P_rows = inf.cost @ J_P.T
    return K_rows, P_rows


def _same(X, Y) -> bool:
    """Whether the result's matrix is this Riccati solution (to its rounding), not another estimate."""
    return X is not None and np.shape(X) == np.shape(Y) and bool(
        np.linalg.norm(np.asarray(X) - Y) <= 1e-8 * max(np.linalg.norm(Y), np.finfo(float).tiny))


def _riccati_solution(system, S, R, K, P, rtol: float = 1e-8) -> bool:
    """Whether ``(K, P)`` is the LQR solution at ``(S, R)``: the gain formula, the Riccati equation, a stable loop.

    Checked by residuals, to rounding, instead of by a second Riccati solve (which cost more than
    the rest of the analytic sandwich).
    """
    if P is None or np.shape(P) != np.shape(S):
        return False
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    S, R, K, P = (np.asarray(X, float) for X in (S, R, K, P))
    norm = np.linalg.norm
    if getattr(system, "dt", None) is None:
        gain = np.linalg.solve(R, B.T @ P)
        res, size = A.T @ P + P @ A - P @ B @ gain + S, 2 * norm(A.T @ P) + norm(P @ B @ gain) + norm(S)
        stable = np.linalg.eigvals(A - B @ K).real.max() < 0
    else:
        gain = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        res, size = A.T @ P @ A - P - A.T @ P @ B @ gain + S, norm(A.T @ P @ A) + norm(P) + norm(S)
        stable = np.abs(np.linalg.eigvals(A - B @ K)).max() < 1
    return bool(norm(K - gain) <= rtol * norm(gain) and norm(res) <= 1e2 * rtol * size and stable)


def estimate_uncertainty(problem, result, spec, method="auto", level=0.95, samples=DEFAULT_SAMPLES, seed=0,
                         callback=None, backend="processes", scheduler=None, leverage=None) -> dict:
    """The ``uncertainty`` entry of a result, in the problem's (scaled) units.

    The refits (resamples, reweighted blocks) run through :func:`refit_all` on ``backend``
    (``"processes"``: joblib, ``"dask"``, ``"serial"``) and ``scheduler``. ``leverage`` (with
    ``method="linearized"`` and a method's own analytic influence): the power of the blocks'
    leverage correction, instead of the method's default (CR3; the stated precision asks for CR2).

    Returns a dict with ``method``, ``level``, ``samples``, ``S_std``, ``R_std``, ``K_std`` and
    ``P_std`` (None where the result has no such matrix or the estimate cannot reach it) and a
    ``note`` (the intervals are added by :func:`to_user_units` after the mapping back).
    """
    if problem.dataset is None:
        raise InputError("uncertainty needs data: a fit from a given gain alone has no sampling error to estimate")
    if method == "auto" and result.extras.get("sandwich_deferred"):
        # a likelihood fitted without uncertainty="auto" left its sandwich out: the solve repeated with it asked
        # for (the same answer: the solve is deterministic) builds it
        again = spec.solve(replace(problem, uncertainty="auto"))
        result.extras["sandwich"] = again.extras.get("sandwich")
        result.extras.pop("sandwich_deferred")
    if method == "auto" and result.extras.get("sandwich") is not None:
        return _likelihood_sandwich(problem, result, level)
    if method in ("auto", "fisher") and result.extras.get("fisher") is not None:
        # a likelihood's own: the inverse observed Fisher information at the optimum (docs/design.md §3.8)
        f = result.extras["fisher"]
        return {"method": "fisher", "level": float(level), "samples": int(problem.dataset.n_samples), "S_std": f["S"],
                "R_std": f["R"], "K_std": f.get("K"), "P_std": f.get("P"), "dof": None, "failed": 0,
                "note": "the inverse observed Fisher information of the likelihood at its optimum, the initial "
                        "states (and A, B when estimated) profiled out; it assumes the likelihood's model (white "
                        "Gaussian noise per channel) where the sandwich does not"}
    if method == "fisher":
        raise InputError(f"uncertainty='fisher' applies to {', '.join(FISHER_METHODS)} only")
    # auto: the sandwich (analytic where the method has its influence, else numerical), the
    # better calibrated (design §8); the bootstrap where the sandwich cannot be had
    chosen, fallback = method, ""
    if method == "auto":
        reason = _not_linearizable(problem, result, spec)
        chosen, fallback = ("bootstrap", f"; bootstrap chosen: {reason}") if reason else ("linearized", "")
        if not reason and _constrained(result):
            fallback = ("; the answer is on the boundary of the cones and is linearised as the free least squares "
                        "(a conservative sandwich: the constraint only brings the estimate closer to a valid truth)")
    if chosen == "linearized":
        try:
            std, count, failed, note = _linearized(problem, result, spec, callback, backend, scheduler, leverage)
        except IOCError as exc:
            if method != "auto":
                raise
            chosen, fallback = "bootstrap", f"; bootstrap chosen: the sandwich failed ({str(exc)[:200]})"
    if chosen == "bootstrap":
        std, count, failed, note = _bootstrap(problem, result, spec, samples, seed, callback, backend, scheduler)
    note += fallback
    return {"method": chosen, "level": float(level), "samples": int(count), "S_std": std["S"], "R_std": std["R"],
            "K_std": std["K"], "P_std": std["P"], "N_std": std.get("N"), "dof": std.get("dof"), "failed": int(failed),
            "note": note}


def _likelihood_sandwich(problem, result, level) -> dict:
    """A likelihood's Fisher information as the bread of a cluster sandwich over runs of consecutive samples
    (``extras["sandwich"]``: the influences of :func:`ioc.equations.likelihood.information_influences`), with
    Student's t at each entry's degrees of freedom (docs/design.md §3.8, *its uncertainty under AR(1) noise*)."""
    sw = result.extras["sandwich"]
    n, m = problem.n, problem.m
    pn = vech_size(n)

    def std(rows):
        return np.sqrt(np.einsum("gi,gi->i", rows, rows))

    cost = np.asarray(sw["cost"], float)
    sd, dof = std(cost), effective_dof(cost)
    out = {"S": unvech(sd[:pn], n), "R": unvech(sd[pn:pn + vech_size(m)], m), "K": None, "P": None}
    dofs = {"S": unvech(dof[:pn], n), "R": unvech(dof[pn:pn + vech_size(m)], m), "K": None, "P": None}
    if sw.get("K") is not None and result.K is not None:
        out["K"] = std(sw["K"]).reshape(result.K.shape)
        dofs["K"] = effective_dof(sw["K"]).reshape(result.K.shape)
    if sw.get("P") is not None and result.P is not None:
        out["P"] = std(sw["P"]).reshape(result.P.shape)
        dofs["P"] = effective_dof(sw["P"]).reshape(result.P.shape)
    return {"method": "fisher", "level": float(level), "samples": int(problem.dataset.n_samples), "S_std": out["S"],
            "R_std": out["R"], "K_std": out["K"], "P_std": out["P"], "dof": dofs, "failed": 0,
            "note": f"the observed Fisher information of the likelihood at its optimum as the bread of a cluster "
                    f"sandwich over {sw['clusters']} runs of {sw['span']} consecutive samples (the noise was read as "
                    "AR(1), and a misread coefficient leaves the whitened residuals correlated; the inverse "
                    "information alone trusts it): uncertainty='fisher' gives that inverse"}


def _constrained(result) -> bool:
    """Whether the answer is on the boundary of the cones (a constrained mode, or a projected estimate)."""
    return (result.diagnostics.get("mode") in ("residual", "constrained")
            or any("projected" in w for w in result.warnings))


def _not_linearizable(problem, result, spec=None) -> str:
    """Why the sandwich does not apply ("" when it does): it is of a smooth, unconstrained optimum.

    A member of a family chosen by a normalisation's objective, or a fixed ``R``, is not
    linearised. An answer on the boundary of the cones (sdp's residual mode, oneshot's constrained
    mode, a projected estimate) is not a smooth function of the data there either; a method with
    an analytic influence (``spec.influence``: oneshot, utility-ls, the trajectory fit) linearises
    it as its free least squares, which is conservative (the projection onto the cones is
    non-expansive towards a valid truth), while refits of the constrained answer itself (sdp's
    jackknife) are replaced by the bootstrap, which covers better there (docs/design.md §8).
    """
    if problem.options.get("normalize") is not None or problem.options.get("R_fixed") is not None:
        return "a normalisation or a fixed R is not linearised"
    if result.N is not None:
        return "the sandwich of a fit with a cross term is not implemented"
    if not _constrained(result) or (spec is not None and spec.influence is not None):
        return ""
    mode = result.diagnostics.get("mode")
    if mode in ("residual", "constrained"):
        return f"the answer is the {mode} mode's constrained optimum, not a smooth function of the data"
    return "the estimate was projected onto the cones"


def to_user_units(unc: dict, result, scaling) -> dict:
    """Map the standard errors back with the result and add the intervals ``estimate ± q·std``.

    The keys of docs/design.md §7 (``method, level, samples, S_std, R_std, S_lower, S_upper,
    R_lower, R_upper``), then ``S_dof, R_dof`` (each entry's degrees of freedom where the
    sandwich has them: ``q`` is Student's t quantile there, else the normal one) and ``K_std,
    K_lower, K_upper, P_std, P_lower, P_upper`` (§8's extension), ``S_bias, R_bias`` (the size of the
    certificate's bias estimate where ``unc`` has a ``bias``, else None: ``S_std`` is then the root mean
    square error ``sqrt(sandwich² + bias²)``, as the stated precision adds them), and for a fit with a
    cross term only
    ``N_std, N_lower, N_upper, N_dof`` (its bootstrap): None where ``unc`` has no
    ``K_std`` / ``P_std`` (a result without ``P``).
    """
    from ..core.distributions import normal_quantile

    S_std, R_std, K_std, P_std = unc["S_std"], unc["R_std"], unc.get("K_std"), unc.get("P_std")
    N_std = unc.get("N_std")
    bias = unc.get("bias") or {}
    S_bias, R_bias = bias.get("S"), bias.get("R")
    if scaling is not None and not scaling.is_identity:
        # the maps are elementwise products with positive factors: a standard error maps like its matrix
        S_std = np.abs(scaling.state_weight(S_std, inverse=True))
        R_std = np.abs(scaling.input_weight(R_std, inverse=True))
        K_std = None if K_std is None else np.abs(scaling.gain(K_std, inverse=True))
        P_std = None if P_std is None else np.abs(scaling.state_weight(P_std, inverse=True))
        N_std = None if N_std is None else np.abs(scaling.cross_weight(N_std, inverse=True))
        S_bias = None if S_bias is None else np.abs(scaling.state_weight(S_bias, inverse=True))
        R_bias = None if R_bias is None else np.abs(scaling.input_weight(R_bias, inverse=True))
    z = float(normal_quantile(0.5 + unc["level"] / 2))
    wide = [name for name, X, sd in (("S", result.S, S_std), ("R", result.R, R_std))
            if z * np.linalg.norm(sd) >= np.linalg.norm(X)]
    if wide:  # docs/design.md §8: a family the data leave (all but) open shows as intervals that do not close
        result.warnings.append(
            f"the {100 * unc['level']:g} % intervals of {' and '.join(wide)} do not close (their half-width is at "
            f"least the size of the estimate): the data leave {'it' if len(wide) == 1 else 'them'} essentially "
            "undetermined; record longer or more strongly excited trajectories, or measure the utility")
    dof = unc.get("dof") or {}

    def quantile(name):  # Student's t at each entry's degrees of freedom where the sandwich has them
        if dof.get(name) is None:
            return z
        from ..core.distributions import student_quantile

        return student_quantile(0.5 + unc["level"] / 2, np.asarray(dof[name], float))

    if S_bias is not None:  # the root mean square error of each entry: the noise's spread and the bias's size
        S_std, R_std = np.hypot(S_std, S_bias), np.hypot(R_std, R_bias)
    out = {"method": unc["method"], "level": unc["level"], "samples": unc["samples"], "S_std": S_std,
           "R_std": R_std, "S_lower": result.S - quantile("S") * S_std, "S_upper": result.S + quantile("S") * S_std,
           "R_lower": result.R - quantile("R") * R_std, "R_upper": result.R + quantile("R") * R_std,
           "S_dof": dof.get("S"), "R_dof": dof.get("R"), "S_bias": S_bias, "R_bias": R_bias}
    cross = (("N", result.N, N_std),) if result.N is not None else ()  # the keys of a fit with a cross term only
    for name, X, sd in (("K", result.K, K_std), ("P", result.P, P_std)) + cross:
        have = sd is not None and X is not None
        q = quantile(name) if have else None
        out.update({f"{name}_std": sd if have else None, f"{name}_lower": X - q * sd if have else None,
                    f"{name}_upper": X + q * sd if have else None,
                    f"{name}_dof": dof.get(name) if have else None})
    return out
