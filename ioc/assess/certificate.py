"""The certificate of a fit: does the returned cost explain the data as well as their noise allows?

Every result carries two figures, each against a tolerance estimated from the data
(docs/design.md §7 gives the JSON, §4.5 the reasoning):

``gain_error``
    ``‖K(S, R) - K̂‖ / ‖K̂‖``: the gain the returned cost implies — by the Riccati equation of
    the system when it is known, else of the system the window rows identify (``δx = A Ix + B Iu``,
    the same data the model-free methods use; policy evaluation on those windows,
    :func:`ioc.equations.bellman.implied_gain_from_data`, is kept for reference: its errors-in-variables bias is too
    large under noise for a certificate) — against the expert's gain estimated from the data.
``residual``
    The relative residual of the equations the cost must satisfy: the fixed-point window
    equations at ``K̂`` (model-free methods, with the best value kernel ``P`` for the returned
    ``(S, R)``) and the utility rows (wherever utility is measured, at the best scale).

**A test at a stated level.** Every figure is the size of a vector that is zero for a
well-specified expert up to noise and quadrature: ``K(S, R) - K̂`` for the gain; for a family,
the answer's move from the family's own least-squares answer, in the metric of its rows (so
that the residual at the answer is the family's least residual plus that excess); for the
system check, the given ``[A B]`` against the one the window rows identify (corrected for its
errors-in-variables bias, :data:`SYSTEM_MARGIN`; in discrete time with a probe, against the probe's
instrumental-variable estimate instead, which has none: :mod:`ioc.assess.instruments`), in theirs. What the
data's noise does to each vector is measured by the delete-a-group jackknife over blocks
(:mod:`ioc.assess.jackknife`): the fit repeated with each group of blocks left out (the method
itself when it works from the statistics, else a convex reference's change added to the
answer). The utility figure of a model-based answer on a given system, a contrast with the utility
rows' own least squares, is also held to that regression's own spread, which a misfit does not widen (a
Hausman contrast; each test at half the figure's share). A figure fails beyond the ``1 - level/k``
quantile of its null distribution (``k`` figures tested: the certificate fails on well-specified data at
most at ``level``), plus the estimated quadrature error (the move the quadrature-corrected rows make,
:data:`QUAD_MARGIN` times) and the arithmetic's floor (rounding at the conditioning of the gain regression, the
solver's stopping tolerance; the figures that read the data alone, the system and specification
figures, take the rounding only, so every method fitting the same data gets their verdict).
No random draw enters: the verdict does not depend on a seed.

**Linear policy** (against the data's noise model): the expert's input must be a linear function of
the state (the gain regression's residual against the input and state noise: saturation,
delays and non-linear controllers fail it). Its groups' sandwich is corrected for what the design alone
makes it miss (:func:`~ioc.assess.jackknife.sandwich_working_model`: a few groups carrying the excitation).

A failed figure or check makes the result's ``success`` false (``status`` "not-certified") and adds
one warning sentence with the figure and its tolerance; the result is still returned so that it
can be examined, and ``converged`` stays the solve's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..core.linalg import factor_lstsq, sym, vech, vech_size
from ..core.qr import qr_factor
from ..core.riccati import lqr, stable_gain
from ..equations.bellman import fixed_point_system
from ..equations.identifiability import CONDITION_NOTE
from ..equations.likelihood import identified_system, system_bias, system_least_squares
from ..errors import CertificateWarning, IOCError, PrecisionWarning, warning_text
from ..methods import get_method
from ..statistics.blocks import BlockFactors
from .instruments import system_instruments
from .jackknife import (
    DELETED_KINDS,
    STEP,
    Deletions,
    group_blocks,
    influence_covariance,
    metric_size,
    quadratic_test,
    regression_influences,
    sandwich_working_model,
)

__all__ = ["Certificate", "certify", "identified_system", "DEFAULT_LEVEL"]

#: The false-alarm rate per fit that the tolerances are set for (DESIGN §8 ``certificate_level``).
DEFAULT_LEVEL = 0.01
#: The quadrature error is estimated by a second rule's difference; its sign and size are trusted to within this factor.
QUAD_MARGIN = 2.0
_TINY = np.finfo(float).tiny
#: An iterative method's answer may sit this far (relative) from the convex reference's by its stopping
#: test alone; beyond it the two are different answers, not one answer twice.
ITERATION_SCATTER = 1e-6
#: The gate: a figure beyond this many times what one draw of the data's estimated noise does to it
#: is misfit, whatever the jackknife says (under a misfit the groups disagree and its error model
#: widens with it). The estimate sees a fraction of coloured or proportional noise; on well-specified
#: data the largest ratio measured was far below this (docs/design.md §4.5).
GROSS = 100.0
#: The errors-in-variables allowance (of the specification tests, and of the fit's figures) is the bias
#: that fresh noise of the estimated level adds; that estimate sees part of coloured or heavy-tailed
#: noise (measured 0.4–0.9 of AR(1) noise at φ = 0.9, 0.7–0.9 of Student t₃; docs/design.md §4.5),
#: so the bias, quadratic in the level, is trusted to within this factor.
EIV_MARGIN = 3.0
#: The system check compares a given system with the data's estimate corrected for its
#: errors-in-variables bias; what is left of that bias where the noise estimate is low (the
#: correction undershoots by ``1 - (estimated / true level)²``) is allowed for up to this many
#: times the correction: the same low estimate (down to 0.58 of the level) that ``EIV_MARGIN``
#: covers uncorrected. The stated precision holds the answer's move over that allowance.
SYSTEM_MARGIN = EIV_MARGIN - 1.0
#: The specification tests (regressions on the data alone: replicated over the same groups, without refits).
_SPECIFICATION = ("linear-policy", "utility-fit")
#: The figures that read the data alone, not the answer (the given system against the data's estimate, and the
#: specification tests): their floor is the arithmetic's, never the solver's accuracy, which bounds how far the
#: answer is from its own fixed point and so moves only the figures evaluated at the answer. An iteration's
#: noisy verification residual there (hippocampal: 0.3-0.6 at 1 %, times the conditioning) made a floor of
#: 10-30 on a linear-policy figure of 0.4, and the same data's misfit certified (docs/design.md §4.5).
_DATA_ONLY = _SPECIFICATION + ("system",)
#: The figures the gate applies to (those the re-noised statistics carry; the specification tests' is
#: the random part of their antithetic pair).
_GATED = ("gain", "utility", "fixed-point", "system")
#: Relative change of the cost under the data's own noise above which a result says it is imprecise.
PRECISION_WARN = 0.01
#: The largest factor by which the errors-in-variables move is extrapolated to the data's own bias
#: (:func:`_extrapolated_bias`): a move of half the answer or more has no finite extrapolation, and
#: the precision it gives (hundreds of times the answer) refuses the fit.
EIV_EXTRAPOLATION = 1e3
_EPS = np.finfo(float).eps
#: Iterative methods whose perturbed refit is compared with a convex reference's (the larger counts).
_SLOW_ITERATIONS = ("hippocampal",)
#: Efficient estimators (maximum likelihood): their figures' spread is the data's free estimates' alone.
#: An efficient answer is uncorrelated with its difference from any other consistent estimate
#: (Hausman), so ``var(figure) = var(free) - var(answer) <= var(free)``; a convex reference's moves
#: stand in for a less efficient answer, whose difference from the free estimate they understate.
_EFFICIENT = ("mle",)
#: Methods whose ``tol`` is no relative accuracy of the answer (mle's is a gain in log-likelihood): they
#: report the accuracy themselves (``extras["accuracy"]``).
_OWN_ACCURACY = ("mle",)
#: Methods that work from the statistics alone, so their solve can be repeated on perturbed statistics.
_REFIT = ("oneshot", "utility-ls", "sdp", "hippocampal")


@dataclass
class Certificate:
    """The certificate of one fit (see the module notes).

    Attributes
    ----------
    gain_error, gain_tolerance : float or None
        ``None`` when the implied gain cannot be computed (no system and no exploratory data).
    residual, residual_tolerance : float or None
        Of the worst equation family (largest ratio); ``None`` when no family applies.
    passed : bool
    family : str or None
        Which family gave ``residual``.
    checks : dict
        Every family's and every misspecification check's ``{"value", "tolerance", "passed"}``.
    notes : list of str
        How the tolerances were obtained (the reference method, skipped sources).
    """

    gain_error: float | None
    gain_tolerance: float | None
    residual: float | None
    residual_tolerance: float | None
    passed: bool
    family: str | None = None
    checks: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    #: Relative standard error of S and R under the data's noise and quadrature error (the jackknife's).
    precision: dict = field(default_factory=dict)
    #: The false-alarm rate per fit the tolerances are set for.
    level: float = DEFAULT_LEVEL
    #: Each tested figure's p-value (its excess over the quadrature bias and the floor, against the noise).
    p_values: dict = field(default_factory=dict)
    #: Elementwise standard errors of S and R behind ``precision`` (``"S"``, ``"R"``, and ``"df"``).
    standard_errors: dict = field(default_factory=dict)
    #: Where ``precision`` holds the system's own error (a system and probed data): ``"noise"``, the
    #: precision with the system held exact, and ``"source"``, ``"given"`` or ``"identified"``.
    system_precision: dict = field(default_factory=dict)
    #: The bias part of ``precision`` (``"S"``, ``"R"``: relative, as ``precision``): the quadrature
    #: correction's and the noise's errors-in-variables move, and a given system's allowance, that the
    #: precision adds in quadrature to the replicates' spread.
    precision_bias: dict = field(default_factory=dict)
    #: The factor by which ``precision`` is stated against the cost beneath the answer rather than its own size
    #: (``"S"``, ``"R"``; 1 where the noise moves neither): the extrapolated bias's share of the size and, for S,
    #: the size's own standard error (docs/design.md §4.5, *Noise that follows the signal*).
    precision_size: dict = field(default_factory=dict)
    #: The bias part elementwise (``"S"``, ``"R"``: signed matrices in the problem's units): the quadrature
    #: correction's move (times ``QUAD_MARGIN``) plus the noise's errors-in-variables move, without a given
    #: system's allowance. The 95 % intervals of a least-squares sandwich add its size (docs/design.md §8).
    bias: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The result JSON's ``certificate`` (docs/design.md §7, §8): its five keys and ``level``."""
        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {"gain_error": num(self.gain_error), "gain_tolerance": num(self.gain_tolerance),
                "residual": num(self.residual), "residual_tolerance": num(self.residual_tolerance),
                "passed": bool(self.passed), "level": float(self.level)}

    @property
    def worst_ratio(self) -> float | None:
        """The larger of ``figure / tolerance`` over the two figures (for tables)."""
        r = [a / b for a, b in ((self.gain_error, self.gain_tolerance), (self.residual, self.residual_tolerance))
             if a is not None and b is not None and b > 0]
        return max(r) if r else None

    def warnings(self) -> list:
        """One sentence per failed figure or check (:meth:`failures`), and the precision's when it is poor."""
        out = [warning_text(f, CertificateWarning) for f in self.failures()]
        worst = max(self.precision.values(), default=0.0)
        if worst > PRECISION_WARN:
            why = ""
            alone = self.system_precision.get("noise") or {}
            if alone and worst > 1.5 * max(alone.values(), default=0.0):
                why = (" with the system's own error: these data check the given A, B only to within their "
                       "estimate's bias, which moves the answer that much (held exact, the noise alone moves S by "
                       f"about {100 * alone['S']:.2g} %)" if self.system_precision.get("source") == "given" else
                       " with the identified system's own error (A, B estimated from the same noisy data)")
            out.append(warning_text(
                f"the data determine the cost only roughly: their noise and quadrature error move S by about "
                f"{100 * self.precision['S']:.2g} % and R by about {100 * self.precision['R']:.2g} % (one standard "
                f"error){why}; ask for uncertainty='bootstrap' for intervals, or record longer or better-excited "
                "data", PrecisionWarning))
        return out

    def failures(self) -> list:
        """One sentence per failed figure or check (what makes ``passed`` false)."""
        out = []
        if self.gain_error is not None and not self.gain_error <= self.gain_tolerance:
            out.append(f"certificate failed: the gain the returned cost implies differs from the expert's estimated "
                       f"gain by {self.gain_error:.3g} (relative), beyond the {self.gain_tolerance:.2g} that the "
                       "data's noise and quadrature error explain: the expert may not be optimal for any cost of "
                       "this form (a non-optimal or saturated controller, a delay, or a wrong system), or the "
                       "solve did not reach the optimum")
        if self.residual is not None and not self.residual <= self.residual_tolerance:
            what = {"fixed-point": "the window equations at the expert's gain",
                    "utility": "the measured utility"}.get(self.family, self.family)
            out.append(f"certificate failed: the residual of {what} is {self.residual:.3g} (relative), beyond the "
                       f"{self.residual_tolerance:.2g} that the data's noise and quadrature error explain")
        for name, c in self.checks.items():
            if name in _FAMILIES or c.get("passed", True):
                continue
            out.append(c["message"])
        return out


_FAMILIES = ("fixed-point", "utility")


# --------------------------------------------------------------------------------------------
# the implied gain
# --------------------------------------------------------------------------------------------

def _implied_gain(problem, stats, S, R, K_hat, N=None):
    """``K(S, R, N)``: Riccati on the given system, else on the system the data identify."""

    system = problem.system
    if system is None:
        # the identified (A, B): policy evaluation on the same windows is an errors-in-variables
        # regression, far less precise under noise (design §4.5)
        system = identified_system(stats) if stats is not None and stats.has_probe else None
        if system is None:
            return None
    try:
        return lqr(system, S, R, N=N)[0] if N is not None and np.any(N) else stable_gain(system, S, R)
    except IOCError:
        return None


# --------------------------------------------------------------------------------------------
# the perturbed fits
# --------------------------------------------------------------------------------------------

def reference(problem, spec, S, R, allow_self: bool = True):
    """The method repeated on perturbed statistics: the method itself when it works from the
    statistics alone (started at its answer where it takes a start), else a convex method on the
    same data path."""

    if allow_self and spec.name in _REFIT:
        opts = dict(problem.options)
        if {"S0", "R0"} <= set(opts):  # a perturbed fit starts where the fit ended: a few steps
            opts.update(S0=S, R0=R)
        if _cross_fitted(problem, spec):
            opts["cross"] = True
        return spec, opts
    st = problem.statistics()
    if st.has_probe and not spec.model_based:  # the same window moments (and quadrature) as the method
        name = "oneshot"
    elif problem.system is not None:
        name = "sdp"
    elif st.utility_count:
        name = "utility-ls"
    else:
        return None, None
    ref = get_method(name)
    keep = {o.name for o in ref.options}
    opts = ref.validate({k: v for k, v in problem.options.items() if k in keep and v is not None
                         and k in ("window", "normalize", "R_fixed", "gain_estimator", "cross")})
    if _cross_fitted(problem, spec) and not ref.model_based:
        opts["cross"] = True
    return ref, opts


def _cross_fitted(problem, spec) -> bool:
    """Whether the problem is a model-free cross-term fit's, seen through ``w = u + R⁻¹N'x`` (pipeline's mapping).

    Its refits then fit ``N`` again (in those coordinates, about zero at the answer): held fixed at the
    answer's, the replicates missed ``N``'s own error, and 4 of 20 well-specified model-free fits failed
    the gain figure at level 0.01. A model-based fit keeps ``N`` fixed: on a given system a free ``N``
    meets the gain exactly, so refits that fit it again leave the gain figure at the solver's rounding
    (the trajectory fit, whose reference is sdp, then failed 20 of 20), and with it fixed none of 20 failed.
    """
    return bool(problem.options.get("cross_fitted")) and not spec.model_based


def _refit(problem, spec, options, stats, system=None, ranks=None, full=False, seen=None):
    """``(S, R)`` of the method on ``stats`` instead of the data's own statistics (None if it refuses).

    ``system``, when given, replaces the problem's (a refit on a moved ``[A B]``). A refit with a
    cross term gives ``(S, R, N)``. ``ranks``: the rank decisions of the fit repeated (``extras["ranks"]``,
    :class:`ioc.methods.problem.Problem`), which the refit takes. ``full``: the result itself. ``seen``:
    ``problem.with_statistics(stats)`` made before (what it computed, the gain first, is not computed again).
    """
    derived = problem.with_statistics(stats) if seen is None else seen
    if system is not None:
        derived = replace(derived, system=system)
    try:
        # S, R read alone
        res = replace(derived, answer_only=True, ranks=ranks).solve_with(spec, options)
    except (IOCError, np.linalg.LinAlgError, ValueError):
        return None
    if full:
        return res
    if options.get("cross") and res.N is not None:
        return res.S, res.R, res.N
    return res.S, res.R


# --------------------------------------------------------------------------------------------
# the certificate
# --------------------------------------------------------------------------------------------

def _answers(problem, spec, S, R, ranks=None):
    """``answer(stats, system=None) -> (S', R')``: the fit repeated on other statistics (and, where
    given, another system); None where refused.

    The method itself where it works from the statistics alone and is cheap; else a convex
    reference on the same data path, whose change is added to the method's answer (a delta).
    Every refit takes the rank decisions of the fit it repeats (``ranks``, the fit's own; for a
    reference, those of its fit on the data's statistics): the same identifiable directions.
    """
    ref, opts = reference(problem, spec, S, R, allow_self=spec.name not in _SLOW_ITERATIONS)
    if ref is None:
        return None, None, None
    cross = _cross_fitted(problem, spec) and not ref.model_based
    if ref is spec and not cross:
        def own(st, system=None, seen=None):
            return _refit(problem, spec, opts, st, system, ranks, seen=seen)

        return own, spec, None
    res = _refit(problem, ref, opts, problem.statistics(), full=True)
    if res is None:
        return None, ref, None
    base = (res.S, res.R, res.N) if opts.get("cross") and res.N is not None else (res.S, res.R)
    ranks = res.extras.get("ranks")

    def answer(st, system=None, seen=None):  # the reference's change added to the answer (N: zero at the answer)
        SR = _refit(problem, ref, opts, st, system, ranks, seen=seen)
        if SR is None:
            return None
        moved = (S + SR[0] - base[0], R + SR[1] - base[1])
        return moved + (SR[2] - base[2],) if cross and len(SR) == 3 and len(base) == 3 else moved

    return answer, ref, (base if ref is not spec else None)


def _own_deletions(problem, result, spec, stats, index, notes):
    """The method's own deleted-group answers (``spec.deleted``), where it has them; else None.

    A convex reference's changes added to the answer follow the reference's estimator: where the
    method's answer is another estimator (the trajectory fit's), the figures' replicates then miss
    the two estimators' difference, and the gain figure failed 1 of 20 and 1 of 12 well-specified
    digital F-16 fits that sdp passed on the same data.
    """
    if spec.deleted is None or stats.block_first_sample is None or problem.dataset is None:
        return None
    samples = stats.block_samples([tr.k for tr in problem.dataset])
    try:
        return spec.deleted(problem, result, [np.concatenate([samples[b] for b in idx]) for idx in index], 1.0 - STEP)
    except IOCError as exc:
        notes.append(f"the fit's own linearisation is not available ({' '.join(str(exc).split())}): the reference's "
                     "changes stand in for its deleted-group answers")
        return None


class _Figures:
    """The figure vectors of the certificate at one set of statistics (see the module notes)."""

    def __init__(self, problem, spec, stats, S, R, K_hat):
        self.problem, self.spec = problem, spec
        m, n = K_hat.shape
        self.n, self.m = n, m
        self.scale_K = max(np.linalg.norm(K_hat), _TINY)
        #: the size of each figure's parameter vector (its metric's floor is relative to it)
        self.magnitude = {"gain": 1.0, "fixed-point": 1.0, "linear-policy": 1.0, "utility-fit": 1.0,
                          "utility": float(np.linalg.norm(np.concatenate([vech(S), vech(R)]))),
                          "system": float(np.linalg.norm(np.hstack([problem.system.A, problem.system.B])))
                          if problem.system is not None else 1.0}
        base = self.evaluate(stats, K_hat, S, R, first=True)
        self.base = base

    def metric(self, name):
        """The metric of figure ``name`` (None: the identity), as the base evaluation left it."""
        where = {"fixed-point": "fp", "utility": "util", "system": "sys", "linear-policy": "policy",
                 "utility-fit": "utility_fit"}.get(name)
        return None if where is None else getattr(self, where)[0]

    def utility_fit_split(self):
        """``(base, extra)`` columns of the utility-fit regression: a fit with a cross term has x⊗u in its model,
        so only the linear terms test its form."""
        n, m = self.n, self.m
        cross = n * m if self.problem.options.get("cross_fitted") else 0
        return vech_size(n) + vech_size(m) + cross, n * m + n + m - cross

    def specification(self, st, first=False, names=_SPECIFICATION):
        """The specification tests' vectors at statistics ``st`` (they do not depend on the answer)."""
        out = {}
        n, m = self.n, self.m
        if "linear-policy" in names and st.policy is not None and self.problem.options.get("gain") is None:
            spec_fig = _specification(st.policy, n, n + m, m)
            if spec_fig is not None:
                out["linear-policy"] = spec_fig[0]
                if first:
                    self.policy = spec_fig[1:]
        if "utility-fit" in names and st.specification is not None and st.utility_count:
            spec_fig = _specification(st.specification, *self.utility_fit_split(), 1)
            if spec_fig is not None:
                out["utility-fit"] = spec_fig[0]
                if first:
                    self.utility_fit = spec_fig[1:]
        return out

    def evaluate(self, st, K, S, R, N=None, first=False):
        """``{name: vector}`` at statistics ``st``, gain ``K`` and cost ``(S, R)`` (with a cross term ``N``)."""
        out = {}
        S, R = sym(S), sym(R)
        Ki = _implied_gain(self.problem, st, S, R, K, N)
        if Ki is not None:
            out["gain"] = (Ki - K).ravel() / self.scale_K
        elif first:
            self.no_gain = True
        if st is None:
            return out
        theta = np.concatenate([vech(S), vech(R)])
        # with utility measured its family and the gain say what the fixed-point rows would (their
        # least-squares direction is biased by the noise in the window integrals)
        if not self.spec.model_based and "fixed-point" in self.spec.equations and not st.utility_count:
            G, Msr = _fixed_point_metric(st.windows.total, K, st.discrete)
            lam, V = np.linalg.eigh(G)
            u = theta / max(np.linalg.norm(theta), _TINY)
            uf = V[:, 0] * np.sign(V[:, 0] @ u or 1.0)
            out["fixed-point"] = u - uf
            if first:
                self.fp = (G - lam[0] * np.eye(G.shape[0]), lam[0], float(np.linalg.norm(Msr @ u)), u)
        if st.utility_count:
            Ru = st.utility.total
            if _cross_fitted(self.problem, self.spec) and st.specification is not None:
                # the cross-term model's utility rows (N: zero at the answer)
                Ru = st.cross_utility_rows()
                theta = np.concatenate([theta, np.zeros(self.n * self.m) if N is None else np.ravel(N)])
            A, xi = Ru[:, :-1], -Ru[:, -1]
            a = A @ theta
            c = float(a @ xi / max(a @ a, _TINY))
            free = factor_lstsq(A, xi)
            out["utility"] = c * theta - free
            if first:
                self.util = (A.T @ A, float(np.linalg.norm(A @ free - xi)), max(float(np.linalg.norm(xi)), _TINY), c)
        if first:
            out.update(self.specification(st, first=True))
        system = self.problem.system
        if system is not None and st.linear.size and np.any(st.linear):
            n, m = self.n, self.m
            Rl = st.linear
            Ad = system.A - np.eye(n) if st.discrete else system.A
            given = np.vstack([Ad.T, system.B.T])
            free = factor_lstsq(Rl[:, :n + m], Rl[:, n + m:])
            out["system"] = (given - free).ravel(order="F")
            if first:
                X = Rl[:, :n + m]
                self.sys = (np.kron(np.eye(n), X.T @ X), float(np.linalg.norm(X @ free - Rl[:, n + m:])),
                            max(float(np.linalg.norm(Rl[:, n + m:])), _TINY))
        return out


def _disagreeing_entries(d, se, n: int, m: int, count: int = 3) -> str:
    """The ``count`` entries of ``[A B]`` whose given value is most standard errors from the data's estimate.

    ``d`` is the system figure's vector (given minus estimated ``[A' ; B']``, column-major, ``A - I`` in
    discrete time) and ``se`` its jackknife standard errors. Where the data show no noise (a standard
    error below 1e-9 of the difference) the entry is named without a ratio to round-off.
    """
    d, se = np.asarray(d, float), np.asarray(se, float)
    noiseless = (d != 0) & (se <= 1e-9 * np.abs(d))
    z = np.where(noiseless, np.inf, np.abs(d) / np.maximum(se, _TINY))
    order = np.lexsort((-np.abs(d), -z))[:count]  # most standard errors first, then the largest difference
    out = []
    for i in order:
        col, row = divmod(int(i), n + m)  # given[row, col]: A[col, row] for row < n, else B[col, row - n]
        name = f"A[{col},{row}]" if row < n else f"B[{col},{row - n}]"
        if noiseless[i]:
            out.append(f"{name} (the data show no noise there to explain the difference)")
        elif se[i] == 0:  # no difference and no spread
            out.append(f"{name} (as the data's estimate)")
        else:
            out.append(f"{name} ({d[i] / se[i]:+.1f} standard errors)")
    return ", ".join(out)


def _specification(factor, base: int, extra: int, targets: int):
    """``(β, metric, residual, size)`` of a specification test on the factor of ``[base, extra, targets]``.

    ``β`` (flattened column-major) are the extra regressors' coefficients once the base ones are
    profiled out; ``β' metric β`` is the residual sum of squares they remove (the F-test's
    numerator). None when the extra columns carry nothing (e.g. no probe and a flat state).
    """
    Rt = factor.total
    if Rt.shape[0] == 0:
        return None
    # the triangular factor's lower-right blocks are the profiled problem (Householder order); the statistics'
    # factors are triangular already (a QR of one leaves it as it is: every reflector is the identity)
    triangular = Rt.shape[0] <= Rt.shape[1] and not np.any(np.tril(Rt, -1)) and np.all(np.diagonal(Rt) >= 0)
    full = Rt if triangular else qr_factor(Rt, Rt.shape[1])
    Ree = full[base:base + extra, base:base + extra]
    Rey = full[base:base + extra, base + extra:]
    if not np.any(Ree):
        return None
    beta = np.linalg.lstsq(Ree, Rey, rcond=1e-12)[0]
    metric = np.kron(np.eye(targets), Ree.T @ Ree)
    size = max(float(np.linalg.norm(Rt[:, base + extra:])), _TINY)
    residual = float(np.linalg.norm(full[base + extra:, base + extra:]))
    return beta.ravel(order="F"), metric, residual, size


def _contrast_spread(problem, spec, stats, base) -> dict:
    """``{figure: (cov, df)}``: the null spread of the figures that contrast the answer with a free regression.

    The utility figure ``cθ - θ_free`` is a Hausman contrast: where the answer is consistent, it is at least
    as efficient as the utility rows' own least squares, which it reads with more equations (the optimality
    conditions, the windows), and then ``var(cθ - θ_free) = var(θ_free) - var(cθ) <= var(θ_free)``. So the
    free regression's own group influences (HC2, as the utility-fit test's) bound its spread, and they do
    not move with the answer. The deleted-group refits do: where the expert is not optimal for any cost the
    utility explains, the answer moves across groups as the misfit does (sdp's, 50-140 times the free
    regression's on a digital expert 30 % off its LQR gain at 0.2 % noise), and the jackknife of the contrast
    widened the test meant to find it (design §4.5, *The utility figure as a Hausman contrast*). Only for a
    model-based answer on a given system: the optimality conditions it reads beside the utility rows carry no
    noise but the expert gain's. A model-free answer's windows carry the state noise on both sides, and it
    can be less efficient than the utility rows alone: for an expert that feeds back its measured states the
    utility rows are exact, and oneshot failed the free spread on well-specified data. Nor for the data's own
    system estimate (``system="identify"``) on noisy data, whose noise enters the optimality conditions (on
    noise-free data the true system is that estimate, to rounding, and the test holds). Not for a cross-term fit
    (its utility rows are the specification factor's) nor for ``mle`` (its spread is the free estimates' already).
    """
    if stats is None or "utility" not in base or not stats.utility_count or not spec.model_based \
            or problem.system is None or _cross_fitted(problem, spec) or spec.name in _EFFICIENT \
            or (_system_is_estimate(problem, stats) and _noisy(problem, stats)):  # its noise is in those conditions
        return {}
    index, stratum = group_blocks(stats)
    p = stats.utility.total.shape[1] - 1
    rows = regression_influences(stats.utility, index, 0, p, 1)
    if rows is None:
        return {}
    cov, df = influence_covariance(rows, stratum)
    return {"utility": (cov, df)} if df >= 1 else {}


def _hausman(d, cov, df, free, share, metric, bias, floor):
    """:func:`quadratic_test` of ``d`` against the smaller of two tolerances, each at half the share (Bonferroni).

    One is the deleted-group refits' spread ``cov`` (``df`` dof), the sharper where the model holds (the
    answer and the free regression move together); the other the free regression's own spread ``free``
    (``(cov, df)``), which a misfit does not widen (:func:`_contrast_spread`). The figure fails beyond the
    narrower; at ``share / 2`` each, the false-alarm rate stays within ``share``.
    """
    half = 0.5 * share
    a = quadratic_test(d, cov, df, half, metric, bias, floor)
    b = quadratic_test(d, free[0], free[1], half, metric, bias, floor)
    narrow = a if a.tolerance <= b.tolerance else b
    return replace(narrow, p_value=min(1.0, 2.0 * min(a.p_value, b.p_value)))


def _fixed_point_metric(Rf, K, discrete):
    """``(G, M_sr)``: the fixed-point rows at ``K`` with the kernel profiled out, as a Gram in ``(vech S, vech R)``."""
    m, n = K.shape
    pn, pm = vech_size(n), vech_size(m)
    M = Rf @ fixed_point_system(K, discrete)
    idx_k = np.r_[0:pn, (2 * pn + pm + np.arange(pm if discrete else 0))]
    Msr = M[:, pn:2 * pn + pm]
    Q, _ = np.linalg.qr(M[:, idx_k])
    perp = Msr - Q @ (Q.T @ Msr)
    return perp.T @ perp, Msr


def _accuracy(accuracy: float, residual: float, noisy: bool, offset: dict) -> float:
    """How far the answer may be from its own fixed point, relative: the floor's share beyond rounding.

    A verified fixed-point residual counts, except on noisy data where the answer's offset from a convex
    reference's is measured: there the residual is mostly the data's misfit (hippocampal's at 1 % noise:
    0.2-0.6, times the conditioning), which the replicates already hold, and the offset is the answer's
    distance from the reference. Counted, it gave hippocampal a gain tolerance up to 18 times oneshot's on the
    same answer, one that moved with the fit's seed, and certified non-optimal experts oneshot flags.
    """
    if noisy and offset:
        return accuracy
    return max(accuracy, residual)


def certify(problem, result, spec, level: float = DEFAULT_LEVEL) -> Certificate:
    """The certificate of ``result`` (in the problem's scaled units) at false-alarm rate ``level``."""
    S, R = sym(np.asarray(result.S, float)), sym(np.asarray(result.R, float))
    notes, checks = [], {}
    # the solver's own stopping tolerance (an iteration's ``tol``), or the accuracy a method reports
    tol = 0.0 if spec.name in _OWN_ACCURACY else float(problem.options.get("tol") or 0.0)
    accuracy = max(float(result.extras.get("accuracy", 0.0)), tol)
    # an iteration that verifies its fixed point reports the residual it verified: on exact data its distance from
    # that fixed point, on noisy data mostly the data's misfit (see _accuracy)
    residual = float(result.diagnostics.get("fixed_point_residual") or 0.0)
    stats = problem.statistics() if problem.dataset is not None else None
    K_hat = problem.gain()
    m, n = K_hat.shape
    # floating-point floor: the gain regression's conditioning times the rounding unit
    if stats is not None:
        sv = np.linalg.svd(stats.gain.total[:, :n], compute_uv=False)
        cond = float(sv[0] / max(sv[-1], _TINY)) if sv.size else 1.0
    else:
        # the Riccati solve's: [A B] (A alone is singular for an integrator, whose LQR problem is fine)
        cond = float(np.linalg.cond(np.hstack([problem.system.A, problem.system.B]))) if problem.system is not None \
            else 1.0
    # the Riccati re-solve and the least squares each lose up to ~1e3·eps times the conditioning (design §4.5)
    # an iteration stopped at relative step ``tol`` is that far from its fixed point, amplified alike
    rounding = 1e3 * _EPS * np.sqrt(n * m) * max(cond, 1.0)

    figs = _Figures(problem, spec, stats, S, R, K_hat)
    base = figs.base
    # a given discrete-time system against the probe's instrumental-variable estimate, which carries no
    # errors-in-variables bias (design §4.5, *system*); None: the least squares' check with its allowance
    instruments = _instruments(problem, stats, K_hat) if "system" in base else None
    if getattr(figs, "no_gain", False):
        notes.append("the implied gain cannot be computed (no system and no exploratory data)")

    # the replicates: the fit with each group of blocks left out, and on the quadrature-corrected rows
    reps, strata, SRs = {k: [] for k in base}, [], []
    bias = {k: np.zeros_like(v) for k, v in base.items()}
    bias_SR = (np.zeros_like(S), np.zeros_like(R))
    offset = {}
    system_spread = deletions = policy_runs = None
    if stats is not None:
        answer, ref, ref_base = _answers(problem, spec, S, R, result.extras.get("ranks"))
        if answer is None:
            notes.append("no convex reference method applies to these data: the tolerances hold the arithmetic only")
        else:
            if ref is not spec:
                notes.append(f"the error model comes from the reference method {ref.name!r} (its change is added "
                             "to the answer)")
                if ref_base is not None:  # an iteration's stopping scatter: its figures' distance from the reference's
                    apart = figs.evaluate(stats, K_hat, *ref_base)
                    offset = {k: v - apart[k] for k, v in base.items() if k in apart}

            index, stratum = group_blocks(stats)
            own = _own_deletions(problem, result, spec, stats, index, notes) if ref is not spec else None
            refused = 0
            # a cross-term refit reads its utility rows from the specification factor: deleted too
            kinds = DELETED_KINDS + ("specification",) if _cross_fitted(problem, spec) else DELETED_KINDS
            if own is not None and "fixed-point" not in base and not _system_is_estimate(problem, stats):
                # no refit reads these runs (the fit's own deleted answers stand in): the figures read the gain,
                # utility and system rows alone, and the window rows, the widest (192 columns at n = 12), were
                # half the certificate's CPU as the batched QRs' padding
                kinds = tuple(k for k in kinds if k != "windows")
            if "linear-policy" in base:  # that test's replicates (below) from the same runs; no refit reads policy
                kinds += ("policy",)
            deletions = Deletions(stats, kinds, groups=index)
            # a refit from the statistics sees each group's utility rows down-weighted with their targets moved
            # by the group's leverage excess: the down-weighting alone is short by the group's leverage, which a
            # few groups carrying the excitation make large (noise proportional to the signal: sdp's precision at
            # 0.44 of its real error). The fit's own deletions are down-weighted samples, and the statistics
            # beside them must be the same
            leverage = {"utility": stats.utility.d - 1} if own is None and stats.utility_count else None
            # a fit that reads the utility rows beside other equations (sdp): their leverage in its own least
            # squares, lower than in the regression alone (which overstated sdp's white-noise precision 1.5×)
            design = spec.utility_design(problem, result) if leverage and ref is spec and spec.utility_design \
                else None
            runs = deletions.every(index, 1.0 - STEP, leverage, None if design is None else {"utility": design})
            if "policy" in deletions.parts:
                policy_runs = runs  # (policy rows down-weighted: that test keeps the plain sandwich, below)
            for g, (h, st) in enumerate(zip(stratum, runs)):
                seen = problem.with_statistics(st)  # its gain, computed once for the figures and the refit
                Kg = seen.gain()
                SR = answer(st, seen=seen) if own is None else own[g]
                if SR is None:
                    refused += 1
                    continue
                vals = figs.evaluate(st, Kg, *((S, R) if spec.name in _EFFICIENT else SR))
                vals.update({k: base[k] for k in _SPECIFICATION if k in base})  # their own replicates below
                if set(vals) != set(base):
                    refused += 1
                    continue
                for k in base:
                    reps[k].append((vals[k] - base[k]) / STEP)
                strata.append(h)
                SRs.append(SR)
            if refused:
                notes.append(f"{refused} of {len(index)} deleted-group refits were refused or had no figure; "
                             "the error model comes from the others")
            if np.any(stats.windows_quad) or np.any(stats.linear_quad):
                stq = stats.perturbed("quadrature")
                SRq = answer(stq)
                if SRq is not None:
                    vals = figs.evaluate(stq, K_hat, *SRq)
                    bias = {k: QUAD_MARGIN * (vals[k] - v) if k in vals else np.zeros_like(v) for k, v in base.items()}
                    bias_SR = (QUAD_MARGIN * (SRq[0] - S), QUAD_MARGIN * (SRq[1] - R))
            system_spread = _system_spread(problem, stats, answer, stratum, runs, S, R, instruments)
    strata = np.asarray(strata)
    # the specification tests need no refit: each group's influence on their regressions, over the same
    # contiguous groups (single blocks are correlated under coloured noise: per block, AR(1) at φ = 0.9 failed
    # them at p ~ 1e-3 on 5 of 7 datasets that groups pass)
    spec_reps, spec_strata = {k: [] for k in _SPECIFICATION if k in base}, []
    policy_design = None
    if stats is not None and spec_reps:
        index, spec_strata = group_blocks(stats)
        # the utility-fit test with the groups' leverage (HC2); the linear-policy test keeps the plain sandwich:
        # with HC2 it lost the saturated experts, whose misfit sits in the same high-leverage start, and
        # without it its p-values were near nominal (1 of 98 well-specified datasets below 0.0025)
        if "utility-fit" in spec_reps and stats.specification is not None:
            rows = regression_influences(stats.specification, index, *figs.utility_fit_split(), 1)
            spec_reps["utility-fit"] = [] if rows is None else list(rows)
        if "linear-policy" in spec_reps:
            if policy_runs is None:
                policy_runs = Deletions(stats, ("policy",), groups=index).every(index, 1.0 - STEP)
            vals = [figs.specification(st, names=("linear-policy",)).get("linear-policy") for st in policy_runs]
            if all(v is not None for v in vals):
                spec_reps["linear-policy"] = [(v - base["linear-policy"]) / STEP for v in vals]
            # the groups' sandwich of that test is short where a few groups carry the excitation (the start of a
            # decaying trajectory carries the cubes), and rests on fewer dof than the groups': both from the design
            # alone (jackknife.sandwich_working_model)
            policy_design = sandwich_working_model(stats.policy, index, spec_strata, n, n + m)
    spec_strata = np.asarray(spec_strata)
    contrast = _contrast_spread(problem, spec, stats, base)
    spec_effect = {}
    if stats is not None and spec_reps and stats.policy_renoised is not None:
        # errors in the regressors bias these regressions by about what as much noise again adds: the
        # mean change of an antithetic pair of fresh draws (their first-order, random parts cancel)
        pair = []
        for sign in ("renoised", "antithetic"):
            factors = {kind: BlockFactors(getattr(stats, kind).blocks, getattr(stats, f"{kind}_{sign}"),
                                          getattr(stats, kind).rows)
                       for kind in ("policy", "specification") if getattr(stats, f"{kind}_{sign}") is not None}
            pair.append(figs.specification(replace(stats, **factors)))
        for k in spec_reps:
            if all(k in vals for vals in pair):
                bias[k] = EIV_MARGIN * (0.5 * (pair[0][k] + pair[1][k]) - base[k])
                spec_effect[k] = 0.5 * (pair[0][k] - pair[1][k])  # one draw's random part: the gate's scale
    # fresh draws of the data's estimated noise: the draw the statistics hold and, where they hold it, its negation
    draws = {}
    if stats is not None and answer is not None:
        kinds = ("noise", "antithetic") if stats.windows_antithetic is not None else ("noise",)
        noise_gain = next(Kp for kind, _, Kp in problem.perturbations() if kind == "noise")
        for kind in kinds:
            draw = _fresh_draw(problem, stats.perturbed(kind), answer, figs, spec, S, R,
                               noise_gain if kind == "noise" else None)
            if draw is None:
                break
            draws[kind] = draw
    # one draw: a sanity gate against misfit the jackknife takes for noise
    effect = {}
    if "noise" in draws:
        effect = {k: draws["noise"][0][k] - v for k, v in base.items() if k in draws["noise"][0] and k in _GATED}
    # the errors-in-variables bias of the fit's own figures: the mean change under the antithetic pair
    # (their first-order parts cancel; the bias, quadratic in the noise, stays); it matters where the
    # data are long (the jackknife's spread shrinks, the bias does not)
    eiv, eiv_SR, eiv_size = {}, None, {}
    if len(draws) == 2:
        pairs = [(draws["noise"], draws["antithetic"])] + _further_pairs(problem, stats, answer, figs, spec, S, R)
        eiv = {k: np.mean([0.5 * (p[0][k] + m[0][k]) for p, m in pairs], axis=0) - v for k, v in base.items()
               if k in _GATED and all(k in p[0] and k in m[0] for p, m in pairs)}
        eiv_size = {k: _bias_size([0.5 * (p[0][k] + m[0][k]) - base[k] for p, m in pairs], figs.metric(k))
                    for k in eiv}
        eiv_SR = tuple(np.mean([0.5 * (p[1][i] + m[1][i]) for p, m in pairs], axis=0) - X
                       for i, X in enumerate((S, R)))

    noisy = bool(result.diagnostics.get("noise_compensated"))  # the method compensated the data's noise
    floor = rounding + _accuracy(accuracy, residual, noisy, offset) * max(cond, 1.0)
    # each figure is tested at level / (figures tested), so that the certificate fails at most at ``level``
    share = level / max(len(base), 1)
    tests = {}
    for k, d in base.items():
        iv = k == "system" and instruments is not None  # the instruments' figure, spread and metric
        own, where = (spec_reps[k], spec_strata) if k in spec_reps else (reps[k], strata)
        if iv:
            own, where, d = instruments.influences, instruments.strata, instruments.figure
        cov, df = (influence_covariance(np.array(own), where) if len(own) else (np.zeros((d.size, d.size)), 0))
        metric = instruments.metric if iv else figs.metric(k)
        # the floor in the metric's units: the figure's own size at relative rounding
        size = 1.0 if metric is None else float(np.sqrt(max(np.trace(metric), _TINY))) * figs.magnitude[k]
        scatter = min(metric_size(offset[k], metric), ITERATION_SCATTER * size) if k in offset else 0.0
        floor_k = rounding if k in _DATA_ONLY else floor  # (the same for every method fitting these data)
        # the fresh noise moves the least squares' system figure; the instruments' estimate carries no such bias
        allowance = EIV_MARGIN * eiv_size[k] if k in eiv and not iv else 0.0
        if k == "system" and k in eiv and not iv:
            # the data's estimate of [A B] is biased by their noise, by about what fresh noise adds (in
            # discrete time, one step at a time, as much as a file a few % off): the given system is compared
            # with the corrected estimate; the allowance keeps the margin for a low noise estimate
            d = d - eiv[k]
            allowance = SYSTEM_MARGIN * eiv_size[k]
        max_dof = None
        if k == "linear-policy" and policy_design is not None:
            cov, max_dof = cov / policy_design[0], policy_design[1]
        if k in contrast:  # a contrast with a free regression: against its null spread too (_contrast_spread)
            tests[k] = _hausman(d, cov, df, contrast[k], share, metric, bias[k], floor_k * size + scatter + allowance)
        else:
            tests[k] = quadratic_test(d, cov, df, share, metric, bias[k], floor_k * size + scatter + allowance,
                                      max_dof)
        if k == "system":
            system_d, system_se = d, np.sqrt(np.maximum(np.diag(cov), 0.0))  # each entry against its own spread
        if (k in effect or k in spec_effect) and not iv:
            gate = GROSS * metric_size(effect[k] if k in effect else spec_effect[k], metric) + tests[k].bias \
                + floor_k * size + scatter + allowance
            if gate < tests[k].tolerance:
                tests[k] = replace(tests[k], tolerance=gate)

    # the gain figure
    gain_err = gain_tol = None
    if "gain" in tests:
        gain_err, gain_tol = tests["gain"].value, tests["gain"].tolerance
    # the equation families: the residual at the answer, the smallest the family allows plus the test's excess
    fams = {}
    if "fixed-point" in tests:
        _, lam, scale, _u = figs.fp
        t = tests["fixed-point"]
        fams["fixed-point"] = (np.sqrt(max(lam, 0) + t.value ** 2) / max(scale, _TINY),
                               np.sqrt(max(lam, 0) + t.tolerance ** 2) / max(scale, _TINY))
    if "utility" in tests:
        _, least, size, c = figs.util
        t = tests["utility"]
        fams["utility"] = (np.hypot(least, t.value) / size, np.hypot(least, t.tolerance) / size)
        if c <= 0:
            checks["utility-sign"] = {"value": c, "tolerance": 0.0, "passed": False, "message":
                                      "the measured utility is not explained by any positive multiple of the "
                                      "returned cost (the best scale is not positive): the utility is "
                                      "inconsistent with the expert or negative"}
    residual = residual_tol = family = None
    for name, (v, t) in fams.items():
        checks[name] = {"value": float(v), "tolerance": float(t), "passed": bool(tests[name].passed),
                        "p_value": tests[name].p_value}
        if family is None or v / t > residual / residual_tol:
            residual, residual_tol, family = float(v), float(t), name
    if "system" in tests:
        _, least, size = figs.sys if instruments is None else (None, instruments.residual, instruments.size)
        t = tests["system"]
        value, tol = np.hypot(least, t.value) / size, np.hypot(least, t.tolerance) / size
        step = ("one-step" if instruments is None else f"{instruments.steps}-step") if stats.discrete else "window"
        worst = _disagreeing_entries(system_d, system_se, stats.n, stats.m)
        checks["system"] = {"value": float(value), "tolerance": float(tol), "passed": t.passed,
                            "p_value": t.p_value, "message": (
            f"the system does not match the data: the {step} prediction error under the given A, B is "
            f"{value:.3g} (relative), beyond the {tol:.2g} that noise and quadrature explain; the entries "
            f"furthest from the data's own {'least-squares' if instruments is None else 'instrumental-variable'} "
            f"estimate: {worst}; system='identify' (--system identify) "
            "fits with that estimate instead")}
    specification = {"linear-policy": ("policy", (
            "the expert's input is not a linear function of the state: the probe or cubes of the state explain "
            "{value:.3g} (relative) of it, beyond the {tol:.2g} that the data's noise explains (a delay, a "
            "saturated input or a non-linear controller?)")), "utility-fit": ("utility_fit", (
            "no quadratic cost explains the measured utility: cross terms x'Nu or linear terms (an operating "
            "point) explain {value:.3g} (relative) of it, beyond the {tol:.2g} that the data's noise explains"))}
    for name, (fig, why) in specification.items():
        if name not in tests:
            continue
        _, least, size = getattr(figs, fig)
        t = tests[name]
        value, tol = np.hypot(least, t.value) / size, np.hypot(least, t.tolerance) / size
        checks[name] = {"value": float(value), "tolerance": float(tol), "passed": t.passed, "p_value": t.p_value,
                        "message": why.format(value=value, tol=tol)}

    entries = {}
    sizes = None
    if eiv_SR is not None:  # the noise's bias is part of the error the precision states
        eiv_SR, sizes = _extrapolated_bias(eiv_SR, S, R, getattr(problem, "scaling", None))
        bias_SR = tuple(b + e for b, e in zip(bias_SR, eiv_SR))
    biased, moves, along = {}, {}, {}
    precision = _precision(S, R, SRs, strata, bias_SR, stats, entries, parts=biased, moves=moves, along=along)
    system_precision = {}
    if system_spread is not None:  # the system is known only as well as these data check it (design §4.5)
        sys_reps, sys_strata, sys_moved = system_spread
        sys_entries, sys_biased = {}, {}
        joint = _precision(S, R, SRs if sys_reps is None else sys_reps, strata if sys_reps is None else sys_strata,
                           bias_SR, stats, sys_entries, sys_moved, sys_biased)
        if joint:
            system_precision = {"noise": precision, "source": "given" if sys_reps is None else "identified"}
            precision, entries, biased = joint, sys_entries, sys_biased
    restart = _restart(problem, result, spec, S, R) if stats is not None else None
    if restart is not None:  # a nonconvex solve stopped short moves on when restarted at its answer
        for key, X, Y in zip("SR", (S, R), restart):
            moved = float(np.linalg.norm(Y - X) / max(np.linalg.norm(X), _TINY))
            precision[key] = float(np.hypot(precision.get(key, 0.0), moved))
    if "free_cost" in result.extras:  # a constrained answer is no more precise than the constraints' move
        for key, X, F in zip("SR", (S, R), result.extras["free_cost"]):
            moved = float(np.linalg.norm(np.asarray(F) - X) / max(np.linalg.norm(X), _TINY))
            precision[key] = max(precision.get(key, 0.0), moved)
    if "fisher" in result.extras:  # an efficient answer is no more precise than its own information says
        for key, X in (("S", S), ("R", R)):
            sd = np.asarray(result.extras["fisher"][key], float)
            precision[key] = max(precision.get(key, 0.0), float(np.linalg.norm(sd) / max(np.linalg.norm(X), _TINY)))
            if key in entries:
                entries[key] = np.maximum(entries[key], sd)
    raw = dict(precision)
    if sizes is not None:  # relative to the cost without its bias: the answer's own size holds that bias
        for part in (precision, system_precision.get("noise", {})):
            for key, size in sizes.items():
                if key in part:
                    part[key] *= size
    for part in (precision, system_precision.get("noise", {})):  # the size the data's noise leaves (S only)
        _size_determined(part, along)
    if "likelihood" in result.extras and problem.dataset is not None:
        checks["likelihood-fit"] = _likelihood_fit(result.extras["likelihood"], level)
    passed = ((gain_err is None or gain_err <= gain_tol) and (residual is None or residual <= residual_tol)
              and all(c["passed"] for c in checks.values()))
    cert = Certificate(gain_err, gain_tol, residual, residual_tol, bool(passed), family, checks, notes, precision,
                       level=float(level))
    cert.p_values = {k: t.p_value for k, t in tests.items()}
    cert.system_precision = system_precision
    cert.standard_errors = entries
    cert.precision_bias = biased
    cert.precision_size = {k: precision[k] / raw[k] for k in raw if k in precision and raw[k] > 0}
    cert.bias = moves
    return cert


#: Standard error of a channel's robust residual level over the white noise of its differences, times √N:
#: 1.3 for white noise, 2.5 for white noise whose level follows a signal through zero (300 draws of 201
#: samples each; docs/design.md §3.8).
LIKELIHOOD_SE = 2.0
#: Allowance for a misfit too small to matter: a tenth of the noise level (the answer it biases is
#: far inside its own precision).
LIKELIHOOD_MARGIN = 0.1
#: Residual level (relative to a channel's RMS) that the exact closed loop's interpolated probe explains.
MODEL_ACCURACY = 1e-6


def _likelihood_fit(fit: dict, level: float) -> dict:
    """The goodness of fit of a likelihood's residuals: each channel's level against the noise in it.

    A well-specified model leaves residuals that are noise; a cost of another form, a wrong system or
    a non-linear expert leaves a misfit besides, smooth on the sampling scale. Each channel's robust
    residual level is tested against the noise its divided differences show
    (:func:`ioc.methods.mle.residual_levels`: heavy tails and a level that follows the signal move both
    alike), the worst channel's ratio at ``level`` (Bonferroni over the channels). Noise correlated
    between samples is outside this likelihood's model, and fails the test as a misfit does.
    """
    from ..core.distributions import normal_quantile

    sizes = np.asarray(fit["sizes"], float)
    # the model's own accuracy (the probe's cubic between samples, O(h⁴): about 1e-8 of a channel) is no misfit
    floor = MODEL_ACCURACY * np.asarray(fit["rms"], float)
    ratio = np.asarray(fit["robust"], float) / np.maximum(np.asarray(fit["white"], float), np.maximum(floor, _TINY))
    z = float(normal_quantile(1.0 - level / max(ratio.size, 1)))
    tol = 1.0 + z * LIKELIHOOD_SE / np.sqrt(sizes) + LIKELIHOOD_MARGIN
    worst = int(np.argmax(ratio / tol))
    value, bound = float(ratio[worst]), float(tol[worst])
    return {"value": value, "tolerance": bound, "passed": bool(value <= bound),
            "message": f"the likelihood's residuals do not fit the data's noise: channel {worst} (of "
                       f"{ratio.size}, per trajectory: the states, the inputs, the utility) is left at {value:.3g} "
                       f"times the noise in it, beyond the {bound:.3g} that noise explains: a misfit smooth on the "
                       "sampling scale (a wrong system, a non-linear or non-optimal expert, or a cost of another "
                       "form?) or noise correlated between samples, which this likelihood does not model"}


def _restart(problem, result, spec, S, R):
    """``(S', R')`` of a method on the raw samples re-solved from its own answer (None where not applicable).

    Where the method moves its answer on by its own linearisation (``spec.restart``), that step stands
    in for the re-solve (the trajectory fit: IPOPT's set-up and solve cost more than the rest of the
    certificate); where that does not apply, the method is solved again from its answer.
    """
    if spec.name in _REFIT or not {"S0", "R0"} <= set(problem.options):
        return None
    if spec.restart is not None:
        try:
            return tuple(sym(np.asarray(X, float)) for X in spec.restart(problem, result))
        except (IOCError, np.linalg.LinAlgError):
            pass  # re-solved below
    opts = dict(problem.options, S0=S, R0=R)
    if "warm_start" in opts:
        opts["warm_start"] = None
    default = {o.name: o.default for o in spec.options}
    if "ipopt_options" in opts:  # restarted under the method's own stopping test, not a relaxed one
        opts["ipopt_options"] = default.get("ipopt_options")
    try:  # S and R alone are read (a solver may leave out what only its result reports)
        res = replace(problem, answer_only=True).solve_with(spec, opts)
    except (IOCError, np.linalg.LinAlgError, ValueError):
        return None
    return sym(res.S), sym(res.R)


def _noisy(problem, stats) -> bool:
    """Whether the data's noise is above rounding (:meth:`~ioc.statistics.noise.NoiseModel.above_rounding`; True
    where it cannot be told: no noise model, or the data not in memory)."""
    noise = getattr(stats, "noise", None)
    return noise is None or problem.dataset is None or noise.above_rounding(problem.dataset)


def _system_is_estimate(problem, stats, free=None, bias=None) -> bool:
    """Whether the given system is the data's own ``[A B]`` estimate (``system="identify"``, design §4.5).

    Its spread is then the answer's, from refits on the deleted-group statistics (:func:`_system_spread`).
    ``free`` and ``bias``: the window rows' least squares and its bias (:func:`system_bias`), when known.
    """
    system = problem.system
    if system is None or stats is None or not stats.linear.size or not np.any(stats.linear):
        return False
    n, m = stats.n, stats.m
    free = system_least_squares(stats.linear, n, m) if free is None else free
    bias = system_bias(stats) if bias is None else bias
    given = np.vstack([(system.A - np.eye(n) if stats.discrete else system.A).T, system.B.T])
    return bool(np.allclose(given, free if bias is None else free - bias, rtol=1e-10, atol=0.0))


def _instruments(problem, stats, K_hat):
    """The given discrete-time system's instrumental-variable check (:mod:`ioc.assess.instruments`), or None.

    None in continuous time (the windows average the least squares' bias away), for the data's own
    estimate (``system="identify"``: its spread is the answer's, below), without the samples in memory
    or a probe, and where the instruments are weak (a first stage below ``instruments.STRONG``, or a cross-moment
    that some one group holds alone).
    """
    if stats is None or not stats.discrete or problem.system is None or problem.dataset is None \
            or _system_is_estimate(problem, stats):
        return None
    return system_instruments(problem.dataset, problem.system, K_hat)


def _system_spread(problem, stats, answer, stratum, runs, S, R, instruments=None):
    """``(replicates, strata, biased)``: the answer as the data's own ``[A B]`` estimate errs, or None.

    The window rows' least-squares ``[A B]`` carries an errors-in-variables bias (noise on both
    sides of ``δx = A Ix + B Iu``; in discrete time, one step at a time, it is of the order of the
    dynamics themselves at 1 % noise). The system check corrects for it and allows
    :data:`SYSTEM_MARGIN` times the correction for what is left, so a given system that far off
    passes: ``biased`` is the fit on the system moved by that allowance (the bias is the mean change
    of the estimate under the antithetic pair of fresh noise draws); for an identified system, by
    the bias itself. Where the check is the probe's instrumental-variable estimate (``instruments``,
    :mod:`ioc.assess.instruments`), which has no such bias, ``biased`` is the fit on that estimate:
    to first order the answer's error from a given system's error inside the check, plus one draw of
    what the estimate's own spread does to it.

    A system the data identified (``system="identify"``) also carries the estimate's spread:
    ``replicates`` (None for a given system) are then the fit on each group's deleted-group statistics
    ``runs`` (the precision's), and on the system moved by what that deletion does to the
    estimate (the first-order jackknife of the estimate carried into the answer). None without a
    system or where the window rows do not determine ``[A B]`` (no exploratory data).
    """
    system = problem.system
    if system is None or not stats.linear.size or not np.any(stats.linear) or identified_system(stats) is None:
        return None
    n, m = stats.n, stats.m

    def estimate(st):  # [A' ; B'] (A - I in discrete time)
        return system_least_squares(st.linear, n, m)

    def moved(delta):  # the system with ``[A' ; B']`` changed by ``delta``
        return type(system)(system.A + delta[:n].T, system.B + delta[n:].T, system.dt)

    free = estimate(stats)
    bias = system_bias(stats)
    reps = strata = None
    if _system_is_estimate(problem, stats, free, bias):  # the data's own estimate: its spread is the answer's
        reps, strata = [], []
        for st, h in zip(runs, stratum):
            SR = answer(st, moved(estimate(st) - free))
            if SR is not None:
                reps.append(SR)
                strata.append(h)
        if len(reps) < 2:
            reps = strata = None
    biased = None
    if reps is None and instruments is not None:
        # the system at the instruments' estimate: the given one moved by minus the check's figure
        delta = -instruments.figure.reshape(n + m, n, order="F")
        biased = answer(stats, moved(delta)) if np.any(delta) else None
    elif bias is not None:
        # an identified system is corrected by the bias estimate, whose own error (the fresh noise is white
        # at the estimated level: coloured or proportional noise bias it otherwise) may be as large; a
        # given one passes the check up to the allowance
        margin = 1.0 if reps is not None else SYSTEM_MARGIN
        biased = answer(stats, moved(margin * bias)) if np.any(bias) else None
    if reps is None and biased is None:
        return None
    return reps, (None if strata is None else np.asarray(strata)), biased


#: Antithetic pairs of fresh draws whose mean move is the errors-in-variables bias where some of the data's noise
#: follows the signal (``NoiseModel.follow``; one pair elsewhere): fresh noise that follows the signal sits on
#: the few samples where the signal is, and one pair's second-order random part moved oneshot's gain tolerance by
#: up to 37 % with the seed (docs/design.md §4.5).
FOLLOW_PAIRS = 4
#: The seed offset of each further pair's statistics (beyond any seed a user gives: their streams stay apart).
_PAIR_SEED = 1 << 40


def _further_pairs(problem, stats, answer, figs, spec, S, R) -> list:
    """``[(plus, minus)]``: the further antithetic pairs (:data:`FOLLOW_PAIRS`), each ``(figures, (S', R'))`` as
    ``certify``'s first, from the statistics with other fresh draws (the data's factors the same);
    empty where the data's noise is white (no share follows the signal, or none above
    :data:`~ioc.statistics.noise.FOLLOW_FLOOR`) or the data are not in memory."""
    noise = getattr(stats, "noise", None)
    if (noise is None or problem.dataset is None or stats.windows_antithetic is None
            or not noise.follows_signal(problem.dataset)):  # noise-free data: their rounding follows the signal
        return []
    from ..statistics.blocks import perturbed_totals

    out = []
    for k in range(1, FOLLOW_PAIRS):
        # only the draw's totals are built: the data's rows, blocks and noise factors are the fit's (the first
        # pair's refits read those too); recomputed, they were two thirds of these pairs' CPU
        other = replace(stats, **perturbed_totals(problem.dataset, problem.window, seed=int(problem.seed)
                                                  + k * _PAIR_SEED, noise=stats.noise, hold=problem.hold))
        pair = tuple(_fresh_draw(problem, other.perturbed(kind), answer, figs, spec, S, R)
                     for kind in ("noise", "antithetic"))
        if None in pair:
            return out
        out.append(pair)
    return out


def _fresh_draw(problem, st, answer, figs, spec, S, R, gain=None):
    """``(figures, (S', R'))`` on the statistics ``st`` of a fresh noise draw, or None where the refit fails.

    ``gain``: the expert's gain under that draw where the problem already holds it (else estimated from ``st``);
    an efficient method's figures are taken at the answer itself, the others' at the refit.
    """
    SRp = answer(st)
    if SRp is None:
        return None
    Kp = problem.with_statistics(st).gain() if gain is None else gain
    return figs.evaluate(st, Kp, *((S, R) if spec.name in _EFFICIENT else SRp)), SRp


#: The answer's size must stand this many of its standard errors (along its own direction) clear of zero:
#: closer, the data cannot tell the cost from one a fraction of its size, and no relative precision holds.
SIZE_CLEARANCE = 2.0


def _bias_size(moves, metric=None) -> float:
    """The size of the bias whose estimates are ``moves`` (one per antithetic pair), in the ``metric``.

    The mean's size overstates it by the pairs' own random part: ``E‖m̄‖² = ‖b‖² + tr(WΣ)/P`` over ``P``
    pairs of covariance ``Σ``. So with more than one pair, the size is ``√(‖m̄‖² - tr(WΣ̂)/P)`` (at least 0),
    ``Σ̂`` the pairs' sample covariance: the margin on a test's bias (:data:`EIV_MARGIN`, for a low noise
    estimate) then multiplies the bias, not the random part (which had widened the gain test of an expert
    30 % off an LQR gain past its misfit). With one pair (white noise), the mean's size as it was.
    """
    D = np.array([np.ravel(v) for v in moves])
    size = metric_size(D.mean(axis=0), metric)
    if D.shape[0] < 2:
        return size
    E = D - D.mean(axis=0)
    spread = sum(metric_size(e, metric) ** 2 for e in E) / (D.shape[0] - 1) / D.shape[0]
    return float(np.sqrt(max(size * size - spread, 0.0)))


def _size_determined(precision: dict, along: dict) -> None:
    """State each matrix's precision relative to the smallest size within one standard error of its own.

    A relative precision divides by the answer's size; where the error lies along the answer itself
    (an S whose size is mostly one weakly determined direction, ``K'K`` of a feedback-dominated input),
    the true cost may be far smaller, and the same absolute error is then a far larger share of it. So
    the precision ``p`` becomes ``p / (1 - a)``, ``a`` the size's own relative standard error (a share
    ``1/√d`` of ``p`` for an error spread evenly over ``d`` entries), and where the size is not
    :data:`SIZE_CLEARANCE` standard errors clear of zero, at least ``1 / (1 - a)`` (a refusal). Not
    covered: a size just clear of that (a cart-pole's S 2.2 standard errors from zero along ``K'K``, R
    1.2-1.5 of its own 22-25 % low) is certified at 78-92 % and 105-149 times off; stated against the size
    two standard errors down it is refused, but so is a weakly excited plant's utility-ls fit whose 56 %
    error its 67 % covered (design §4.5, *The fix's three costs*).

    S only: R carries the cost's scale (fixed by ``tr R``, or against the measured utility), so its error
    along itself is the scale's, already a share of R's size, and the noise attenuates R (the size beneath
    is larger, :func:`_extrapolated_bias`) rather than inflating it. ``along`` is the noise's (the data's
    spread and bias), not the given system's: the rule guards against an S the noise inflated, and a
    system the data confirm loosely moves the answer along its scale without inflating it. Applied to R,
    or with the system's spread, it refused fits accurate to 1 % (design §4.5).
    """
    for key, a in along.items():
        if key != "S" or key not in precision:
            continue
        if a * SIZE_CLEARANCE >= 1.0:
            precision[key] = max(precision[key], 1.0) / max(1.0 - a, 1.0 / EIV_EXTRAPOLATION)
        else:
            precision[key] /= 1.0 - a


def _extrapolated_bias(eiv, S, R, scaling=None):
    """The errors-in-variables move ``eiv`` (``(dS, dR)``: the antithetic pair's mean change) extrapolated to
    the bias the data's own noise put in the answer, and the answer's size over the size without it.

    The pair adds the data's noise once more: it measures the move from one to two times the noise's
    variance, while the answer's bias is the move from none to one. Where the move is small the two are
    equal (the bias is linear in the variance). Where it is not, the noise attenuates a regression: an
    answer ``θ / (1 + r ζ)`` at ``ζ`` times the variance moves by ``m = r / (1 + 2r)`` of itself from ``ζ = 1``
    to 2, but its bias is ``r = m / (1 - 2m)`` (the rational extrapolant of SIMEX, Cook and Stefanski 1994).
    So each matrix's move is scaled by ``1 / (1 - 2m)`` (at most :data:`EIV_EXTRAPOLATION`), and its
    precision is stated relative to the answer less that bias: an answer whose size is mostly the bias
    (a cart-pole's S 30 times its own, where the noise on an input the feedback dominates attenuates R)
    is as imprecise as the cost beneath it is small (docs/design.md §4.5, *Noise that follows the signal*).
    The shares are measured in the user's units (``scaling``, the problem's): the fit's own units are its
    choice, and the answer and its intervals must not move with them.
    """
    out, sizes = [], {}
    users = (S, R) if scaling is None else scaling.cost(S, R, inverse=True)
    moves = tuple(eiv) if scaling is None else scaling.cost(*eiv, inverse=True)
    for key, d, Xu, du in zip("SR", eiv, users, moves):
        size = max(float(np.linalg.norm(Xu)), _TINY)
        m = float(np.linalg.norm(du)) / size
        g = 1.0 / max(1.0 - 2.0 * m, 1.0 / EIV_EXTRAPOLATION)
        out.append(g * d)
        sizes[key] = size / max(float(np.linalg.norm(Xu - g * du)), size / EIV_EXTRAPOLATION)
    return tuple(out), sizes


def _precision(S, R, SRs, strata, bias, stats, entries=None, extra=None, parts=None, moves=None,
               along=None) -> dict:
    """Relative standard error of S and R from the influence replicates (scale fixed by tr R without utility).

    ``entries`` (a dict), when given, receives each matrix's elementwise standard errors and the
    jackknife's degrees of freedom. ``extra`` (an answer ``(S', R')``), when given, is a second,
    independent bias: its move from the answer is added in quadrature. ``parts`` (a dict), when
    given, receives the relative size of the bias part alone (what is added to the spread), and
    ``moves`` (a dict), when given, the bias elementwise (``bias`` at the answer's scale, without ``extra``).
    ``along`` (a dict), when given, receives the standard error of each matrix's size, ``‖X‖``, along its
    own direction (spread and bias), relative to that size (:func:`_size_determined`).
    """
    if not SRs:
        return {}
    free_scale = stats is None or not stats.utility_count

    def scaled(Sp, Rp, *_):  # (a cross-term refit's N is not stated here)
        c = np.trace(R) / np.trace(Rp) if free_scale and np.trace(Rp) != 0 else 1.0
        return c * Sp, c * Rp

    moved = [scaled(*SR) for SR in SRs]
    biased = scaled(S + bias[0], R + bias[1])
    other = (S, R) if extra is None else scaled(*extra)
    out = {}
    for i, (key, X) in enumerate((("S", S), ("R", R))):
        cov, df = influence_covariance(np.array([(r[i] - X).ravel() / STEP for r in moved]), strata)
        squares = np.square(biased[i] - X) + np.square(other[i] - X)
        out[key] = float(np.sqrt(np.trace(cov) + np.sum(squares)) / max(np.linalg.norm(X), _TINY))
        if along is not None:
            unit = X.ravel() / max(np.linalg.norm(X), _TINY)
            shifts = [float(unit @ (B[i] - X).ravel()) for B in (biased, other)]
            along[key] = float(np.sqrt(max(unit @ cov @ unit, 0.0) + sum(v * v for v in shifts))
                               / max(np.linalg.norm(X), _TINY))
        if parts is not None:
            parts[key] = float(np.sqrt(np.sum(squares)) / max(np.linalg.norm(X), _TINY))
        if moves is not None:
            moves[key] = biased[i] - X
        if entries is not None:
            entries[key] = np.sqrt(np.clip(np.diag(cov), 0.0, None) + squares.ravel()).reshape(X.shape)
            entries["df"] = df
    return out


def apply(result, certificate: Certificate) -> None:
    """Attach the certificate and its sentences (``converged`` is the solve's alone: docs/design.md §8).

    A method's conditioning warnings (a regressor's condition number times the data's error bounds
    the answer's error) give way to the precision the certificate measured, where that precision is
    good: the bound did not cost accuracy there. Where it is poor they stay, beside the precision
    warning, to say which regressor is weak; their condition numbers stay in ``diagnostics``.
    """
    result.certificate = certificate
    if certificate.precision and max(certificate.precision.values()) <= PRECISION_WARN:
        result.warnings[:] = [w for w in result.warnings if CONDITION_NOTE not in w]
    for sentence in certificate.warnings():
        if sentence not in result.warnings:
            result.warnings.append(sentence)
    result.diagnostics["certificate"] = {"family": certificate.family, "checks": {
        k: {kk: vv for kk, vv in v.items() if kk != "message"} for k, v in certificate.checks.items()},
        "notes": certificate.notes, "precision": certificate.precision}
    if certificate.system_precision:  # how much of the precision is the system's (design §4.5)
        result.diagnostics["certificate"]["precision_system_exact"] = certificate.system_precision["noise"]

