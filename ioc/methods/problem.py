"""What a method is and what it solves: :class:`Method` and the prepared :class:`Problem`.

:func:`prepare` does, once for every method, what comes before a solve (docs/design.md §6.2):
coercion of the data and the system, the size and time-domain checks, unit normalisation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..core.linalg import vech_size
from ..data.dataset import Dataset, as_dataset
from ..data.model import LinearSystem
from ..data.scaling import Scaling
from ..errors import InputError
from ..statistics.blocks import compute_statistics
from ..statistics.gain import gain_from_factor, pooled_noise
from ..statistics.hold import check_hold
from ..statistics.moments import DEFAULT_WINDOW, auto_window
from ..statistics.noise import estimate_noise
from .options import validate

__all__ = ["Method", "Problem", "prepare", "check_shapes", "scaled_options"]


@dataclass(frozen=True)
class Method:
    """What a method is, what it needs, its options and its solver.

    Attributes
    ----------
    name : str
        Registry name (``ioc.fit(data, name)``, ``ioc fit --method name``).
    summary : str
        One line for tables and reports.
    model_based : bool
        Needs the system ``(A, B)``.
    needs_probe : bool
        Needs exploratory data (a known probing signal) for persistent excitation.
    options : tuple of Option
    solve : callable(Problem) -> IOCResult
    data_optional : bool
        May run without data (e.g. from a given gain alone).
    discrete : bool
        Implements the discrete-time (digital controller) equations of docs/design.md §3.6.
    equations : tuple of str
        The equation families its answer must satisfy (:mod:`ioc.certificate`): ``"fixed-point"``
        (the window equations at ``K̂``), ``"utility"``, ``"optimality"`` (the model-based
        conditions), ``"input"`` (the input residuals of the implied gain).
    influence : callable(Problem, IOCResult) -> Influence, optional
        Per-block first-order influences (:mod:`ioc.influence`), for the linearized uncertainty
        and the certificate's gain tolerance.
    deleted : callable(Problem, IOCResult, groups, weight) -> list of (S, R), optional
        The answer with each group of samples down-weighted, from the method's own linearisation:
        the certificate's replicates of a method that does not refit from the statistics (else a
        convex reference's changes stand in for them).
    refuse_uncertified : callable(IOCResult) -> str or None, optional
        For a method (or mode) whose only test of success is its certificate: given a result whose
        certificate failed, the refusal's message (the fit then raises
        :class:`~ioc.errors.SolverError`, exit 4), or None to return it flagged ``converged=False``.
    restart : callable(Problem, IOCResult) -> (S, R), optional
        The answer moved on from itself by one step of the method's own linearisation: the
        certificate's restart of a method that does not refit from the statistics (how far a solve
        stopped short moves on), without re-solving. It raises :class:`~ioc.errors.IOCError` where
        it does not apply; the certificate then re-solves from the answer.
    utility_design : callable(Problem, IOCResult) -> (T, b) or None, optional
        Where the method's answer is a weighted least squares with the utility rows among other
        equations: the rows' leverage factor ``T`` (``T T'`` the inverse normal matrix on their
        coefficients, times their weight) and the answer ``b`` in the utility regression's terms
        (:func:`ioc.assess.jackknife.leverage_weighted_rows`), for the certificate's deleted-group
        refits; None where it does not apply (the utility regression's own leverage then stands).
    reads_perturbed : bool
        The solve itself reads the statistics' fresh-draw totals beyond the re-noised gain (hippocampal's
        tolerances): a bare fit builds them too (:attr:`Problem.perturbed`).
    """

    name: str
    summary: str
    model_based: bool
    needs_probe: bool
    options: tuple = ()
    solve: Callable = field(default=None, repr=False)
    data_optional: bool = False
    discrete: bool = False
    equations: tuple = ()
    influence: Callable = field(default=None, repr=False)
    deleted: Callable = field(default=None, repr=False)
    refuse_uncertified: Callable = field(default=None, repr=False)
    restart: Callable = field(default=None, repr=False)
    utility_design: Callable = field(default=None, repr=False)
    reads_perturbed: bool = False

    def validate(self, options: dict, takers=None) -> dict:
        """The options read and defaulted by the method's table (``takers``: :func:`ioc.methods.option_takers`,
        its result or the function itself, called only for an option the method does not take)."""
        return validate(self.name, self.options, options, takers or {})


@dataclass
class Problem:
    """A fitting problem prepared for a method's solver, in normalised units.

    Attributes
    ----------
    method : str
    dataset : Dataset or None
        The data in scaled units (``None`` only for methods that accept a given gain alone).
    system : LinearSystem or None
        The system in scaled units.
    options : dict
        The method's validated options, matrix options in scaled units.
    scaling : Scaling
        Scaled units to the user's.
    hold : {"auto", "smooth", "foh", "zoh"}
        How the input moved between samples (:mod:`ioc.statistics.hold`), for the statistics.
    answer_only : bool
        The caller reads the answer's ``S`` and ``R`` alone (the certificate's refits on perturbed
        statistics): a solver may then leave out what only the result reports (``K`` and ``P``
        from the Riccati equation, diagnostics).
    point_rows : bool
        The statistics also fold the rows of the certificate's operating-point check
        (``compute_statistics(point=True)``): a certified fit without ``offset`` sets it.
    ranks : dict or None
        Rank decisions taken before, by the fit a certificate's refit repeats (a solver records them in
        ``extras["ranks"]``): the refit of statistics near the fit's has the same identifiable
        directions, so it takes them instead of deciding them against the data's noise again.
    keep_weak : bool
        Decide the rank of every system as for noise-free data (above rounding and the data-regressor
        tolerance), keeping the directions the data's noise swamps instead of counting them as open. The
        pipeline retries a fit refused for such *weak* directions with it; the certificate's stated
        precision then says how well they are determined (docs/design.md §4.2, "Weak directions").
    uncertainty : str or None
        The uncertainty the caller will ask of the result (``ioc.fit``'s ``uncertainty``): a solver builds
        what only that reads where it is asked for (mle's cluster sandwich, for ``"auto"``).
    perturbed : bool
        The statistics fold the fresh draw's perturbed totals (``compute_statistics(perturbed=...)``). Only
        the certificate, the uncertainty, an identified system's bias and a method that reads them itself
        (:attr:`Method.reads_perturbed`) do; a bare fit of the others sets False, with the same answer.

    Statistics of the data (window moments, their QR reduction, the utility rows, the expert
    gain) are computed on first use and cached, so a solver and the diagnostics never compute
    them twice.
    """

    method: str
    dataset: Dataset | None
    system: LinearSystem | None
    options: dict
    scaling: Scaling
    callback: object = None
    _cache: dict = field(default_factory=dict, repr=False)
    seed: int = 0
    hold: str = "auto"
    answer_only: bool = False
    point_rows: bool = False
    ranks: dict | None = None
    keep_weak: bool = False
    uncertainty: str | None = None
    perturbed: bool = True

    @property
    def n(self) -> int:
        return self.system.n if self.dataset is None else self.dataset.n

    @property
    def m(self) -> int:
        return self.system.m if self.dataset is None else self.dataset.m

    @property
    def dt(self):
        if self.dataset is not None:
            return self.dataset.dt
        return None if self.system is None else self.system.dt

    def progress(self, i: int, total: int, note: str = "") -> None:
        if self.callback is not None:
            self.callback(i, total, note)

    def _cached(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    @property
    def window(self) -> int:
        """Sample intervals per window: the ``window`` option; left at its default, :func:`auto_window` (10 unless
        the record is short); without the option, 10 (continuous) or 1 (discrete time)."""
        w = self.options.get("window")
        if w is not None:
            return int(w)
        if "window" not in self.options or self.dataset is None:
            return 1 if self.dt is not None else DEFAULT_WINDOW
        stats = getattr(self.dataset, "statistics", None)
        if stats is not None:  # streamed: its statistics were computed at their window
            return stats.window
        n, m, discrete = self.n, self.m, self.dt is not None
        needed = vech_size(n) + n * m + (vech_size(m) if discrete else 0)
        return self._cached("window", lambda: auto_window([tr.k for tr in self.dataset], needed, discrete))

    def statistics(self):
        """Block statistics of the data (:func:`ioc.statistics.blocks.compute_statistics`)."""

        return self._cached(("statistics", self.window),
                            lambda: compute_statistics(self.dataset, self.window, seed=self.seed, hold=self.hold,
                                                               point=self.point_rows, perturbed=self.perturbed))

    def noise(self):
        """The data's noise estimate (:class:`~ioc.statistics.noise.NoiseModel`): the statistics' where they are
        computed, else read alone (:func:`~ioc.statistics.noise.estimate_noise`, the same)."""
        key = ("statistics", self.window)
        if key in self._cache:
            return self._cache[key].noise
        return self._cached("noise", lambda: estimate_noise(self.dataset))

    def gain(self, estimator: str | None = None) -> np.ndarray:
        """The expert gain ``K̂``: the ``gain`` option when given, else estimated (eq. 7 / eq. 8)."""
        if self.options.get("gain") is not None:
            return np.asarray(self.options["gain"], float).reshape(self.m, self.n)

        est = estimator or self.options.get("gain_estimator") or "ls"

        def make():
            st = self.statistics()
            noise = pooled_noise(st.noise, self.dataset) if est == "tls" else None
            return gain_from_factor(st.gain.total, self.n, st.samples, est, noise)

        return self._cached(("gain", est), make)

    def with_statistics(self, stats) -> Problem:
        """The same problem seen through other statistics (a perturbed or resampled set).

        The data's noise stays the parent's: the re-noised gain's change (:meth:`gain_noise`) is
        inherited, since the statistics' re-noised totals belong to the parent's data (a resample
        or a perturbed set recomputed from them would see a design difference, or none, instead
        of the noise).
        """
        cache = {("statistics", self.window): stats}
        if self.dataset is not None and self.options.get("gain") is None:
            cache["gain_noise"] = self.gain_noise()
        return Problem(self.method, self.dataset, self.system, self.options, self.scaling, None, cache, self.seed,
                       self.hold, keep_weak=self.keep_weak)

    def gain_noise(self) -> np.ndarray:
        """What the data's noise does to ``K̂``: the least-squares gain re-noised minus that on the data."""
        def make():

            st = self.statistics()
            ps = st.perturbed("noise")
            return (gain_from_factor(ps.gain.total, self.n, ps.samples, "ls")
                    - gain_from_factor(st.gain.total, self.n, st.samples, "ls"))

        return self._cached("gain_noise", make)

    def solve_with(self, spec, options=None):
        """Run ``spec``'s solver on this problem (with ``options`` instead of the problem's own)."""
        p = self if options is None else Problem(self.method, self.dataset, self.system, options, self.scaling,
                                                 None, self._cache, self.seed, self.hold, self.answer_only,
                                                 ranks=self.ranks, keep_weak=self.keep_weak)
        return spec.solve(p)

    def perturbations(self) -> list:
        """``[(kind, statistics, K̂)]``: the data as their noise and their quadrature error perturb them.

        ``"noise"``: the statistics recomputed with fresh noise of the estimated level (and the
        gain estimated from them); ``"quadrature"`` (continuous time, when estimated): the window
        rows with their estimated quadrature error removed. Empty without data.
        """
        def make():
            if self.dataset is None:
                return []
            st = self.statistics()
            K = self.gain()
            out = []
            for kind in ["noise"] + (["quadrature"] if np.any(st.windows_quad) else []):
                ps = st.perturbed(kind)
                Kp = K
                if kind == "noise" and self.options.get("gain") is None:
                    Kp = K + self.gain_noise()  # the estimator's change under the noise (plain least squares)
                out.append((kind, ps, Kp))
            return out

        return self._cached("perturbations", make)

    def relative_noise(self) -> dict:
        """Relative size of what the data's noise and quadrature error do to each statistic.

        ``gain``: ``‖K̂(re-noised) - K̂‖ / ‖K̂‖``; ``utility``, ``windows``: Frobenius size of the
        rows' noise difference relative to the rows; ``quadrature``: the windows' estimated
        quadrature error, relatively. All zero without data. These scale every decision that
        compares a residual or a singular value with "what the data allow" (docs/design.md §4.5).
        """
        def make():
            out = {"gain": 0.0, "utility": 0.0, "windows": 0.0, "quadrature": 0.0}
            if self.dataset is None:
                return out
            st = self.statistics()
            tiny = np.finfo(float).tiny
            K = self.gain()
            # the re-noised gain of perturbations() (K̂ plus the least-squares change the noise makes)
            out["gain"] = max((float(np.linalg.norm(Kp - K) / max(np.linalg.norm(K), tiny))
                               for kind, _, Kp in self.perturbations() if kind == "noise"), default=0.0)
            if st.utility_count:
                out["utility"] = float(np.linalg.norm(st.utility_noise) / max(np.linalg.norm(st.utility.total), tiny))
            wn = max(np.linalg.norm(st.windows.total), tiny)
            out["windows"] = float(np.linalg.norm(st.windows_noise) / wn)
            out["quadrature"] = float(np.linalg.norm(st.windows_quad) / wn)
            return out

        return self._cached("relative_noise", make)

    def reduced_moments(self) -> np.ndarray:
        """QR-reduced window features ``Rf`` (``Rf'Rf = F'F``)."""
        return self.statistics().windows.total

    def reduced_utility(self) -> np.ndarray | None:
        """Triangular factor of ``[Fx, Fu, -ξ]``, or None when no utility is measured."""
        if self.dataset is None:
            return None
        return self.statistics().reduced_utility()

    def reduced_cross_utility(self) -> np.ndarray | None:
        """Triangular factor of ``[Fx, Fu, 2 X⊗U, -ξ]`` (the utility of ``x'Sx + 2x'Nu + u'Ru``), or None.

        Taken from the specification test's factor of ``[Fx, Fu, X⊗U, X, U, -ξ]`` (``R'R`` is the
        Gram of the columns, so its selected columns factor the selected regressor).
        """
        if self.dataset is None:
            return None
        st = self.statistics()
        if not st.utility_count or st.specification is None:
            return None

        return self._cached("cross_utility", lambda: np.linalg.qr(st.cross_utility_rows(), mode="r"))


def check_shapes(opts: dict, table, n: int, m: int) -> None:
    """Matrix options must fit the problem: weights square (or scalar / diagonal), a gain (m, n)."""
    sizes = {"state_weight": n, "input_weight": m}
    for o in table:
        value = opts.get(o.name)
        if value is None or o.kind == "plain":
            continue
        arr = np.asarray(value, float)
        if o.kind == "gain":
            if arr.shape != (m, n) and not (arr.ndim == 1 and arr.size == m * n):
                raise InputError(f"{o.name} has shape {arr.shape}; the data need an ({m}, {n}) gain")
            continue
        k = sizes[o.kind]
        if not (arr.ndim == 0 or arr.shape == (k,) or arr.shape == (k, k)):
            raise InputError(f"{o.name} has shape {arr.shape}; expected a scalar, ({k},) or ({k}, {k})")


def scaled_options(opts: dict, table, scaling: Scaling) -> dict:
    """Matrix options in scaled units (a scalar means scalar·I and a vector a diagonal)."""
    if scaling.is_identity:
        return opts
    out = dict(opts)
    maps = {"state_weight": scaling.state_weight, "input_weight": scaling.input_weight, "gain": scaling.gain}
    for o in table:
        if o.kind in maps and out.get(o.name) is not None:
            out[o.name] = maps[o.kind](out[o.name])
    return out


def prepare(data, spec: Method, opts: dict, system=None, *, rescale: bool = True, callback=None, seed: int = 0,
            hold: str = "auto", identify: bool = False):
    """``(problem, scaling)``: the in-memory data and the system checked for ``spec`` and normalised.

    ``opts`` are the method's validated options in the user's units; ``scaling`` maps the
    solver's answer back (:meth:`ioc.data.scaling.Scaling.result`). ``identify``: the system is to
    be identified from the data (the caller sets it), so a model-based method needs none here.
    """
    if data is None:
        if not spec.data_optional:
            raise InputError(f"method {spec.name!r} needs data")
        dataset = None
    else:
        dataset = as_dataset(data)
    system = LinearSystem.coerce(system) if system is not None else (None if dataset is None else dataset.system)
    if dataset is not None and system is not None and system is not dataset.system:
        dataset = dataset.with_system(system)  # checks the sizes and the time domain
    discrete = (dataset is not None and dataset.dt is not None) or (system is not None and system.dt is not None)
    if discrete and not spec.discrete:
        raise InputError(f"method {spec.name!r} has no discrete-time version; the data (or the system) are "
                         "discrete-time")
    if spec.model_based and system is None and not identify:
        raise InputError(f"method {spec.name!r} is model-based and needs the system (A, B): pass system=(A, B) "
                         "(or a LinearSystem, or a control.StateSpace, or 'identify' to estimate it from the data)")
    check_shapes(opts, spec.options, system.n if dataset is None else dataset.n,
                 system.m if dataset is None else dataset.m)
    scaling = Scaling.decades(dataset) if (rescale and dataset is not None) else Scaling.identity(
        system.n if dataset is None else dataset.n, system.m if dataset is None else dataset.m)
    scaled = None if dataset is None else (dataset if scaling.is_identity else scaling.dataset(dataset))
    if dataset is not None:
        check_hold(hold, dataset.is_discrete)
    problem = Problem(spec.name, scaled, scaling.system(system), scaled_options(opts, spec.options, scaling), scaling,
                      callback, seed=seed, hold=hold)
    return problem, scaling
