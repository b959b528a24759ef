"""Exception types of the toolkit.

Every error a user can meet is one of these. The command line maps them to exit codes
(docs/design.md §5): :class:`InputError` → 2, :class:`NotIdentifiableError` (and its subclass
:class:`NotPersistentlyExcitingError`) → 3, :class:`SolverError` (and
:class:`DivergenceError`) → 4.
"""

from __future__ import annotations

import warnings as _warnings


class IOCError(Exception):
    """Base class of every error raised by :mod:`ioc`.

    Attributes
    ----------
    exit_code : int
        The ``ioc`` command's exit status for this error (1 here; each subclass sets its own).

    See Also
    --------
    InputError, NotIdentifiableError, SolverError : The errors a fit raises.
    IOCWarning : The base class of the warnings.

    Examples
    --------
    One ``except`` clause catches every error of the package:

    >>> import ioc
    >>> try:
    ...     ioc.fit(None, "newton")
    ... except ioc.IOCError as exc:
    ...     print(type(exc).__name__, exc.exit_code)
    InputError 2
    """

    exit_code = 1


class InputError(IOCError, ValueError):
    """Invalid input: a malformed array, file, option or command-line argument.

    Also a :class:`ValueError`, so code that expects NumPy's or SciPy's convention catches it.
    The message names the argument, the file, line and column, or the option at fault.

    See Also
    --------
    IOCError : The base class.
    ioc.read_csv : Its errors name the file, the line and the column.

    Examples
    --------
    >>> import ioc
    >>> try:
    ...     ioc.fit(None, "newton")
    ... except ioc.InputError as exc:
    ...     print(exc)
    unknown method 'newton'; choose from hippocampal, mle, oneshot, sdp, trajectory, utility-ls
    >>> issubclass(ioc.InputError, ValueError)
    True
    """

    exit_code = 2


class NotIdentifiableError(IOCError):
    """The data do not determine the answer (the cost is not identifiable).

    Parameters
    ----------
    message : str
    dimension : int, optional
        Dimension of the family of costs the data leave open, when known, counted as every method
        counts it: up to scale where no utility fixes the scale (the directions left open less
        one), as :func:`identifiability_report`'s ``undetermined_from_gain`` and the formula
        ``(n−m)(n−m+1)/2 + m − 1``; with utility, every open direction.

    See Also
    --------
    NotPersistentlyExcitingError : The subclass for a rank-deficient regressor.
    identifiability_report : What given data determine, before fitting.

    Examples
    --------
    States that span one direction of two determine no gain:

    >>> import numpy as np
    >>> import ioc
    >>> flat = ioc.Trajectory(np.linspace(0.0, 0.4, 5), np.ones((5, 2)), np.ones((5, 1)))
    >>> try:
    ...     ioc.estimate_gain(ioc.Dataset([flat]))
    ... except ioc.NotIdentifiableError as exc:
    ...     print(exc)  # doctest: +NORMALIZE_WHITESPACE
    the states span only 1 of 2 directions, so the expert gain cannot be estimated; record
    trajectories from more initial states
    """

    exit_code = 3

    def __init__(self, message, *, dimension=None):
        super().__init__(message)
        self.dimension = dimension


class NotPersistentlyExcitingError(NotIdentifiableError):
    """The data-driven regressor is rank deficient: the data carry no probing signal.

    Parameters
    ----------
    message : str
    rank, needed : int, optional
        The regressor's rank and the rank the method needs.

    See Also
    --------
    NotIdentifiableError : The base class.
    SinusoidProbe : A probing signal that excites the data.

    Examples
    --------
    The pure expert trajectory of a scenario (no probe) is not enough for oneshot:

    >>> import ioc
    >>> expert = ioc.get_scenario("f16-nondiagonal").dataset()[0]
    >>> try:
    ...     ioc.fit(ioc.Dataset([expert]), "oneshot")
    ... except ioc.NotPersistentlyExcitingError as exc:
    ...     print(exc.rank, exc.needed)
    6 9
    """

    def __init__(self, message, *, rank=None, needed=None):
        super().__init__(message)
        self.rank = rank
        self.needed = needed


class SolverError(IOCError):
    """A numerical solver failed (infeasible problem, IPOPT failure, ...).

    Parameters
    ----------
    message : str
    status : str, optional
        A short machine-readable reason, e.g. ``"lqr-failed"`` or ``"non-finite"``.

    See Also
    --------
    DivergenceError : The subclass for an iteration that diverged.
    lqr : Raises it when the Riccati equation has no stabilising solution.

    Examples
    --------
    An input that moves no state leaves the Riccati equation without a stabilising solution:

    >>> import numpy as np
    >>> import ioc
    >>> try:
    ...     ioc.lqr((np.eye(2), np.zeros((2, 1))), np.eye(2), 1.0)
    ... except ioc.SolverError as exc:
    ...     print(exc.status)
    lqr-failed
    """

    exit_code = 4

    def __init__(self, message, *, status=None):
        super().__init__(message)
        self.status = status


class DivergenceError(SolverError):
    """An iterative method diverged.

    Parameters
    ----------
    message : str
    episode : int, optional
        The episode (iteration) at which the divergence was detected.
    status : str, default "diverged"

    See Also
    --------
    SolverError : The base class; catch it to handle every solver failure.
    ConvergenceWarning : An iteration that stopped without diverging.

    Examples
    --------
    >>> import ioc
    >>> exc = ioc.DivergenceError("hippocampal: the value kernel grew without bound", episode=7)
    >>> isinstance(exc, ioc.SolverError), exc.status, exc.episode, exc.exit_code
    (True, 'diverged', 7, 4)
    """

    def __init__(self, message, *, episode=None, status="diverged"):
        super().__init__(message, status=status)
        self.episode = episode


class OutputError(IOCError):
    """An output could not be written (disk full, permission lost, a device that refuses data)."""

    exit_code = 1


class IOCWarning(UserWarning):
    """Base class of every warning :mod:`ioc` emits (each entry of a result's ``warnings``).

    :func:`ioc.fit` emits each entry of ``result.warnings`` as a Python warning of its category,
    so the standard :mod:`warnings` filters select, silence or escalate them.

    See Also
    --------
    CertificateWarning, PrecisionWarning, ConvergenceWarning : The categories.
    warnings.catch_warnings : Record or silence them around a fit.

    Examples
    --------
    A hippocampal fit stopped at a budget of three episodes warns, and the warning is recorded
    like any other:

    >>> import warnings
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always", ioc.IOCWarning)
    ...     result = ioc.fit(data, "hippocampal", episodes=3, alpha=0.5)
    >>> [issubclass(w.category, ioc.IOCWarning) for w in caught]
    [True]
    >>> result.status
    'not-converged'
    """


class CertificateWarning(IOCWarning):
    """The certificate failed: a figure or a check beyond what the data's noise explains.

    The result comes back with ``success=False`` and ``status="not-certified"``.

    See Also
    --------
    IOCWarning : The base class.
    ioc.IOCResult.certificate : The figures and the tolerances.

    Examples
    --------
    Make a failed certificate an error where an uncertified answer must not pass:

    >>> import warnings
    >>> import ioc
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("error", ioc.CertificateWarning)
    ...     result = ioc.fit(ioc.get_scenario("f16-nondiagonal").dataset(), "utility-ls")
    >>> result.success
    True
    """


class PrecisionWarning(IOCWarning):
    """The data determine the cost only to a stated precision (leaves ``converged`` and ``success`` alone).

    See Also
    --------
    IOCWarning : The base class.
    ioc.fit : ``uncertainty=`` gives the elementwise standard errors.

    Examples
    --------
    A precision statement informs and does not fail the fit; a script may silence it alone:

    >>> import warnings
    >>> import ioc
    >>> issubclass(ioc.PrecisionWarning, ioc.IOCWarning)
    True
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore", ioc.PrecisionWarning)
    ...     result = ioc.fit(ioc.get_scenario("f16-nondiagonal").dataset(), "oneshot")
    >>> result.status
    'certified'
    """


class ConvergenceWarning(IOCWarning):
    """The method's solve stopped before its stopping test was met (a budget, a drift).

    The result comes back with ``converged=False`` and ``status="not-converged"``.

    See Also
    --------
    IOCWarning : The base class.
    DivergenceError : Raised instead when the iteration diverges.

    Examples
    --------
    >>> import warnings
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always", ioc.IOCWarning)
    ...     result = ioc.fit(data, "hippocampal", episodes=3, alpha=0.5)
    >>> [w.category.__name__ for w in caught], result.converged
    (['ConvergenceWarning'], False)
    """


class DataWarning(IOCWarning):
    """The data were read with something left out: columns that name no role of ours (docs/design.md §8).

    Emitted once where the data are read (:func:`ioc.read_csv`, a DataFrame given to
    :func:`ioc.fit` or :class:`ioc.Dataset`); the note is also kept in ``dataset.meta["notes"]`` and
    in the result's ``diagnostics["notes"]``.

    See Also
    --------
    IOCWarning : The base class.
    ioc.read_csv : ``columns=`` renames a column instead.

    Examples
    --------
    python-control's outputs ``y[0]`` are no data of ours: they are ignored, with a note:

    >>> import warnings
    >>> import numpy as np
    >>> import pandas as pd
    >>> import ioc
    >>> t = np.linspace(0.0, 1.0, 11)
    >>> frame = pd.DataFrame({"time": t, "x[0]": np.cos(t), "u[0]": -np.cos(t), "y[0]": np.cos(t)})
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always", ioc.DataWarning)
    ...     data = ioc.Dataset(frame)
    >>> [w.category.__name__ for w in caught], data.n, data.m
    (['DataWarning'], 1, 1)
    """


class WarningText(str):
    """One entry of a result's ``warnings``: the sentence, with the :class:`IOCWarning` category it is emitted as."""

    category: type = IOCWarning

    def __new__(cls, text, category: type = IOCWarning):
        obj = super().__new__(cls, text)
        obj.category = category
        return obj

    def __reduce__(self):
        return WarningText, (str(self), self.category)


def warning_text(text, category: type = IOCWarning) -> WarningText:
    """``text`` tagged with its warning ``category`` (a subclass of :class:`IOCWarning`)."""
    return WarningText(text, category)


def category_of(text) -> type:
    """The :class:`IOCWarning` subclass a ``warnings`` entry is emitted as (:class:`IOCWarning` when untagged)."""
    return getattr(text, "category", IOCWarning)


def warn_at_caller(text, category: type = IOCWarning) -> None:
    """``warnings.warn`` pointed at the first frame outside this package (the user's call, however deep)."""
    import sys

    package = __name__.split(".")[0]

    def ours(frame):  # by module, so that the dataclasses' generated __init__ (file "<string>") counts as ours
        return str(frame.f_globals.get("__name__", "")).split(".")[0] == package

    frame, level = sys._getframe(1), 2
    while frame is not None and ours(frame):
        frame, level = frame.f_back, level + 1
    _warnings.warn(str(text), category, stacklevel=level)


def emit(texts, stacklevel: int = 2) -> None:
    """Emit each entry of ``texts`` as a Python warning of its category (``stacklevel`` counted from the caller)."""
    for text in texts:
        _warnings.warn(str(text), category_of(text), stacklevel=stacklevel + 1)
