"""One fit pipeline for every method, in the manner of ``scipy.optimize.minimize``.

:func:`fit` owns, once for all methods: coercion of the data and the system, the size and
time-domain checks, option validation against the method's table, unit normalisation and the
mapping back, the guard against numerical breakdowns and non-finite results, timing and
progress. Each method module contributes one solver over a prepared :class:`Problem`
(docs/design.md §6.2).
"""

from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .assess.certificate import DEFAULT_LEVEL, apply, identified_system
from .assess.certificate import certify as make_certificate
from .assess.uncertainty import BIASED_JACKKNIFE, DEFAULT_SAMPLES, check_request, estimate_uncertainty, to_user_units
from .core.parallel import one_blas_thread
from .data.dataset import as_dataset, describe
from .data.model import MIN_WINDOW, LinearSystem
from .equations.influence import PRECISION_LEVERAGE
from .equations.likelihood import system_bias
from .errors import (
    CertificateWarning,
    InputError,
    IOCError,
    NotIdentifiableError,
    NotPersistentlyExcitingError,
    PrecisionWarning,
    SolverError,
    emit,
    warning_text,
)
from .methods import get_method, validate_options
from .methods.problem import Problem, check_shapes, prepare, scaled_options
from .statistics.hold import check_hold
from .statistics.moments import WINDOW_ROWS
from .statistics.offset import QUIET, operating_point, point_check, utility_offset
from .statistics.streamed import STATISTICS_METHODS, StreamedData, dask_client, stream_statistics

if TYPE_CHECKING:
    from .core.hints import Columns, DataLike, Progress, SystemLike
    from .result import IOCResult

__all__ = ["fit", "Problem", "as_dataset"]


_NUMERICAL_FAILURES = (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError, OverflowError)


def _check_finite(result):
    """Never hand back a non-finite matrix as a result."""
    for key in ("S", "R", "K") + (("P",) if result.P is not None else ()):
        if not np.all(np.isfinite(getattr(result, key))):
            raise SolverError(f"{result.method}: the result has non-finite entries in {key}; nothing is returned "
                              "(the data may be degenerate or outside the range of double precision)",
                              status="non-finite")
    return result


def fit(data: DataLike | None, method: str, system: SystemLike | None = None, *, callback: Progress | None = None,
        rescale: bool = True, certify: bool = True, certificate_level: float = DEFAULT_LEVEL,
        uncertainty: str | None = None, level: float = 0.95, samples: int | None = None, seed: int | None = None,
        hold: str = "auto", backend: str | None = None, scheduler: Any = None, dt: float | None = None,
        columns: Columns | None = None, offset: bool = False, **options: Any) -> IOCResult:
    """Recover the cost ``(S, R)`` of an optimal controller from its data with the named method.

    Parameters
    ----------
    data : Dataset, Trajectory, list of Trajectory, DataFrame, path, TimeResponseData or (t, X, U[, V, xi])
        Expert data (see :func:`as_dataset`). May be ``None`` for methods that accept a given gain alone
        (``sdp`` with ``gain=``).
    method : str
        One of :func:`ioc.method_names`: ``"hippocampal"``, ``"oneshot"``, ``"sdp"``,
        ``"trajectory"``, ``"utility-ls"``.
    system : LinearSystem, control.StateSpace, (A, B) or (A, B, dt), or "identify", optional
        The plant. Needed by the model-based methods (``data.system`` otherwise); used by the
        others to re-solve the recovered cost (the returned ``K`` and ``P``). ``"identify"``:
        the data's own least-squares estimate of ``[A B]`` from the window rows (the one the
        certificate's system check compares a given system with; it needs probed data), stated
        in ``result.diagnostics["system"]`` (in the user's units).
    callback : callable(i, total, note), optional
        Progress.
    rescale : bool, default True
        Run in normalised units (states, inputs and utility scaled by powers of ten when their
        RMS is outside [1e-2, 1e2]) and map the answer back.
    certify : bool, default True
        Attach the certificate (:mod:`ioc.assess.certificate`): a result whose implied gain or equation
        residual exceeds what the data's noise and quadrature explain is returned with
        ``success=False`` (``status="not-certified"``) and a warning saying which figure and by
        how much. Without it ``status`` is ``"not-certified"`` too.
    certificate_level : float, default 0.01
        The certificate's false-alarm rate per fit: on well-specified data it fails at most that
        often, whatever the noise (a test at that level, :mod:`ioc.assess.jackknife`). Smaller
        levels flag fewer good fits and detect less.
    uncertainty : {None, "auto", "bootstrap", "linearized"}
        Estimate elementwise standard errors and ``level`` intervals for S and R
        (:mod:`ioc.assess.uncertainty`): ``result.uncertainty``.
    level : float, default 0.95
    samples : int, default 200
        Bootstrap resamples.
    seed : int, optional
        Seeds every random draw of the fit: the statistics' re-noised rows (which scale the
        methods' rank decisions) and the uncertainty's resamples; the certificate draws nothing.
        ``None`` is a fixed default (0), so a fit repeats exactly.
    hold : {"auto", "smooth", "foh", "zoh"}, default "auto"
        How the recorded input (and probe) moved between samples, which sets how the window
        integrals are computed (:mod:`ioc.statistics.hold`): ``"smooth"`` (a smooth input),
        ``"foh"`` (the probe piecewise linear between samples with the feedback acting
        continuously, as python-control's ``forced_response`` of a closed loop holds its input),
        ``"zoh"`` (the input piecewise constant over each sample interval: a digital controller on
        a continuous plant). A held input is integrated exactly from the interval model its samples
        identify. ``"auto"`` decides from the data, and says ``"smooth"`` when they cannot tell.
        ``result.diagnostics["hold"]`` reports the hold used and how it was decided.
        Discrete-time data are ``"zoh"`` by definition (another explicit hold is an InputError).
    backend : {None, "memory", "stream", "dask"}
        How a path of data files is read. ``None``/``"memory"``: into memory (a :class:`Dataset`);
        ``"stream"``: in record batches, reduced to the statistics as they are read, in memory
        bounded by the batch and chunk sizes (:func:`ioc.statistics.streamed.stream_statistics`);
        ``"dask"``: the same with every file a task on a Dask cluster (``scheduler``: its
        address, or a ``dask.distributed.Client``; default a local cluster). The streamed
        backends serve the methods that work from the statistics (oneshot, utility-ls, sdp,
        hippocampal), continuous time only; ``data`` may also be a
        :class:`~ioc.statistics.streamed.StreamedData` already computed.
    scheduler : str or Client, optional
    dt : float, optional
        The data are discrete-time, sampled every ``dt`` seconds (``--dt``), whatever their form.
    columns : str or dict, optional
        Renames a DataFrame's or a data file's columns to ours, ``{ours: theirs}`` or
        ``"t=time,x1=theta"`` (``--columns``); python-control's names need none.
    offset : bool, default False
        The expert acts around an operating point, ``u = u* - K (x - x*)``, and the cost is in
        deviations from it (``--offset``): ``(x*, u*)`` is estimated first
        (:func:`ioc.statistics.offset.operating_point`: the recorded closed loop's equilibrium and
        the gain regression's intercept), the method fits the data in deviations, and
        ``result.x_ref``, ``result.u_ref`` hold the point (with their standard errors in
        ``result.uncertainty`` when it is asked for). Every method; data in memory only.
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

    See Also
    --------
    method_names, get_method : The methods and their option tables.
    IOCResult : What every method returns.
    lqr : The forward problem: the gain of a given cost.
    compare : Every method on the same data, measured the same way.
    scipy.optimize.minimize : The same pattern of one entry point over named methods.

    Examples
    --------
    Recover the cost of a built-in scenario from its noise-free data:

    >>> import numpy as np
    >>> import ioc
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> result = ioc.fit(scenario.dataset(), "oneshot")
    >>> result.status
    'certified'
    >>> np.round(result.S, 3), np.round(result.R, 3)
    (array([[5., 2., 1.],
           [2., 3., 2.],
           [1., 2., 4.]]), array([[2.]]))
    >>> bool(np.allclose(result.S, scenario.cost.S, rtol=1e-5))
    True

    A model-based method takes the system; options are keywords:

    >>> result = ioc.fit(scenario.dataset(), "sdp", scenario.system)
    >>> ioc.gain_error(result.K, scenario.truth()["K"]) < 1e-8
    True

    An option of another method is an error that names the methods taking it:

    >>> ioc.fit(scenario.dataset(), "oneshot", episodes=3)
    Traceback (most recent call last):
    ...
    ioc.errors.InputError: option 'episodes' does not apply to method 'oneshot'; it is an option of hippocampal
    """

    spec = get_method(method)
    opts = validate_options(spec, options)
    if seed is None:
        seed = 0
    elif isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer or None, got {seed!r}")
    seed = int(seed)
    if isinstance(certificate_level, bool) or not isinstance(certificate_level, (int, float, np.floating)) or not (
            0 < float(certificate_level) < 0.5):
        raise InputError(f"certificate_level must be a number in (0, 0.5), got {certificate_level!r}")
    certify = float(certificate_level) if certify else None
    check_hold(hold)
    if backend not in (None, "memory", "stream", "dask"):
        raise InputError(f"backend must be 'memory', 'stream' or 'dask', got {backend!r}")
    if scheduler is not None and backend != "dask":
        raise InputError("scheduler= applies to backend='dask' only")
    if uncertainty is not None:

        samples = DEFAULT_SAMPLES if samples is None else samples
        check_request(uncertainty, level, samples, spec)
    if not isinstance(offset, (bool, np.bool_)):
        raise InputError(f"offset must be true or false, got {offset!r}")
    if offset and (backend in ("stream", "dask") or isinstance(data, StreamedData)):
        raise InputError("offset=True estimates the operating point from the samples: read the data into memory "
                         "(backend='memory')")
    if backend in ("stream", "dask") or isinstance(data, StreamedData):
        if _identify_requested(system):
            raise InputError("system='identify' reads the data into memory (backend='memory')")
        if dt is not None:
            raise InputError("dt= applies to data read into memory (backend='memory'); the streamed statistics are "
                             "continuous-time only")
        result = _fit_streamed(data, spec, opts, system, backend, scheduler, callback=callback, rescale=rescale,
                               certify=certify, uncertainty=uncertainty, level=level, samples=samples, seed=seed,
                               hold=hold, columns=columns)
        emit(result.warnings, stacklevel=2)
        return result
    if data is not None:
        data = as_dataset(data, dt=dt, columns=columns)
    elif dt is not None or columns is not None:
        raise InputError("dt= and columns= describe data; none were given")
    identify = _identify_requested(system)
    if identify and data is None:
        raise InputError("system='identify' estimates A, B from the data; none were given")
    point = None
    if offset and data is None:
        raise InputError("offset=True estimates the operating point from data; none were given")
    with one_blas_thread():  # the operating point and the hold's detection too, not the solve alone (_solve)
        if offset:
            # the given system (passed, or carried by the data) makes the point several times more precise
            given = None if identify else (LinearSystem.coerce(system) if system is not None else data.system)
            point = operating_point(data, opts.get("window"), hold, given, cross=bool(opts.get("cross")))
            if any(o.name == "offset" for o in spec.options):  # a method that fits the point's remainder itself
                opts = dict(opts, offset=True)
                point = _method_point(point, data, spec, opts, None if identify else system, rescale, seed, hold,
                                      identify)
            elif given is None:
                point = _likelihood_point(point, data, opts, rescale, seed, hold)
            data = point.shift(data)
        problem, scaling = prepare(data, spec, opts, None if identify else system, rescale=rescale,
                                   callback=callback, seed=seed, hold=hold, identify=identify)
        if certify is not None and point is None and data is not None:
            # the certificate's operating-point check reads its rows from the statistics (_point_check)
            problem = dataclasses.replace(problem, point_rows=True)
        if certify is None and uncertainty is None and not identify and not spec.reads_perturbed:
            # a bare fit: of the fresh draw's perturbed totals only the re-noised gain is read (issue 32)
            problem = dataclasses.replace(problem, perturbed=False)
        if identify:
            problem = _identified(problem)
        result = _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, point=point)
    if identify:
        result.diagnostics["system"] = _system_note(problem.system, scaling)
    if point is not None:
        point = _refined_point(point, result, scaling)
        _attach_point(result, point, uncertainty is not None, level)
    if data is not None and data.meta.get("notes"):  # what the reading left out (columns ignored), once more
        result.diagnostics.setdefault("notes", list(data.meta["notes"]))
    emit(result.warnings, stacklevel=2)  # each entry also a Python warning of its category, at the caller
    return result


def _identify_requested(system) -> bool:
    """Whether ``system`` asks for the data's own estimate (``"identify"``); any other string is an error."""
    if isinstance(system, str):
        if system != "identify":
            raise InputError(f"system must be a LinearSystem, (A, B), a control.StateSpace or 'identify', "
                             f"got {system!r}")
        return True
    return False


def _identified(problem):
    """``problem`` with the system its data identify: the least-squares ``[A B]`` on the window rows, its
    errors-in-variables bias removed (:func:`~ioc.equations.likelihood.system_bias`)."""
    stats = problem.statistics()
    system = identified_system(stats, system_bias(stats))
    if system is None:
        raise InputError("system='identify': the data do not determine A, B (the input is a function of the state "
                         "on every window); record probed trajectories, or give the system")
    return dataclasses.replace(problem, system=system)


def _system_note(system, scaling) -> dict:
    """``diagnostics["system"]``: the identified system in the user's units, and how it was obtained."""
    dx, du = np.asarray(scaling.dx, float), np.asarray(scaling.du, float)
    A = system.A * dx[:, None] / dx[None, :]  # the inverse of Ã = Dx⁻¹ A Dx, B̃ = Dx⁻¹ B Du
    B = system.B * dx[:, None] / du[None, :]
    return {"source": "identified", "A": A.tolist(), "B": B.tolist(), "dt": system.dt,
            "note": "the data's own least-squares estimate of [A B] on the window rows (system='identify'), the "
                    "one the certificate's system check compares a given system with"}


def _method_point(point, data, spec, opts, system, rescale, seed, hold, identify):
    """The operating point of a method that fits it with the cost (``mle``: the likelihood's), from the windows'
    estimate ``point``: one solve on the data in deviations from it, without certificate or uncertainty.

    The fit itself then runs in deviations from this point, so that its certificate and uncertainty read the data
    as the answer does (the windows' point is several times less precise, docs/design.md §3.7).
    """
    problem, scaling = prepare(point.shift(data), spec, opts, system, rescale=rescale, seed=seed, hold=hold,
                               identify=identify)
    if identify:
        problem = _identified(problem)
    return _refined_point(point, spec.solve(problem), scaling)


#: Samples up to which an operating point without a system is refined by the likelihood's joint fit.
LIKELIHOOD_POINT_SAMPLES = 50_000


def _likelihood_point(point, data, opts, rescale, seed, hold):
    """The windows' operating point refined by ``mle``'s joint fit of the point and the cost, for a method that
    has no system to estimate it from (docs/design.md §3.7).

    Without a system the windows' regression estimates ``A``, ``B`` beside the constant: its point was 10–40×
    less precise than the bound, and the cost fitted in deviations from it 1.8× the plain expert's error
    (1.00× from this point, F-16 at 1 % noise). Records above :data:`LIKELIHOOD_POINT_SAMPLES`, and data the
    likelihood refuses, keep the windows' point (``diagnostics["offset"]["point"]`` says which).
    """
    samples = sum(tr.k for tr in data.trajectories)
    if point.x_std is not None and point.scale is not None and np.all(
            np.concatenate([point.x_std, point.u_std]) <= QUIET * point.scale):
        # noise-free: the windows' point is exact to rounding, the likelihood's to its model's quadrature
        return dataclasses.replace(point, source="windows (exact to rounding)")
    if samples > LIKELIHOOD_POINT_SAMPLES:
        return dataclasses.replace(point, source="windows (the record is beyond the likelihood's refinement)")
    mle = get_method("mle")
    keep = {o.name for o in mle.options}
    try:
        mopts = validate_options(mle, {k: v for k, v in opts.items() if k in keep and k in ("cross", "window")
                                       and v is not None} | {"offset": True})
        # two solves, as mle's own fit: the first moves the windows' point most of the way, the second (from
        # there) removes what the first's start left (one alone left the cost 1.21× the plain error, two 1.00×)
        refined = point
        for _ in range(2):
            refined = _method_point(refined, data, mle, mopts, None, rescale, seed, hold, False)
    except (IOCError, *_NUMERICAL_FAILURES) as exc:
        return dataclasses.replace(point, source=f"windows (the likelihood's refinement failed: {exc})"[:200])
    # the utility's constant again at the moved point (at the windows' it absorbed their point's error: the
    # cost then came back 1.21× the plain error, 1.00× with it re-estimated)
    xi0 = utility_offset(data, refined.x, refined.u, bool(opts.get("cross")))
    return dataclasses.replace(refined, source="likelihood", xi_offset=xi0)


def _refined_point(point, result, scaling):
    """``point`` moved by what the method's own fit of it added (``extras["point"]``, in the solver's units), with
    that fit's standard errors where it states them (the likelihood's, of the point it estimated)."""
    moved = result.extras.get("point") if isinstance(result.extras, dict) else None
    if moved is None:
        return point
    dx, du = np.asarray(moved["x"], float) * scaling.dx, np.asarray(moved["u"], float) * scaling.du
    out = dataclasses.replace(point, x=point.x + dx, u=point.u + du)
    if moved.get("x_std") is not None:
        out = dataclasses.replace(out, x_std=np.asarray(moved["x_std"], float) * scaling.dx,
                                  u_std=np.asarray(moved["u_std"], float) * scaling.du)
    return out


def _attach_point(result, point, with_uncertainty: bool, level: float) -> None:
    """``x_ref``, ``u_ref`` on the result, their standard errors and intervals with its uncertainty."""
    from .core.distributions import normal_quantile

    result.x_ref, result.u_ref = point.x.copy(), point.u.copy()
    result.diagnostics["offset"] = point.as_dict()
    if with_uncertainty and result.uncertainty is not None and point.x_std is not None:
        z = float(normal_quantile(0.5 + level / 2))
        for key, est, std in (("x_ref", point.x, point.x_std), ("u_ref", point.u, point.u_std)):
            result.uncertainty[f"{key}_std"] = std
            result.uncertainty[f"{key}_lower"] = est - z * std
            result.uncertainty[f"{key}_upper"] = est + z * std


def _fit_streamed(data, spec, opts, system, backend, scheduler, *, callback, rescale, certify, uncertainty, level,
                  samples, seed, hold="auto", columns=None):
    """:func:`fit` on statistics streamed from files (or given as a :class:`StreamedData`)."""
    import os


    if spec.name not in STATISTICS_METHODS:
        raise InputError(f"method {spec.name!r} needs the raw samples, which a streamed log does not keep; read the "
                         f"data into memory (backend='memory'), or use one of {', '.join(STATISTICS_METHODS)}")
    system = LinearSystem.coerce(system) if system is not None else None
    t_read = time.perf_counter()
    given = isinstance(data, StreamedData)
    if given and columns is not None:
        raise InputError("columns= renames the columns of data files; the streamed statistics are computed already")
    if not given:
        if not isinstance(data, (str, os.PathLike)):
            raise InputError(f"backend={backend!r} reads data files: pass a path, a directory or a glob pattern "
                             f"(got {describe(data)})")
        window = opts.get("window")
        if backend == "dask":

            with dask_client(scheduler) as client:
                data = stream_statistics(data, window, system=system, rescale=rescale, seed=seed, client=client,
                                         hold=hold, columns=columns)
        else:
            data = stream_statistics(data, window, system=system, rescale=rescale, seed=seed, hold=hold,
                                     columns=columns)
    system = system if system is not None else data.system
    if system is not None and system.dt is not None:
        raise InputError("the streamed statistics are continuous-time only; the system is discrete-time")
    if spec.model_based and system is None:
        raise InputError(f"method {spec.name!r} is model-based and needs the system (A, B): pass system=(A, B) "
                         "(or a LinearSystem, or a control.StateSpace)")
    check_shapes(opts, spec.options, data.n, data.m)
    scaling = data.scaling
    window = data.statistics.window
    if opts.get("window") is not None and int(opts["window"]) != window:
        raise InputError(f"window={opts['window']} but the streamed statistics have window {window}")
    made = data.statistics.hold.get("hold")
    if hold != "auto" and made is not None and hold != made:
        raise InputError(f"hold={hold!r} but the streamed statistics were computed for hold {made!r}")
    problem = Problem(spec.name, data, scaling.system(system), scaled_options(opts, spec.options, scaling), scaling,
                      callback, {("statistics", window): data.statistics}, seed, hold)
    read_seconds = 0.0 if given else time.perf_counter() - t_read
    # the uncertainty's refits on the same cluster as the reading when it is Dask's
    refits = ("dask", scheduler if isinstance(scheduler, str) else None) if backend == "dask" else ("processes", None)
    result = _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits)
    result.diagnostics["streamed"] = {"backend": backend or "stream", "samples": data.n_samples,
                                      "trajectories": len(data), "read_seconds": read_seconds,
                                      "note": "result.seconds is the fit on the statistics; read_seconds the passes "
                                              "over the files"}
    return result


def _hold_diagnostics(problem) -> dict:
    """``diagnostics["hold"]``: the input hold the data's rows assume and how it was decided."""
    if problem.dataset is None:
        return {"hold": None, "requested": problem.hold, "how": "no data"}
    return dict(problem.statistics().hold)


def _solve(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback,
           refits=("processes", None), point=None):
    """The method's solve, the certificate, the uncertainty and the mapping back to the user's units.

    On one BLAS thread: every matrix of a fit is small (the statistics' factors, at most a few
    hundred columns), and OpenBLAS's threads only contend on them (:func:`ioc.core.parallel.one_blas_thread`).
    """

    if uncertainty is not None:  # what the solve builds for it alone (mle's sandwich) only where it is asked for
        problem = dataclasses.replace(problem, uncertainty=uncertainty)
    with one_blas_thread():
        try:
            return _solve_on(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits,
                             point)
        except (NotIdentifiableError, SolverError) as exc:
            note = _sampling_note(problem, exc)
            if note:
                exc.args = (f"{exc.args[0]}; {note}",) + exc.args[1:]
            raise


#: A continuous-time refusal names the sampling as its cause where the windows' estimated quadrature error
#: exceeds this (relative to the window rows) and the data's noise.
QUADRATURE_NOTE = 1e-3


def _sampling_note(problem, exc) -> str | None:
    """What a refusal owes to the sampling, when it does (docs/design.md §4.2): too few windows, quadrature error.

    A regressor's rank cannot exceed its windows, so a record with fewer windows than twice the unknowns
    (at the shortest window, :func:`~ioc.statistics.moments.auto_window`) is short, whatever its probe; and
    in continuous time, a window quadrature error above the data's noise is the sampling's (the integrals'
    error grows with the sampling interval): the remedy then is to sample faster, not to probe more.
    """
    data = problem.dataset
    if data is None or getattr(data, "statistics", None) is not None:
        return None
    try:
        L, shortest = problem.window, 1 if problem.dt is not None else MIN_WINDOW
        windows = sum(max(tr.k - 1, 0) // L for tr in data)
        most = sum(max(tr.k - 1, 0) // shortest for tr in data)
        needed = getattr(exc, "needed", None)
        if isinstance(exc, NotPersistentlyExcitingError) and needed and windows < WINDOW_ROWS * needed:
            return (f"the record is short: its samples give {windows} windows of {L} sample intervals, and at most "
                    f"{most} of any length, for the {needed} unknowns — record longer trajectories, or sample faster")
        if problem.dt is not None or "window" not in problem.options:
            return None
        rel = problem.relative_noise()
    except (IOCError, *_NUMERICAL_FAILURES):
        return None
    quad = rel["quadrature"]
    if quad < QUADRATURE_NOTE or quad <= max(rel["windows"], rel["gain"]):
        return None
    dt = float(np.median(np.concatenate([np.diff(tr.t) for tr in data])))
    return (f"the window integrals' quadrature error (about {100 * quad:.2g} % of the window equations at the "
            f"sampling interval {dt:.3g} in the data's time units) exceeds their noise: the sampling is too coarse "
            "for the continuous-time equations — sample faster")


#: Stated precision (relative) at and beyond which an answer carries no information about the cost.
UNDETERMINED = 1.0


def _refuse_undetermined(spec, certificate, weak=None) -> None:
    """An answer whose stated precision is 100 % or worse is no answer: refuse it (exit 3).

    ``weak``: the refusal of the fit with its weak directions counted as open (:func:`_keep_weak`), whose
    directions the message names.
    """
    worst = max(certificate.precision.items(), key=lambda kv: kv[1], default=(None, 0.0))
    if worst[1] >= UNDETERMINED:
        exact = (certificate.system_precision or {}).get("noise") or {}
        if exact and max(exact.values()) < UNDETERMINED:  # the system's own uncertainty decides, not the noise
            raise NotIdentifiableError(
                f"{spec.name}: the data determine the cost only to about {100 * worst[1]:.0f} % ({worst[0]} moves by "
                f"that much within what the data confirm of the {certificate.system_precision.get('source', 'given')}"
                f" system; with the system held exact it would be {100 * exact.get(worst[0], 0.0):.2g} %), so the "
                "answer says nothing about it; a model-free method (oneshot, utility-ls) does not need the system, "
                "and more strongly probed data confirm it better", dimension=getattr(weak, "dimension", None))
        kept = "" if weak is None else (f" with the {_weak_count(weak)} that are below the noise along them "
                                        "kept")
        raise NotIdentifiableError(
            f"{spec.name}: the data determine the cost only to about {100 * worst[1]:.0f} % ({worst[0]} moves by "
            f"that much under their noise and quadrature error{kept}), so the answer says nothing about it; record "
            "longer or better-excited trajectories, measure the utility on more samples, or lower the noise",
            dimension=getattr(weak, "dimension", None))


def _weak_count(exc) -> str:
    """"1 direction" / "3 directions" of a weak-direction refusal (its ``dimension``)."""
    d = getattr(exc, "dimension", None)
    return "directions" if d is None else f"{d} direction{'s' if d != 1 else ''}"


#: The methods retried with their weak directions kept (their rank decisions follow ``Problem.keep_weak``;
#: utility-ls's do too, but its own answer is the test that allows the retry).
KEEPS_WEAK = ("oneshot", "hippocampal", "sdp")


def _keep_weak(problem, spec, exc, certify):
    """``(problem, result)`` of a fit refused for directions its noise swamps, refitted with them kept.

    A direction whose singular value is below what the data's noise puts along it counts as open,
    and a fit that finds one refuses. Where the utility rows alone determine ``S`` and ``R`` (utility-ls
    answers them, certified: :func:`_utility_determines`) the refusal is wrong:
    with them kept the answer's error is what the certificate's stated precision says
    (``comparisons/weak_excitation.py``). So the fit is repeated with the ranks decided as for
    noise-free data (``Problem.keep_weak``); its certificate then judges it and its stated precision
    must stay under :data:`UNDETERMINED`. The refusal stands without a certificate (no precision to
    state), where utility-ls refuses or fails its certificate, with a cross term, and where the refit
    refuses too (directions open even to rounding: no probe, no utility).
    """
    if (certify is None or spec.name not in KEEPS_WEAK or problem.dataset is None or problem.keep_weak
            or problem.options.get("cross")
            or isinstance(exc, NotPersistentlyExcitingError) or not _utility_determines(problem, certify)):
        raise exc
    weak = dataclasses.replace(problem, keep_weak=True)
    try:
        return weak, spec.solve(weak)
    except (IOCError, *_NUMERICAL_FAILURES):
        raise exc from None


def _utility_determines(problem, certify) -> bool:
    """Whether the utility rows alone determine ``S`` and ``R``: utility-ls answers, certified, under the limit.

    Then keeping the window equations' weak directions moves ``S`` and ``R`` only by what the precision
    states. Where the utility rows do not, the weak directions carry the cost, and the jackknife does not
    see an errors-in-variables fit's bias along them: a state that records only sensor noise gave answers
    50 % off with a stated precision of 0.1 % (tests/weak_directions_test.py), and a probe of 3 % on a
    random plant (n = 6, m = 2; utility-ls: 633 %) answers 567 % off with a stated 96 %.
    """
    via = get_method("utility-ls")
    try:
        options = validate_options(via, {})
        plain = Problem(via.name, problem.dataset, problem.system, options, problem.scaling, None, problem._cache,
                        problem.seed, problem.hold, point_rows=problem.point_rows)
        certificate = _certify(plain, plain.solve_with(via, options), via, certify)
    except (IOCError, *_NUMERICAL_FAILURES):
        return False
    return bool(certificate.passed) and max(certificate.precision.values(), default=np.inf) < UNDETERMINED


def _weak_note(spec, exc, certificate) -> str:
    """The precision statement of an answer that kept its weak directions (a :class:`~ioc.PrecisionWarning`)."""
    p = certificate.precision
    verb = "is" if getattr(exc, "dimension", None) == 1 else "are"
    return (f"{spec.name}: the data determine the cost only weakly: {_weak_count(exc)} of its equations {verb} below "
            f"the noise along them (counted as open, they would leave the cost not identifiable); with them kept "
            f"the noise and quadrature error move S by about {100 * p.get('S', 0.0):.2g} % and R by about "
            f"{100 * p.get('R', 0.0):.2g} % (one standard error); record longer or better-excited trajectories "
            "for a sharper answer")


#: Methods whose analytic sandwich is that of a linear least squares of the block statistics: their
#: stated precision takes the sandwich at CR2 (:data:`~ioc.equations.influence.PRECISION_LEVERAGE`).
LEAST_SQUARES_SANDWICH = ("oneshot", "utility-ls")


def _sandwich_precision(problem, result, spec, certificate) -> None:
    """Raise the stated precision to the linearized uncertainty's spread where the method has one.

    The certificate's influence jackknife over 16 groups understates a single entry's spread
    (its 95 % intervals covered 0.76–0.89 on the F-16 at 1 % noise); the analytic cluster
    sandwich over all blocks (oneshot, utility-ls, the trajectory fit) is cheap. The precision is
    the larger of the two, the sandwich's spread with the certificate's bias part (the quadrature
    and errors-in-variables moves) added in quadrature, as the certificate's own precision adds it.
    A least squares' sandwich enters at CR2, the unbiased variance of a least squares (CR3, the
    intervals', overstated its root mean square error 1.2–1.7 times on white noise:
    docs/design.md §8).
    """
    if not certificate.precision or problem.dataset is None or spec.influence is None or (
            problem.options.get("normalize") is not None or problem.options.get("R_fixed") is not None):
        return
    leverage = PRECISION_LEVERAGE if spec.name in LEAST_SQUARES_SANDWICH else None
    try:
        unc = estimate_uncertainty(problem, result, spec, "linearized", backend="serial", leverage=leverage)
    except IOCError:
        return
    tiny = np.finfo(float).tiny
    for key, X in (("S", result.S), ("R", result.R)):
        spread = float(np.linalg.norm(unc[f"{key}_std"]) / max(np.linalg.norm(X), tiny))
        if np.isfinite(spread):
            spread = float(np.hypot(spread, certificate.precision_bias.get(key, 0.0)))
            certificate.precision[key] = max(float(certificate.precision.get(key, 0.0)), spread)


def _without_cross(problem, result):
    """The problem and the answer seen through ``w = u + R⁻¹N'x``: a cost without a cross term.

    ``x'Sx + 2x'Nu + u'Ru = x'(S - NR⁻¹N')x + w'Rw`` and ``Ax + Bu = (A - BL)x + Bw`` with
    ``L = R⁻¹N'``: the data recorded as ``(x, w, ξ)`` come from the expert ``w = -(K - L)x + v``,
    optimal for ``(S - NR⁻¹N', R)`` (positive semidefinite: the Schur complement of the block)
    on ``(A - BL, B)``. The certificate of a fit with a cross term is that of this problem, at the
    returned ``L``; its refit without the cross term supplies what the figures need.
    """
    from dataclasses import replace

    from .data.dataset import Dataset
    from .data.model import Trajectory

    S, R, N = result.S, result.R, result.N
    L = np.linalg.solve(R, N.T)
    ds = problem.dataset
    data = None if ds is None else Dataset(tuple(Trajectory(tr.t, tr.X, tr.U + tr.X @ L.T, tr.V, tr.xi, name=tr.name)
                                                 for tr in ds.trajectories), None, dict(ds.meta), ds.dt)
    system = problem.system
    if system is not None:
        system = LinearSystem(system.A - system.B @ L, system.B, system.dt)
    options = dict(problem.options, cross=False, cross_fitted=True)  # the certificate's form test knows N
    if options.get("gain") is not None:
        options["gain"] = np.asarray(options["gain"], float).reshape(L.shape) - L
    plain = Problem(problem.method, data, system, options, problem.scaling, None, {}, problem.seed, problem.hold)
    Sw = S - N @ L
    mapped = replace(result, S=(Sw + Sw.T) / 2, K=result.K - L, N=None, warnings=[], diagnostics={}, extras={})
    return plain, mapped


def _certify(problem, result, spec, certify):
    """The certificate of ``result`` (of a fit with a cross term: on the problem without it, :func:`_without_cross`)."""
    if result.N is None:
        certificate = make_certificate(problem, result, spec, certify)
        _sandwich_precision(problem, result, spec, certificate)
        return certificate
    plain, mapped = _without_cross(problem, result)
    try:  # the figures' own least squares (the influence, a constrained answer's move) from the refit
        refit = spec.solve(plain)
        mapped.extras = refit.extras
    except IOCError:
        refit = None
    certificate = make_certificate(plain, mapped, spec, certify)
    if refit is not None:
        _sandwich_precision(plain, mapped, spec, certificate)
    # a model-free fit's refits fit N again; a model-based one's hold it (on the given system a free N meets
    # the gain exactly: refits that fit it leave that figure at the solver's rounding)
    refits = "hold N fixed" if spec.model_based else "fit N again"
    certificate.notes.append(f"certified without the cross term, through w = u + R⁻¹N'x at the returned N; its "
                             f"refits {refits}, and the precision is that of S - NR⁻¹N' and R")
    return certificate


def _cross_hint(problem, spec, certify) -> str | None:
    """Whether a cost with a cross term explains data that fail the certificate (a refit with ``cross=True``).

    A method without the option (every built-in method has it since issue 33; a method added without
    it) is stood in for by one that has it on the same data: sdp where a system is given, else oneshot.
    """
    if problem.dataset is None:
        return None
    via = spec
    if not any(o.name == "cross" for o in spec.options):
        via = get_method("sdp" if problem.system is not None else "oneshot")
    try:
        if via is spec:
            plain, options = problem, dict(problem.options, cross=True)
        else:
            options = validate_options(via, {"cross": True})
            plain = Problem(via.name, problem.dataset, problem.system, options, problem.scaling, None, {},
                            problem.seed, problem.hold)
        result = plain.solve_with(via, options)
        passed = _certify(plain, result, via, certify).passed
    except (IOCError, *_NUMERICAL_FAILURES):
        return None
    if not passed:
        return None
    if via is spec:
        return (f"a cost with a cross term x'Sx + 2x'Nu + u'Ru explains the data: refitted with cross=True "
                f"(--cross), {spec.name} passes the certificate")
    return (f"a cost with a cross term x'Sx + 2x'Nu + u'Ru explains the data: {via.name} with cross=True "
            f"(--method {via.name} --cross) passes the certificate ({spec.name} does not take the option)")


#: Standard errors from zero beyond which an operating point is tried as the explanation of a failed certificate.
OFFSET_Z = 5.0


def _offset_hint(problem, spec, certify, scaling) -> str | None:
    """Whether an operating point explains data that fail the certificate (a refit in deviations from it)."""
    if problem.dataset is None:
        return None
    try:
        point = operating_point(problem.dataset, problem.window, problem.hold,
                                cross=bool(problem.options.get("cross")))
        if point.significance() < OFFSET_Z:
            return None
        shifted = Problem(problem.method, point.shift(problem.dataset), problem.system, problem.options,
                          problem.scaling, None, {}, problem.seed, problem.hold)
        passed = _certify(shifted, spec.solve(shifted), spec, certify).passed
    except (IOCError, *_NUMERICAL_FAILURES):
        return None
    if not passed:
        return None
    x, u = point.x * scaling.dx, point.u * scaling.du  # the user's units

    def show(v):
        return "[" + ", ".join(f"{e:.4g}" for e in v) + "]"

    return (f"an expert around an operating point explains the data: the data put it at x* = {show(x)}, "
            f"u* = {show(u)}; refitted in deviations from it (offset=True, --offset), {spec.name} passes the "
            "certificate")


def _point_allowance(problem, result, point, scaling) -> float:
    """The relative utility residual an error of three standard errors in the estimated operating point explains.

    A shift ``δ`` of the point moves the utility of the deviations by ``2 z'Sδx + 2 v'Rδu`` (to first
    order): part of what the certificate's utility figures see is the point's error, not the cost's.
    """
    if point is None or point.x_std is None or problem.dataset is None:
        return 0.0
    dx, du = 3 * point.x_std / scaling.dx, 3 * point.u_std / scaling.du
    num = den = 0.0
    for tr in problem.dataset.trajectories:
        if tr.xi is None:
            continue
        mask = np.isfinite(tr.xi)
        shift = 2 * (np.abs(tr.X[mask] @ result.S) @ dx + np.abs(tr.U[mask] @ result.R) @ du)
        num += float(shift @ shift)
        den += float(tr.xi[mask] @ tr.xi[mask])
    return float(np.sqrt(num / den)) if den > 0 else 0.0


def _allow_point(certificate, allowance) -> None:
    """Widen the utility figures' tolerances by what the operating point's own error explains."""
    if allowance <= 0:
        return
    for name in ("utility-fit",):
        c = certificate.checks.get(name)
        if c is not None:
            c["tolerance"] = float(c["tolerance"] + allowance)
            c["passed"] = bool(c["value"] <= c["tolerance"])
    if certificate.family == "utility" and certificate.residual_tolerance is not None:
        certificate.residual_tolerance += allowance
        if "utility" in certificate.checks:
            certificate.checks["utility"]["tolerance"] = float(certificate.residual_tolerance)
            certificate.checks["utility"]["passed"] = bool(certificate.residual <= certificate.residual_tolerance)
    certificate.passed = bool(
        (certificate.gain_error is None or certificate.gain_error <= certificate.gain_tolerance)
        and (certificate.residual is None or certificate.residual <= certificate.residual_tolerance)
        and all(c.get("passed", True) for c in certificate.checks.values()))
    certificate.notes.append(f"the utility figures allow {allowance:.2g} (relative) for the estimated operating "
                             "point's error (three standard errors)")


def _point_check(problem, certificate, certify, scaling) -> None:
    """Fail the certificate of a fit without ``offset`` whose data put an operating point away from zero.

    The expert's input has an intercept, or its closed loop rests away from the origin, by more than
    the jackknife's standard errors allow at the certificate's level (Bonferroni over the ``n + m``
    entries): no expert ``u = -Kx`` gives such data.
    """
    from .core.distributions import student_quantile

    if problem.dataset is None:
        return
    try:
        rows = problem.statistics().point_rows if problem.point_rows else None
        point = point_check(problem.dataset, problem.window, problem.hold, rows)
    except (IOCError, *_NUMERICAL_FAILURES):
        return
    if point.x_std is None:
        return
    k = point.x.size + point.u.size
    limit = float(student_quantile(1 - certify / (2 * k), point.groups - 1))
    z = point.significance()
    passed = bool(z <= limit)
    x, u = point.x * scaling.dx, point.u * scaling.du

    def show(v):
        return "[" + ", ".join(f"{e:.4g}" for e in v) + "]"

    certificate.checks["operating-point"] = {
        "value": z, "tolerance": limit, "passed": passed,
        "message": (f"the data rest at an operating point away from zero: x* = {show(x)}, u* = {show(u)} "
                    f"({z:.3g} standard errors, beyond {limit:.2g}); an expert u = u* - K(x - x*) is not "
                    "u = -Kx — fit it with offset=True (--offset)")}
    if not passed:
        certificate.passed = False


def _solve_on(problem, spec, scaling, certify, uncertainty, level, samples, seed, callback, refits, point=None):
    start = time.perf_counter()
    weak = None  # the refusal for directions the noise swamps, where the fit was repeated with them kept
    try:
        try:
            result = spec.solve(problem)
        except NotIdentifiableError as exc:
            problem, result = _keep_weak(problem, spec, exc, certify)
            weak = exc
    except _NUMERICAL_FAILURES as exc:
        raise SolverError(f"{spec.name}: numerical failure ({type(exc).__name__}: {exc}); the data may be "
                          "degenerate or badly scaled", status="numerical-failure") from None
    result.method = spec.name
    result.dt = problem.dt
    result.diagnostics["hold"] = _hold_diagnostics(problem)
    if certify is not None:
        try:
            certificate = _certify(problem, result, spec, certify)
            if point is not None:
                _allow_point(certificate, _point_allowance(problem, result, point, scaling))
            else:
                _point_check(problem, certificate, certify, scaling)
            # a failed certificate says more (no cost of this form explains the data), and a spent budget's
            # answer is imprecise because the solve stopped, not because of the data
            if certificate.passed and result.converged:
                _refuse_undetermined(spec, certificate, weak)
            apply(result, certificate)
            if weak is not None:
                result.warnings.append(warning_text(_weak_note(spec, weak, certificate), PrecisionWarning))
                result.diagnostics["weak_directions"] = getattr(weak, "dimension", None)
            if not certificate.passed:
                # what would explain the data: an operating point (where the data put one), else a cross
                # term (where the measured utility has terms a cost without one lacks)
                hint = _offset_hint(problem, spec, certify, scaling)
                if hint is None and result.N is None and not certificate.checks.get("utility-fit", {}).get(
                        "passed", True):
                    hint = _cross_hint(problem, spec, certify)
                if hint:
                    result.warnings.append(warning_text(hint, CertificateWarning))
        except _NUMERICAL_FAILURES as exc:
            if weak is not None:  # no precision to state for the weak directions kept
                raise weak from None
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

        try:
            unc = estimate_uncertainty(problem, result, spec, uncertainty, level, samples, seed, callback, *refits)
        except IOCError as exc:  # the answer stands; only how sure it is could not be estimated
            result.warnings.append(f"the uncertainty could not be estimated: {exc}")
        if unc is not None and unc["method"] == "linearized" and (
                spec.influence is not None or spec.name in BIASED_JACKKNIFE) and (
                result.certificate is not None and result.certificate.bias):
            # an analytic sandwich's (and sdp's and hippocampal's jackknife's) standard errors hold the certificate's
            # bias (quadrature, errors in the variables) beside the noise, in quadrature as the stated precision does
            # (design §8)
            unc["bias"] = {k: np.abs(v) for k, v in result.certificate.bias.items()}
            unc["note"] += ("; with the certificate's bias estimate (quadrature, errors in the variables) in "
                            "quadrature")
    if not scaling.is_identity:
        scaling.result(result)
        result.diagnostics["scaling"] = {"dx": scaling.dx, "du": scaling.du, "cost": scaling.c,
                                         "note": "residuals and tolerances are in the scaled units"}
    if unc is not None:

        result.uncertainty = to_user_units(unc, result, scaling)
        result.diagnostics["uncertainty"] = {"note": unc["note"], "failed_resamples": unc["failed"],
                                             "seconds": time.perf_counter() - start - fit_seconds}
    _check_finite(result)
    result.seconds = fit_seconds
    return result
