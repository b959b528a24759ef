"""Exception types of the toolkit.

Every error a user can meet is one of these. The command line maps them to exit codes
(docs/design.md §5): :class:`InputError` → 2, :class:`NotIdentifiableError` (and its subclass
:class:`NotPersistentlyExcitingError`) → 3, :class:`SolverError` (and
:class:`DivergenceError`) → 4.
"""

from __future__ import annotations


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
