"""One fit pipeline for every method, in the manner of ``scipy.optimize.minimize``.

:func:`fit` owns, once for all methods: coercion of the data and the system, the size and
time-domain checks, option validation against the method's table, unit normalisation and the
mapping back, the guard against numerical breakdowns and non-finite results, timing and
progress. Each method module contributes one solver over a prepared :class:`Problem`
(docs/design.md §6.2).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import CertificateWarning, InputError, IOCError, SolverError, emit, warning_text
from .model import Dataset, LinearSystem, Trajectory
from .scaling import Scaling

__all__ = ["fit", "Problem", "as_dataset"]


def as_dataset(data) -> Dataset:
    """A :class:`Dataset` from any of the accepted data forms.

    A Dataset; a Trajectory or a list/tuple of them; a pandas DataFrame with the data CSV's
    columns (or python-control's ``to_pandas()`` names); a path (``str`` or ``Path``) of a data
    file; or arrays ``(t, X, U)``, ``(t, X, U, V)`` or ``(t, X, U, V, xi)`` of one trajectory.
    Anything else is an :class:`InputError` naming its type.
    """
    import os

    from .frames import dataset_from_frame, is_frame

    if isinstance(data, Dataset):
        return data
    if isinstance(data, Trajectory):
        return Dataset((data,))
    if is_frame(data):
        return dataset_from_frame(data)
    if isinstance(data, (str, os.PathLike)):
        from .columns import read_csv

        return read_csv(data)
    if isinstance(data, (list, tuple)) and data and all(isinstance(t, Trajectory) for t in data):
        return Dataset(tuple(data))
    if isinstance(data, tuple) and 3 <= len(data) <= 5 and not any(isinstance(a, Trajectory) for a in data):
        return Dataset((Trajectory(*data),), meta={"source": "arrays"})
    raise InputError("data must be an ioc.Dataset, an ioc.Trajectory or a list of them, a pandas DataFrame, a path "
                     f"of a data file, or a tuple of arrays (t, X, U[, V, xi]); got {_describe(data)}")


def _describe(obj) -> str:
    if isinstance(obj, (list, tuple)):
        inner = sorted({type(v).__name__ for v in obj})
        return f"a {type(obj).__name__} of {len(obj)} ({', '.join(inner) or 'empty'})"
    return type(obj).__name__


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
        """Sample intervals per window: the ``window`` option, else 10 (continuous) or 1 (discrete time)."""
        w = self.options.get("window")
        return int(w) if w is not None else (1 if self.dt is not None else 10)

    def statistics(self):
        """Block statistics of the data (:func:`ioc.statistics.compute_statistics`)."""
        from .statistics import compute_statistics

        return self._cached(("statistics", self.window),
                            lambda: compute_statistics(self.dataset, self.window, seed=self.seed))

    def gain(self, estimator: str | None = None) -> np.ndarray:
        """The expert gain ``K̂``: the ``gain`` option when given, else estimated (eq. 7 / eq. 8)."""
        if self.options.get("gain") is not None:
            return np.asarray(self.options["gain"], float).reshape(self.m, self.n)
        from .gain import gain_from_factor, pooled_noise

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
        return Problem(self.method, self.dataset, self.system, self.options, self.scaling, None, cache, self.seed)

    def gain_noise(self) -> np.ndarray:
        """What the data's noise does to ``K̂``: the least-squares gain re-noised minus that on the data."""
        def make():
            from .gain import gain_from_factor

            st = self.statistics()
            ps = st.perturbed("noise")
            return (gain_from_factor(ps.gain.total, self.n, ps.samples, "ls")
                    - gain_from_factor(st.gain.total, self.n, st.samples, "ls"))

        return self._cached("gain_noise", make)

    def solve_with(self, spec, options=None):
        """Run ``spec``'s solver on this problem (with ``options`` instead of the problem's own)."""
        p = self if options is None else Problem(self.method, self.dataset, self.system, options, self.scaling,
                                                 None, self._cache, self.seed)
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


_NUMERICAL_FAILURES = (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError, OverflowError)


def _check_shapes(opts: dict, table, n: int, m: int) -> None:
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


def _scaled_options(opts: dict, table, scaling: Scaling) -> dict:
    """Matrix options in scaled units (a scalar means scalar·I and a vector a diagonal)."""
    if scaling.is_identity:
        return opts
    out = dict(opts)
    maps = {"state_weight": scaling.state_weight, "input_weight": scaling.input_weight, "gain": scaling.gain}
    for o in table:
        if o.kind in maps and out.get(o.name) is not None:
            out[o.name] = maps[o.kind](out[o.name])
    return out


def _check_finite(result):
    """Never hand back a non-finite matrix as a result."""
    for key in ("S", "R", "K") + (("P",) if result.P is not None else ()):
        if not np.all(np.isfinite(getattr(result, key))):
            raise SolverError(f"{result.method}: the result has non-finite entries in {key}; nothing is returned "
                              "(the data may be degenerate or outside the range of double precision)",
                              status="non-finite")
    return result


def fit(data, method: str, system=None, *, callback=None, rescale: bool = True, certify: bool = True,
        uncertainty: str | None = None, level: float = 0.95, samples: int | None = None, seed: int | None = None,
        backend: str | None = None, scheduler=None, **options):
    """Recover the cost ``(S, R)`` of an optimal controller from its data with the named method.

    Parameters
    ----------
    data : Dataset, Trajectory, list of Trajectory, DataFrame, path or (t, X, U[, V, xi])
        Expert data (see :func:`as_dataset`). May be ``None`` for methods that accept a given gain alone
        (``sdp`` with ``gain=``).
    method : str
        One of :func:`ioc.method_names`: ``"hippocampal"``, ``"oneshot"``, ``"sdp"``,
        ``"trajectory"``, ``"utility-ls"``.
    system : LinearSystem, control.StateSpace, (A, B) or (A, B, dt), optional
        The plant. Needed by the model-based methods (``data.system`` otherwise); used by the
        others to re-solve the recovered cost (the returned ``K`` and ``P``).
    callback : callable(i, total, note), optional
        Progress.
    rescale : bool, default True
        Run in normalised units (states, inputs and utility scaled by powers of ten when their
        RMS is outside [1e-2, 1e2]) and map the answer back.
    certify : bool, default True
        Attach the certificate (:mod:`ioc.certificate`): a result whose implied gain or equation
        residual exceeds what the data's noise and quadrature explain is returned with
        ``success=False`` (``status="not-certified"``) and a warning saying which figure and by
        how much. Without it ``status`` is ``"not-certified"`` too.
    uncertainty : {None, "auto", "bootstrap", "linearized"}
        Estimate elementwise standard errors and ``level`` intervals for S and R
        (:mod:`ioc.uncertainty`): ``result.uncertainty``.
    level : float, default 0.95
    samples : int, default 200
        Bootstrap resamples.
    seed : int, optional
        Seeds every random draw of the fit: the certificate's re-noised statistics and refits, and
        the uncertainty's resamples. ``None`` is a fixed default (0), so a fit repeats exactly.
    backend : {None, "memory", "stream", "dask"}
        How a path of data files is read. ``None``/``"memory"``: into memory (a :class:`Dataset`);
        ``"stream"``: in record batches, reduced to the statistics as they are read, in memory
        bounded by the batch and chunk sizes (:func:`ioc.statistics.stream_statistics`);
        ``"dask"``: the same with every file a task on a Dask cluster (``scheduler``: its
        address, or a ``dask.distributed.Client``; default a local cluster). The streamed
        backends serve the methods that work from the statistics (oneshot, utility-ls, sdp,
        hippocampal), continuous time only; ``data`` may also be a
        :class:`~ioc.statistics.StreamedData` already computed.
    scheduler : str or Client, optional
    **options
        The method's options (see ``ioc.get_method(name).options`` or ``ioc fit --help``). An
        option the method does not take is an :class:`~ioc.errors.InputError` naming the
        methods that do.

    Returns
    -------
    IOCResult
        Every entry of its ``warnings`` is also emitted as a Python warning of an
        :class:`~ioc.IOCWarning` category (:class:`~ioc.CertificateWarning`,
        :class:`~ioc.PrecisionWarning`, :class:`~ioc.ConvergenceWarning`), at the caller.

    Raises
    ------
    InputError
        Bad data, system or options (exit 2).
    NotIdentifiableError
        The data do not determine the cost (exit 3).
    SolverError
        A solver failed or diverged (exit 4).
    """
    from .methods import get_method
    from .statistics import StreamedData

    spec = get_method(method)
    opts = spec.validate(options)
    if seed is None:
        seed = 0
    elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer or None, got {seed!r}")
    seed = int(seed)
    if backend not in (None, "memory", "stream", "dask"):
        raise InputError(f"backend must be 'memory', 'stream' or 'dask', got {backend!r}")
    if scheduler is not None and backend != "dask":
        raise InputError("scheduler= applies to backend='dask' only")
    if uncertainty is not None:
        from .uncertainty import DEFAULT_SAMPLES, check_request

        samples = DEFAULT_SAMPLES if samples is None else samples
        check_request(uncertainty, level, samples, spec)
    if backend in ("stream", "dask") or isinstance(data, StreamedData):
        result = _fit_streamed(data, spec, opts, system, backend, scheduler, callback=callback, rescale=rescale,
                               certify=certify, uncertainty=uncertainty, level=level, samples=samples, seed=seed)
        emit(result.warnings, stacklevel=2)
        return result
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
    if spec.model_based and system is None:
        raise InputError(f"method {spec.name!r} is model-based and needs the system (A, B): pass system=(A, B) "
                         "(or a LinearSystem, or a control.StateSpace)")
    _check_shapes(opts, spec.options, system.n if dataset is None else dataset.n,
                  system.m if dataset is None else dataset.m)
    scaling = Scaling.decades(dataset) if (rescale and dataset is not None) else Scaling.identity(
        system.n if dataset is None else dataset.n, system.m if dataset is None else dataset.m)
    scaled = None if dataset is None else (dataset if scaling.is_identity else scaling.dataset(dataset))
    problem = Problem(spec.name, scaled, scaling.system(system), _scaled_options(opts, spec.options, scaling), scaling,
                      callback, seed=seed)
    result = _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback)
    emit(result.warnings, stacklevel=2)  # each entry also a Python warning of its category, at the caller
    return result


def _fit_streamed(data, spec, opts, system, backend, scheduler, *, callback, rescale, certify, uncertainty, level,
                  samples, seed):
    """:func:`fit` on statistics streamed from files (or given as a :class:`StreamedData`)."""
    import os

    from .statistics import STATISTICS_METHODS, StreamedData, stream_statistics

    if spec.name not in STATISTICS_METHODS:
        raise InputError(f"method {spec.name!r} needs the raw samples, which a streamed log does not keep; read the "
                         f"data into memory (backend='memory'), or use one of {', '.join(STATISTICS_METHODS)}")
    system = LinearSystem.coerce(system) if system is not None else None
    t_read = time.perf_counter()
    given = isinstance(data, StreamedData)
    if not given:
        if not isinstance(data, (str, os.PathLike)):
            raise InputError(f"backend={backend!r} reads data files: pass a path, a directory or a glob pattern "
                             f"(got {_describe(data)})")
        window = opts.get("window")
        if backend == "dask":
            from .statistics import dask_client

            with dask_client(scheduler) as client:
                data = stream_statistics(data, window, system=system, rescale=rescale, seed=seed, client=client)
        else:
            data = stream_statistics(data, window, system=system, rescale=rescale, seed=seed)
    system = system if system is not None else data.system
    if system is not None and system.dt is not None:
        raise InputError("the streamed statistics are continuous-time only; the system is discrete-time")
    if spec.model_based and system is None:
        raise InputError(f"method {spec.name!r} is model-based and needs the system (A, B): pass system=(A, B) "
                         "(or a LinearSystem, or a control.StateSpace)")
    _check_shapes(opts, spec.options, data.n, data.m)
    scaling = data.scaling
    window = data.statistics.window
    if opts.get("window") is not None and int(opts["window"]) != window:
        raise InputError(f"window={opts['window']} but the streamed statistics have window {window}")
    problem = Problem(spec.name, data, scaling.system(system), _scaled_options(opts, spec.options, scaling), scaling,
                      callback, {("statistics", window): data.statistics}, seed)
    read_seconds = 0.0 if given else time.perf_counter() - t_read
    # the uncertainty's refits on the same cluster as the reading when it is Dask's
    refits = ("dask", scheduler if isinstance(scheduler, str) else None) if backend == "dask" else ("processes", None)
    result = _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits)
    result.diagnostics["streamed"] = {"backend": backend or "stream", "samples": data.n_samples,
                                      "trajectories": len(data), "read_seconds": read_seconds,
                                      "note": "result.seconds is the fit on the statistics; read_seconds the passes "
                                              "over the files"}
    return result


def _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback,
           refits=("processes", None)):
    """The method's solve, the certificate, the uncertainty and the mapping back to the user's units.

    On one BLAS thread: every matrix of a fit is small (the statistics' factors, at most a few
    hundred columns), and OpenBLAS's threads only contend on them (``statistics.one_blas_thread``).
    """
    from .statistics import one_blas_thread

    with one_blas_thread():
        return _solve_on(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits)


def _solve_on(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits):
    start = time.perf_counter()
    try:
        result = spec.solve(problem)
    except _NUMERICAL_FAILURES as exc:
        raise SolverError(f"{spec.name}: numerical failure ({type(exc).__name__}: {exc}); the data may be "
                          "degenerate or badly scaled", status="numerical-failure") from None
    result.method = spec.name
    result.dt = problem.dt
    if certify:
        from .certificate import apply
        from .certificate import certify as make_certificate

        try:
            apply(result, make_certificate(problem, result, spec))
        except _NUMERICAL_FAILURES as exc:
            result.certificate = None
            result.warnings.append(warning_text(f"the certificate could not be computed ({type(exc).__name__}: "
                                                f"{exc}); the result is not certified", CertificateWarning))
        if spec.refuse_uncertified is not None and result.certificate is not None and not result.certificate.passed:
            refusal = spec.refuse_uncertified(result)
            if refusal:
                raise SolverError(refusal, status="not-certified")
    unc = None
    fit_seconds = time.perf_counter() - start  # the fit and its certificate; the uncertainty is timed apart
    if uncertainty is not None:
        from .uncertainty import estimate_uncertainty

        try:
            unc = estimate_uncertainty(problem, result, spec, uncertainty, level, samples, seed, callback, *refits)
        except IOCError as exc:  # the answer stands; only how sure it is could not be estimated
            result.warnings.append(f"the uncertainty could not be estimated: {exc}")
    if not scaling.is_identity:
        scaling.result(result)
        result.diagnostics["scaling"] = {"dx": scaling.dx, "du": scaling.du, "cost": scaling.c,
                                         "note": "residuals and tolerances are in the scaled units"}
    if unc is not None:
        from .uncertainty import to_user_units

        result.uncertainty = to_user_units(unc, result, scaling)
        result.diagnostics["uncertainty"] = {"note": unc["note"], "failed_resamples": unc["failed"],
                                             "seconds": time.perf_counter() - start - fit_seconds}
    _check_finite(result)
    result.seconds = fit_seconds
    return result
