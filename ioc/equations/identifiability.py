"""What the data can and cannot determine (docs/design.md §4): ranks, dimensions and the report.

- :func:`policy_iteration_rank` — rank of the off-policy PI regressor against the
  ``n(n+1)/2 + nm`` it needs (persistent excitation); :func:`check_persistent_excitation`
  raises :class:`NotPersistentlyExcitingError` when it falls short.
- :func:`identifiability_report` — every data-driven regressor's rank against the rank it
  needs and, for the model-based map ``(A, B, K̂, utility rows)``, the dimension of the set of
  ``(S, R, P)`` left undetermined (null space with a scale-aware tolerance). From the gain
  alone that is ``(n-m)(n-m+1)/2 + m - 1`` up to scale (3 for the F-16); the expert's utility
  samples make it 0.

The equations themselves live in :mod:`ioc.equations` (data-driven) and :mod:`ioc.optimality`
(model-based); the linear-algebra solvers in :mod:`ioc.linalg`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.linalg import determined_count, vech_size
from ..data.model import LinearSystem
from ..errors import InputError, NotPersistentlyExcitingError
from ..statistics.gain import estimate_gain
from ..statistics.moments import auto_window, utility_rows, window_moments
from .bellman import (
    feature_block_scales,
    fixed_point_system,
    fixed_point_utility_system,
    is_discrete_features,
    policy_evaluation_system,
)
from .optimality import model_based_nullity

__all__ = ["CONDITION_NOTE", "RankReport", "numerical_rank", "feature_block_scales", "policy_iteration_rank",
           "check_persistent_excitation", "conditioning_warning", "CONDITION_WARN", "MODEL_RTOL", "DATA_RTOL",
           "undetermined_from_gain", "undetermined_with_cross", "IdentifiabilityReport", "utility_rank",
           "fixed_point_rank", "identifiability_report", "combined_rank"]

#: Relative singular-value threshold for numerical rank (after column normalisation).
RANK_RTOL = 1e-8


@dataclass(frozen=True)
class RankReport:
    """Rank of a regressor against the rank it needs."""

    name: str
    rank: int
    needed: int
    singular_values: np.ndarray
    condition: float

    @property
    def ok(self) -> bool:
        return self.rank >= self.needed

    def as_dict(self) -> dict:
        return {"rank": self.rank, "needed": self.needed, "condition": self.condition}

    def warning(self, method: str, limit: float | None = None, data_error: float | None = None) -> str | None:
        """A warning when the regressor has full rank but its conditioning costs accuracy (condition > ``limit``).

        ``data_error``: the data's relative error (noise and quadrature, ``Problem.relative_noise``);
        the limit is then the condition at which that error could move the answer by 1 %, and the
        warning states that cost. Only a condition number above ``CONDITION_WARN`` is called
        near-singular: a small one that matters only because the data are noisy is not.
        """
        if data_error is not None:
            limit = 0.01 / max(data_error, np.finfo(float).eps)
        limit = CONDITION_WARN if limit is None else limit
        if not self.ok or not np.isfinite(self.condition) or self.condition <= limit:
            return None
        cost = (f"the answer may be off by up to {100 * self.condition * data_error:.2g} % (that factor times "
                f"the data's {100 * data_error:.2g} % error)" if data_error is not None else
                "the answer may be inaccurate by up to that factor times the data error")
        what = "is near-singular" if self.condition > CONDITION_WARN else "amplifies the data's error"
        return (f"{method}: the {self.name} {what} (condition number {self.condition:.2g}); {cost} — use a larger "
                "or richer probe")


def numerical_rank(M: np.ndarray, rtol: float = RANK_RTOL, scales=None, perturbations=None):
    """Rank of ``M`` after dividing each column by its scale: ``(rank, singular values, condition)``.

    Column scaling makes the tolerance independent of the units of each unknown. ``scales``
    defaults to the column norms; pass the size a column *would* have without cancellation
    (see :func:`feature_block_scales`) so that a column that cancels to rounding level counts
    as missing rather than being blown up to unit norm.

    ``perturbations`` (matrices with the columns of ``M``): what the data's noise and quadrature
    error do to it. A direction then counts only where its singular value exceeds
    ``NOISE_MULTIPLE`` times what they put along it (docs/design.md §4.5): noise cannot lift an
    open direction into a determined one.
    """

    M = np.asarray(M, float)
    norms = np.linalg.norm(M, axis=0) if scales is None else np.asarray(scales, float).copy()
    norms[norms == 0] = 1.0
    _, sv, Vt = np.linalg.svd(M / norms, full_matrices=False)
    if sv.size == 0 or sv[0] == 0:
        return 0, sv, float("inf")
    rank = determined_count(sv, Vt, rtol, perturbations, None, 1.0 / norms)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    return rank, sv, cond


#: Condition number of a (column-scaled) least-squares system above which a method warns.
CONDITION_WARN = 1e6
#: What every conditioning warning says (the certificate drops them where its measured precision is good).
CONDITION_NOTE = "(condition number "


def conditioning_warning(method: str, what: str, sv, rank: int | None = None, limit: float = CONDITION_WARN):
    """A warning string when the retained singular values ``sv[:rank]`` span more than ``limit``.

    Returns ``(condition, message or None)``. Near-singular regressors give answers whose
    error is up to the condition number times the data error; the user must be told.
    """
    sv = np.asarray(sv, float)
    rank = sv.size if rank is None else int(rank)
    if rank == 0 or sv.size == 0 or sv[0] == 0:
        return float("inf"), None
    cond = float(sv[0] / sv[rank - 1])
    if cond <= limit:
        return cond, None
    return cond, (f"{method}: the {what} is ill-conditioned (condition number {cond:.1e}); the answer may be "
                  "inaccurate by up to that factor times the data error — add probing (larger or more varied "
                  "v) or utility samples")


def policy_iteration_rank(reduced_moments: np.ndarray, K: np.ndarray, R=None) -> RankReport:
    """Rank of the PI regressor (eq. 12) at gain ``K`` from the QR-reduced window moments.

    The rank does not depend on ``R`` (an invertible column transform); ``R = I`` by default.
    """
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    R = np.eye(m) if R is None else R
    discrete = is_discrete_features(reduced_moments.shape[1], n, m)
    C, _ = policy_evaluation_system(K, R, np.zeros((n, n)), discrete)
    rank, sv, cond = numerical_rank(reduced_moments @ C, scales=feature_block_scales(reduced_moments, C, n, m))
    return RankReport("policy-iteration regressor", rank, C.shape[1], sv, cond)


def check_persistent_excitation(has_probe: bool, reduced_moments, K, method: str,
                                noise: float | None = None) -> RankReport:
    """Raise :class:`NotPersistentlyExcitingError` unless the PI regressor has full rank.

    Data without any known probe are refused even when the numerical rank is full: the extra
    directions then come from noise, or, where the data show none (``noise``, their relative
    noise, below ``DATA_RTOL``), from inputs that are not a static linear feedback of the states.
    """
    report = policy_iteration_rank(reduced_moments, K)
    remedy = ("record exploratory trajectories with a known probing signal (v columns), "
              "e.g. a sum of sinusoids added to the expert input")
    if not report.ok:
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: the policy-iteration regressor has rank {report.rank} "
            f"of {report.needed} needed; {remedy}", rank=report.rank, needed=report.needed)
    if not has_probe:
        source = ("from noise, or from inputs that are not a linear feedback of the states"
                  if noise is None or noise > DATA_RTOL else
                  "from inputs that are not a linear feedback of the states (the data show no noise): an "
                  "unrecorded probe, an operating-point offset, saturation or a time-varying expert")
        raise NotPersistentlyExcitingError(
            f"{method}: not persistently exciting: no trajectory carries a known probe, so the rank "
            f"{report.rank} of {report.needed} comes {source}; {remedy}",
            rank=report.rank, needed=report.needed)
    return report


# --------------------------------------------------------------------------------------------
# Identifiability of the cost (docs/design.md §4): what the optimality conditions and data leave open.
# --------------------------------------------------------------------------------------------

#: Relative singular-value threshold for the exact model-based map (coefficients known to rounding).
MODEL_RTOL = 1e-9
#: Relative threshold for regressors built from sampled data: noise-free window equations are
#: quadrature-limited, so null directions sit well above rounding but far below any genuine
#: singular value (docs/design.md §4.2); anything below it counts as missing.
DATA_RTOL = 1e-6


def undetermined_from_gain(n: int, m: int) -> int:
    """Dimension of the set of costs ``(S, R)`` with the same optimal gain, up to scale.

    ``(n-m)(n-m+1)/2 + m - 1`` for a generic controllable ``(A, B)`` and gain (docs/design.md §4):
    the null space of ``(P, R) -> B'P - R K`` less one dimension for the common scale. A lower
    bound: a non-generic plant or gain leaves more open (DAREX #5, with a zero gain entry: 2;
    the deadbeat plant ``A = 0, B = 1``: 1), which :func:`identifiability_report` counts from
    the map itself when the system is known.
    """
    return (n - m) * (n - m + 1) // 2 + m - 1


def undetermined_with_cross(n: int, m: int) -> int:
    """Dimension of the set of costs ``(S, R, N)`` with the same optimal gain, up to scale: ``n(n+1)/2 + m(m+1)/2 - 1``.

    With the cross weight free, any stabilising gain is optimal for some cost: ``P`` and ``R``
    may be chosen freely, ``N' = RK - B'P`` (continuous; ``RK - B'PA_K`` discrete) and ``S`` then
    follows from the Lyapunov equation of the closed loop (docs/design.md §4).
    """
    return vech_size(n) + vech_size(m) - 1


@dataclass
class IdentifiabilityReport:
    """What the data and (optionally) the model determine.

    Attributes
    ----------
    n, m : int
    regressors : dict of str -> RankReport
        Data-driven regressors with their rank and the rank they need.
    undetermined : int or None
        Dimension of the set of costs ``(S, R)`` the data leave open: from the model-based map
        (when a system is known) or from the fixed-point + utility regressor otherwise; scale
        counts as determined only when utility is measured.
    undetermined_from_gain : int
        The same from the gain alone, up to scale (numerical when a system is known, else the
        generic formula).
    formula : int
        ``(n-m)(n-m+1)/2 + m - 1``.
    source : str
        Where ``undetermined`` comes from.

    See Also
    --------
    identifiability_report : Builds it.
    NotIdentifiableError : What a fit raises on data that leave the cost open.

    Examples
    --------
    >>> import ioc
    >>> report = ioc.identifiability_report(ioc.get_scenario("f16-nondiagonal").dataset())
    >>> report.identifiable, report.undetermined, report.formula
    (True, 0, 3)
    >>> print(report.summary())
    utility: rank 7 of 7 needed
    policy-iteration: rank 9 of 9 needed
    fixed-point: rank 9 of 9 needed
    fixed-point + utility: rank 13 of 13 needed
    undetermined from the gain alone (up to scale): 3 (formula (n-m)(n-m+1)/2 + m - 1 = 3)
    undetermined by these data: 0 (model-based map with the utility rows)
    """

    n: int
    m: int
    regressors: dict
    undetermined: int | None
    undetermined_from_gain: int
    formula: int
    source: str
    has_utility: bool

    @property
    def identifiable(self) -> bool:
        return self.undetermined == 0

    def as_dict(self) -> dict:
        return {"regressors": {k: v.as_dict() for k, v in self.regressors.items()},
                "undetermined": self.undetermined, "undetermined_from_gain": self.undetermined_from_gain,
                "formula": self.formula, "source": self.source, "has_utility": self.has_utility}

    def summary(self) -> str:
        lines = [f"{name}: rank {r.rank} of {r.needed} needed" for name, r in self.regressors.items()]
        lines.append(f"undetermined from the gain alone (up to scale): {self.undetermined_from_gain} "
                     f"(formula (n-m)(n-m+1)/2 + m - 1 = {self.formula})")
        if self.undetermined is not None:
            lines.append(f"undetermined by these data: {self.undetermined} ({self.source})")
        return "\n".join(lines)


def utility_rank(Ru, needed: int, rtol: float = DATA_RTOL, noise=None) -> RankReport:
    """Rank of the utility regressor ``[vech-features of xx', uu']`` against ``n(n+1)/2 + m(m+1)/2``.

    ``Ru``: the triangular factor of ``[Fx, Fu, -ξ]`` (None or empty when no utility is measured).
    """
    if Ru is None or Ru.shape[0] == 0:
        return RankReport("utility regressor", 0, needed, np.zeros(0), float("inf"))
    rank, sv, cond = numerical_rank(Ru[:, :-1], rtol=rtol, perturbations=None if noise is None else [noise[:, :-1]])
    return RankReport("utility regressor", rank, needed, sv, cond)


def fixed_point_rank(reduced_moments, K, rtol: float = DATA_RTOL, perturbations=None) -> RankReport:
    """Rank of the one-shot fixed-point regressor (docs/design.md §3.2) against ``n(n+1)/2 + nm``.

    Its null space always contains the ``(n-m)(n-m+1)/2 + m`` directions the optimality
    conditions leave open, so full rank is ``n(n+1) + m(m+1)/2`` less that.
    """
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    discrete = is_discrete_features(reduced_moments.shape[1], n, m)
    C = fixed_point_system(K, discrete)
    rank, sv, cond = numerical_rank(reduced_moments @ C, rtol=rtol,
                                    scales=feature_block_scales(reduced_moments, C, n, m),
                                    perturbations=None if perturbations is None else [D @ C for D in perturbations])
    return RankReport("fixed-point regressor", rank, vech_size(n) + n * m + (vech_size(m) if discrete else 0), sv,
                      cond)


def identifiability_report(dataset=None, system=None, K=None, *, window: int | None = None, moments=None,
                           utility=None) -> IdentifiabilityReport:
    """Report what ``dataset`` (and ``system``, if known) determine about the cost.

    Parameters
    ----------
    dataset : Dataset, optional
        Without it only the gain-alone count is reported (``K`` and ``system`` needed).
    system : LinearSystem, StateSpace or (A, B), optional
        Defaults to ``dataset.system``.
    K : array_like (m, n), optional
        Expert gain; estimated from the data (eq. 7) when omitted.
    window : int, optional
        Moment window for the data-driven regressors; by default the one a fit takes
        (:func:`~ioc.statistics.moments.auto_window`: 10 unless the record is short).
    moments : ndarray, optional
        Precomputed ``window_moments(dataset).reduced()``.
    utility : UtilityRows, optional
        Precomputed ``utility_rows(dataset)``.

    Returns
    -------
    IdentifiabilityReport

    See Also
    --------
    IdentifiabilityReport : The fields of the report.
    estimate_gain : The gain estimate it uses when ``K`` is not given.
    fit : Raises :class:`~ioc.errors.NotIdentifiableError` on data the report finds short.

    Examples
    --------
    A scenario's data determine its cost; its pure expert trajectory alone leaves a
    one-dimensional family of costs open:

    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> ioc.identifiability_report(data).undetermined
    0
    >>> report = ioc.identifiability_report(ioc.Dataset([data[0]]))
    >>> report.identifiable, report.undetermined
    (False, 1)
    """

    system = LinearSystem.coerce(system)
    if system is None and dataset is not None:
        system = dataset.system
    if K is None:
        if dataset is None:
            raise InputError("identifiability_report needs a dataset or a gain K")

        K = estimate_gain(dataset)
    K = np.atleast_2d(np.asarray(K, float))
    m, n = K.shape
    formula = undetermined_from_gain(n, m)
    regressors = {}
    Ru = None
    if dataset is not None:

        rows = utility_rows(dataset) if utility is None else utility
        if rows.count:
            Ru = rows.reduced()
            regressors["utility"] = utility_rank(Ru, vech_size(n) + vech_size(m))
        if window is None:
            discrete = dataset.dt is not None
            window = auto_window([tr.k for tr in dataset], vech_size(n) + n * m + (vech_size(m) if discrete else 0),
                                 discrete)
        Rf = window_moments(dataset, window).reduced() if moments is None else moments
        regressors["policy-iteration"] = policy_iteration_rank(Rf, K)
        regressors["fixed-point"] = fixed_point_rank(Rf, K)
        if Ru is not None:
            regressors["fixed-point + utility"] = combined_rank(Rf, Ru, K)
    if system is not None:

        from_gain = model_based_nullity(system, K) - 1
        if dataset is None:
            undetermined, source = from_gain, "model-based map, gain alone (up to scale)"
        elif Ru is not None:
            undetermined, source = model_based_nullity(system, K, Ru), "model-based map with the utility rows"
        else:
            undetermined, source = from_gain, "model-based map, no utility measured (up to scale)"
    else:
        from_gain = formula
        if dataset is None:
            undetermined, source = None, "no system, no data"
        elif Ru is not None:
            rep = regressors["fixed-point + utility"]
            undetermined, source = rep.needed - rep.rank, "fixed-point + utility regressor"
        else:
            undetermined, source = formula, "no utility measured: the gain-alone family (generic count, up to scale)"
    return IdentifiabilityReport(n, m, regressors, undetermined, from_gain, formula, source, Ru is not None)


def fixed_point_utility_perturbations(stats, K, gains, block_norms, weight: float = 1.0, with_utility: bool = True,
                                      cross: bool = False):
    """What the data's noise and quadrature error do to :func:`ioc.equations.fixed_point_utility_system`.

    Row blocks with the system's columns: the windows' noise and quadrature-error rows (their
    factors have the rows' singular values), the change of the window equations under each
    re-noised gain in ``gains``, and the utility rows' noise, each scaled as its block of the
    system (``block_norms = (wn, un)`` as that function returns them, ``weight`` its utility weight).
    """
    m, n = np.atleast_2d(K).shape
    wn, un = block_norms
    discrete = is_discrete_features(stats.windows.total.shape[1], n, m)
    C = fixed_point_system(K, discrete, cross)
    out = [stats.windows_noise @ C / wn, stats.windows_quad @ C / wn]
    out += [stats.windows.total @ (fixed_point_system(Kp, discrete, cross) - C) / wn for Kp in gains]
    if with_utility and un and stats.utility_noise.size:
        Du = np.zeros((stats.utility_noise.shape[0], C.shape[1]))
        Du[:, vech_size(n):2 * vech_size(n) + vech_size(m)] = stats.utility_noise[:, :-1] * (weight / un)
        out.append(Du)
    return out


def combined_rank(Rf, Ru, K, rtol: float = DATA_RTOL, stats=None, gains=()) -> RankReport:
    """Rank of the fixed-point regressor stacked with the utility block, against all unknowns.

    With ``stats`` (and the re-noised ``gains``), decided against the data's noise as every
    method's rank is (:func:`fixed_point_utility_perturbations`).
    """
    M, _, scales, norms = fixed_point_utility_system(Rf, Ru, K)
    dM = None
    if stats is not None:
        dM = fixed_point_utility_perturbations(stats, K, gains, norms, 1.0, Ru is not None)
    rank, sv, cond = numerical_rank(M, rtol=rtol, scales=scales, perturbations=dM)
    return RankReport("fixed-point + utility regressor", rank, M.shape[1], sv, cond)
