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

**Tolerances.** What noise and quadrature alone do to each figure is measured, not assumed: the
statistics hold the rows recomputed from the data with fresh noise of the level estimated from
them (:mod:`ioc.noise`) and the rows with their estimated quadrature error removed
(:func:`ioc.moments.alternative_rule`). The fit is repeated on each perturbed set of statistics
(the method itself when its solve is a cheap convex one, else a reference convex method on the
same data), and the change it makes to the figure's vector — ``K(S, R) - K̂`` for the gain, the
residual rows for the equations — is the effect of that error source. A tolerance is
``KAPPA`` times the root sum of squares of those effects, plus the floating-point floor of the
computation (rounding at the conditioning of the gain regression, and the solver's own stopping
tolerance). One re-noised draw has a chi-distributed size; ``KAPPA = 4`` covers its spread.

**Misspecification checks** (also estimated against the noise): the expert's input must be a
linear function of the state (the gain regression's residual against the input and state
noise: saturation, delays and non-linear controllers fail it) and, when a system is given, the
data must follow it (the window or one-step prediction error under ``A, B`` against what noise
and quadrature explain).

A failed figure or check makes the result's ``success`` false (``status`` "not-certified") and adds
one warning sentence with the figure and its tolerance; the result is still returned so that it
can be examined, and ``converged`` stays the solve's own.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.linalg import sym, vech, vech_size
from ..core.riccati import lqr
from ..data.dataset import Dataset
from ..data.model import LinearSystem
from ..equations.bellman import fixed_point_system
from ..errors import CertificateWarning, IOCError, PrecisionWarning, warning_text
from ..methods import get_method
from ..methods.problem import Problem
from ..statistics.blocks import reinject
from ..statistics.noise import KAPPA

__all__ = ["Certificate", "certify", "KAPPA", "identified_system"]

#: Relative change of the cost under the data's own noise above which a result says it is imprecise.
PRECISION_WARN = 0.01
_EPS = np.finfo(float).eps
#: Iterative methods whose perturbed refit is compared with a convex reference's (the larger counts).
_SLOW_ITERATIONS = ("hippocampal",)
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
    #: Relative change of S and R (scale fixed by tr R) that noise and quadrature make in the fit.
    precision: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The result JSON's ``certificate`` (docs/design.md §7): exactly its five keys."""
        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {"gain_error": num(self.gain_error), "gain_tolerance": num(self.gain_tolerance),
                "residual": num(self.residual), "residual_tolerance": num(self.residual_tolerance),
                "passed": bool(self.passed)}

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
            out.append(warning_text(
                f"the data determine the cost only roughly: their noise and quadrature error move S by about "
                f"{100 * self.precision['S']:.2g} % and R by about {100 * self.precision['R']:.2g} % (a refit on "
                "re-noised data); ask for uncertainty='bootstrap' for intervals, or record longer or better-excited "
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

def identified_system(stats):
    """``(A, B)`` identified from the data's window rows ``[Ix, Iu, δx]`` by least squares, or None.

    ``δx = A Ix + B Iu`` over every window (``δx = (A - I) Σx + B Σu`` in discrete time). None
    when the rows do not determine ``B`` (no exploratory data: ``Iu = -K Ix``).
    """

    n, m = stats.n, stats.m
    Rl = stats.linear
    if Rl.shape[0] < n + m:
        return None
    sv = np.linalg.svd(Rl[:, :n + m], compute_uv=False)
    if sv[-1] <= (n + m) * 1e2 * _EPS * sv[0]:
        return None
    theta = np.linalg.lstsq(Rl[:, :n + m], Rl[:, n + m:], rcond=None)[0]
    A, B = theta[:n].T, theta[n:].T
    if stats.discrete:
        A = A + np.eye(n)
    return LinearSystem(A, B, stats.dt)


def _implied_gain(problem, stats, S, R, K_hat):
    """``K(S, R)``: Riccati on the given system, else on the system the data identify."""

    system = problem.system
    if system is None:
        # the identified (A, B): policy evaluation on the same windows is an errors-in-variables
        # regression, far less precise under noise (design §4.5)
        system = identified_system(stats) if stats is not None and stats.has_probe else None
        if system is None:
            return None
    try:
        return lqr(system, S, R)[0]
    except IOCError:
        return None


# --------------------------------------------------------------------------------------------
# the equation families
# --------------------------------------------------------------------------------------------

def _fixed_point_rows(Rf, K, S, R, discrete, kernel=None):
    """Residual rows of the fixed-point window equations at ``K`` with the best kernel for ``(S, R)``.

    Returns ``(rows, scale, kernel)``: ``kernel`` the least-squares ``[vech P (, vech H)]`` (or
    the one given), ``scale`` the size of the ``(S, R)`` term (no cancellation).
    """

    m, n = K.shape
    pn, pm = vech_size(n), vech_size(m)
    C = fixed_point_system(K, discrete)
    M = Rf @ C
    sr = np.concatenate([vech(S), vech(R)])
    idx_k = np.r_[0:pn, (2 * pn + pm + np.arange(pm if discrete else 0))]
    idx_sr = np.arange(pn, 2 * pn + pm)
    rhs = M[:, idx_sr] @ sr
    if kernel is None:
        kernel = np.linalg.lstsq(M[:, idx_k], -rhs, rcond=None)[0]
    rows = M[:, idx_k] @ kernel + rhs
    return rows, max(np.linalg.norm(rhs), np.finfo(float).tiny), kernel


def _utility_rows(Ru, S, R, c=None):
    """Residual rows of the utility at the best scale ``c`` of ``(S, R)`` (``c`` given or fitted)."""
    a = Ru[:, :-1] @ np.concatenate([vech(S), vech(R)])
    xi = -Ru[:, -1]
    if c is None:
        c = float(a @ xi / max(a @ a, np.finfo(float).tiny))
    return c * a - xi, max(np.linalg.norm(xi), np.finfo(float).tiny), c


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
                         and k in ("window", "normalize", "R_fixed", "gain_estimator")})
    return ref, opts


def _refit(problem, spec, options, stats):
    """``(S, R)`` of the method on ``stats`` instead of the data's own statistics (None if it refuses)."""
    try:
        res = problem.with_statistics(stats).solve_with(spec, options)
    except (IOCError, np.linalg.LinAlgError, ValueError):
        return None
    return res.S, res.R


def _moved(SR, S, R) -> float:
    """How far ``SR = (S', R')`` is from ``(S, R)``, relative to the size of ``(S, R)``."""
    return float((np.linalg.norm(SR[0] - S) + np.linalg.norm(SR[1] - R)) / (np.linalg.norm(S) + np.linalg.norm(R)))


def _refit_on_samples(problem, spec, S, R, renoise: bool = True):
    """``(S, R)`` of the method on the samples with fresh noise of the estimated level added.

    ``renoise=False``: on the samples themselves, from the same start (the solver's own restart scatter).
    """

    trajs = list(problem.dataset)
    if renoise:
        noise = problem.statistics().noise
        trajs = [reinject(tr, noise, i, [np.random.default_rng([problem.seed + 1, 7919, i, c]) for c in range(3)])
                 for i, tr in enumerate(trajs)]
    ds = Dataset(trajs, problem.dataset.system)  # built alike either way: the two re-solves differ by the noise only
    opts = dict(problem.options, S0=S, R0=R)
    if "warm_start" in opts:
        opts["warm_start"] = None
    p = Problem(problem.method, ds, problem.system, opts, problem.scaling, None, seed=problem.seed)
    try:
        res = spec.solve(p)
    except (IOCError, np.linalg.LinAlgError, ValueError):
        return None
    return res.S, res.R


# --------------------------------------------------------------------------------------------
# the certificate
# --------------------------------------------------------------------------------------------

def _rss(*vectors):
    return float(np.sqrt(sum(float(np.sum(np.square(v))) for v in vectors if v is not None)))


def certify(problem, result, spec) -> Certificate:
    """The certificate of ``result`` (in the problem's scaled units); see the module notes."""
    S, R = sym(np.asarray(result.S, float)), sym(np.asarray(result.R, float))
    notes, checks = [], {}
    # the solver's own stopping tolerance (an iteration's ``tol``), or the accuracy a method reports
    accuracy = max(float(result.extras.get("accuracy", 0.0)), float(problem.options.get("tol") or 0.0))
    stats = problem.statistics() if problem.dataset is not None else None
    K_hat = problem.gain()
    m, n = K_hat.shape
    scale_K = max(np.linalg.norm(K_hat), np.finfo(float).tiny)
    # floating-point floor: the gain regression's conditioning times the rounding unit
    if stats is not None:
        sv = np.linalg.svd(stats.gain.total[:, :n], compute_uv=False)
        cond = float(sv[0] / max(sv[-1], np.finfo(float).tiny)) if sv.size else 1.0
    else:
        cond = float(np.linalg.cond(problem.system.A)) if problem.system is not None else 1.0
    # the Riccati re-solve and the least squares each lose up to ~1e3·eps times the conditioning (design §4.5)
    floor = 1e3 * _EPS * max(cond, 1.0) * np.sqrt(n * m) + accuracy

    # the perturbed statistics and the fit repeated on them
    perturbed = []
    scatter = None  # a re-solve's change that its own restart scatter swamps: the precision only
    if stats is not None:
        ref, ref_opts = reference(problem, spec, S, R)
        if ref is None:
            notes.append("no convex reference method applies to these data: the tolerances hold the noise of the "
                         "expert gain only")
        elif ref is not spec:
            notes.append(f"the fit was repeated with the reference method {ref.name!r}")
        base = None  # the reference's own answer on the data (computed once, when needed)
        for kind, st, Kp in problem.perturbations():
            if kind == "noise" and spec.name not in _REFIT and {"S0", "R0"} <= set(problem.options):
                # a method on the raw samples (the trajectory fit): itself, on re-noised samples,
                # started at its answer
                SR = _refit_on_samples(problem, spec, S, R)
                if SR is not None:
                    # the re-solve measures the noise only if the solver, restarted at its answer on the
                    # same samples, stays there: else its change is the solve's stopping scatter (a
                    # nonconvex solve stopped short), not the noise, and the convex reference's is used
                    null = _refit_on_samples(problem, spec, S, R, renoise=False)
                    if null is not None and _moved(null, S, R) <= max(_moved(SR, S, R) / KAPPA, floor):
                        perturbed.append((kind, st, Kp, SR))
                        continue
                    scatter = SR
                    restart = "was refused" if null is None else (
                        f"moved by {_moved(null, S, R):.2g} (relative; {_moved(SR, S, R):.2g} on re-noised samples)")
                    notes.append(f"the fit, re-solved from its answer on the same samples, {restart}: its noise "
                                 "change is the reference's")
            SR = _refit(problem, ref, ref_opts, st) if ref is not None else None
            use = ref
            if ref is spec and spec.name in _SLOW_ITERATIONS:
                # an iteration started at its answer may stop short of the perturbed data's fixed point,
                # or refuse them: the change of a convex method on the same data path is the floor
                alt, alt_opts = reference(problem, spec, S, R, allow_self=False)
                if alt is not None and alt is not spec:
                    SRa = _refit(problem, alt, alt_opts, st)
                    alt_base = _refit(problem, alt, alt_opts, stats) if SRa is not None else None
                    if alt_base is not None:
                        SRa = (S + SRa[0] - alt_base[0], R + SRa[1] - alt_base[1])
                        own = 0.0 if SR is None else np.linalg.norm(SR[0] - S) + np.linalg.norm(SR[1] - R)
                        if SR is None or np.linalg.norm(SRa[0] - S) + np.linalg.norm(SRa[1] - R) > own:
                            SR, use = SRa, None
                            notes.append(f"the {kind}-perturbed change of {alt.name!r} is used (the larger)")
            if SR is None and ref is not None:
                notes.append(f"the {kind}-perturbed fit was refused; its cost change is left out")
            if use is not None and use is not spec and SR is not None:
                # the change is taken between the reference's two fits and added to the method's answer
                base = _refit(problem, ref, ref_opts, stats) if base is None else base
                SR = None if base is None else (S + SR[0] - base[0], R + SR[1] - base[1])
            perturbed.append((kind, st, Kp, SR if SR is not None else (S, R)))

    # how much noise and quadrature move the cost itself (scale fixed by tr R)
    precision = {}
    if perturbed:
        dS, dR = [], []
        for Sp, Rp in [SR for *_, SR in perturbed] + ([] if scatter is None else [scatter]):
            c = np.trace(R) / np.trace(Rp) if np.trace(Rp) != 0 else 1.0
            dS.append(c * Sp - S)
            dR.append(c * Rp - R)
        precision = {"S": _rss(*dS) / max(np.linalg.norm(S), np.finfo(float).tiny),
                     "R": _rss(*dR) / max(np.linalg.norm(R), np.finfo(float).tiny)}

    # the gain figure
    K_impl = _implied_gain(problem, stats, S, R, K_hat)
    gain_err = gain_tol = None
    if K_impl is None:
        notes.append("the implied gain cannot be computed (no system and no exploratory data)")
    else:
        d0 = K_impl - K_hat
        gain_err = float(np.linalg.norm(d0) / scale_K)
        effects = []
        for _kind, st, Kp, (Sp, Rp) in perturbed:
            Ki = _implied_gain(problem, st, sym(Sp), sym(Rp), Kp)
            effects.append(None if Ki is None else (Ki - Kp) - d0)
        gain_tol = KAPPA * _rss(*effects) / scale_K + floor

    # the equation families
    fams = {}
    if stats is not None and not spec.model_based and "fixed-point" in spec.equations:
        rows, sc, _ = _fixed_point_rows(stats.windows.total, K_hat, S, R, stats.discrete)
        effects = []
        for _kind, st, Kp, (Sp, Rp) in perturbed:
            rp, _, _ = _fixed_point_rows(st.windows.total, Kp, sym(Sp), sym(Rp), stats.discrete)
            effects.append(_pad(rp, rows) - _pad(rows, rp))
        fams["fixed-point"] = (float(np.linalg.norm(rows) / sc), KAPPA * _rss(*effects) / sc + floor)
    if stats is not None and stats.utility_count:
        Ru = stats.utility.total
        rows, sc, c = _utility_rows(Ru, S, R)
        effects = []
        for _kind, st, _Kp, (Sp, Rp) in perturbed:  # the quadrature moves a window-based fit's cost too
            rp, _, _ = _utility_rows(st.utility.total, sym(Sp), sym(Rp))
            effects.append(_pad(rp, rows) - _pad(rows, rp))
        # rounding of the utility rows themselves: ξ to its last digits
        fams["utility"] = (float(np.linalg.norm(rows) / sc), KAPPA * _rss(*effects) / sc + floor)
        if c <= 0:
            checks["utility-sign"] = {"value": c, "tolerance": 0.0, "passed": False, "message":
                                      "the measured utility is not explained by any positive multiple of the "
                                      "returned cost (the best scale is not positive): the utility is "
                                      "inconsistent with the expert or negative"}
    residual = residual_tol = family = None
    for name, (v, t) in fams.items():
        checks[name] = {"value": v, "tolerance": t, "passed": bool(v <= t)}
        if family is None or v / t > residual / residual_tol:
            residual, residual_tol, family = v, t, name
    if stats is not None:
        checks.update(_misspecification(problem, stats, K_hat, floor))
    # every figure and every misspecification check (a delayed or saturated expert, a wrong system file)
    passed = ((gain_err is None or gain_err <= gain_tol) and (residual is None or residual <= residual_tol)
              and all(c["passed"] for c in checks.values()))
    return Certificate(gain_err, gain_tol, residual, residual_tol, bool(passed), family, checks, notes, precision)


def _pad(a, b):
    """``a`` zero-padded to the length of the longer of ``a`` and ``b`` (triangular factors may differ in rows)."""
    k = max(a.size, b.size)
    return np.concatenate([a, np.zeros(k - a.size)])


def _misspecification(problem, stats, K_hat, floor) -> dict:
    """The linear-policy check and, when a system is given, the system check."""
    out = {}
    n, m = stats.n, stats.m
    if problem.options.get("gain") is None:
        # the expert's input u - v = -K̂x + noise: the regression residual against the noise it implies
        coef = np.vstack([K_hat.T, np.eye(m)])
        res = float(np.linalg.norm(stats.gain.total @ coef))
        expected = _rss(*(np.sqrt(tr.k) * np.sqrt(stats.noise.u[i] ** 2 + (K_hat ** 2) @ stats.noise.x[i] ** 2)
                          for i, tr in enumerate(problem.dataset)))
        size = max(float(np.linalg.norm(stats.gain.total[:, n:])), np.finfo(float).tiny)
        value, tol = res / size, KAPPA * expected / size + floor
        ok = bool(value <= tol)
        out["linear-policy"] = {"value": value, "tolerance": tol, "passed": ok, "message": (
            f"the expert's input is not a linear function of the state: the gain regression leaves a relative "
            f"residual of {value:.3g} where the data's noise explains {tol:.2g} (a saturated input, a delay or a "
            "non-linear controller?)")}
    if problem.system is not None and np.any(stats.linear):
        A, B = problem.system.A, problem.system.B
        # rows [Ix, Iu, δx]: δx = A Ix + B Iu over a window, or δx = (A - I) Σx + B Σu in discrete time
        Ad = A - np.eye(n) if stats.discrete else A
        coef = np.vstack([-Ad.T, -B.T, np.eye(n)])
        res = float(np.linalg.norm(stats.linear @ coef))
        tol_abs = KAPPA * _rss(stats.linear_noise @ coef, stats.linear_quad @ coef)
        size = max(float(np.linalg.norm(stats.linear[:, n + m:])), np.finfo(float).tiny)  # the dx (or x⁺) rows
        value, tol = res / size, tol_abs / size + floor
        ok = bool(value <= tol)
        step = "one-step" if stats.discrete else "window"
        out["system"] = {"value": value, "tolerance": tol, "passed": ok, "message": (
            f"the system does not match the data: the {step} prediction error under the given A, B is "
            f"{value:.3g} (relative), beyond the {tol:.2g} that noise and quadrature explain")}
    return out


def apply(result, certificate: Certificate) -> None:
    """Attach the certificate and its sentences (``converged`` is the solve's alone: docs/design.md §8)."""
    result.certificate = certificate
    for sentence in certificate.warnings():
        if sentence not in result.warnings:
            result.warnings.append(sentence)
    result.diagnostics["certificate"] = {"family": certificate.family, "checks": {
        k: {kk: vv for kk, vv in v.items() if kk != "message"} for k, v in certificate.checks.items()},
        "notes": certificate.notes, "precision": certificate.precision}

