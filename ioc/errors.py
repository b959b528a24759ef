"""Exception types of the toolkit.

Every error a user can meet is one of these. The command line maps them to exit codes
(docs/design.md §5): :class:`InputError` → 2, :class:`NotIdentifiableError` (and its subclass
:class:`NotPersistentlyExcitingError`) → 3, :class:`SolverError` (and
:class:`DivergenceError`) → 4.
"""

from __future__ import annotations

import warnings as _warnings


class IOCError(Exception):
    """Base class of every error raised by :mod:`ioc`."""

    exit_code = 1


class InputError(IOCError, ValueError):
    """Invalid input: a malformed array, file, option or command-line argument."""

    exit_code = 2


class NotIdentifiableError(IOCError):
    """The data do not determine the answer (the cost is not identifiable)."""

    exit_code = 3

    def __init__(self, message, *, dimension=None):
        super().__init__(message)
        self.dimension = dimension


class NotPersistentlyExcitingError(NotIdentifiableError):
    """The data-driven regressor is rank deficient: the data carry no probing signal."""

    def __init__(self, message, *, rank=None, needed=None):
        super().__init__(message)
        self.rank = rank
        self.needed = needed


class SolverError(IOCError):
    """A numerical solver failed (infeasible problem, IPOPT failure, ...)."""

    exit_code = 4

    def __init__(self, message, *, status=None):
        super().__init__(message)
        self.status = status


class DivergenceError(SolverError):
    """An iterative method diverged."""

    def __init__(self, message, *, episode=None, status="diverged"):
        super().__init__(message, status=status)
        self.episode = episode


class OutputError(IOCError):
    """An output could not be written (disk full, permission lost, a device that refuses data)."""

    exit_code = 1


class IOCWarning(UserWarning):
    """Base class of every warning :mod:`ioc` emits (each entry of a result's ``warnings``)."""


class CertificateWarning(IOCWarning):
    """The certificate failed: a figure or a check beyond what the data's noise explains."""


class PrecisionWarning(IOCWarning):
    """The data determine the cost only to a stated precision (leaves ``converged`` and ``success`` alone)."""


class ConvergenceWarning(IOCWarning):
    """The method's solve stopped before its stopping test was met (a budget, a drift)."""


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


def emit(texts, stacklevel: int = 2) -> None:
    """Emit each entry of ``texts`` as a Python warning of its category (``stacklevel`` counted from the caller)."""
    for text in texts:
        _warnings.warn(str(text), category_of(text), stacklevel=stacklevel + 1)
