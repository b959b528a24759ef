"""Type aliases of the public API, for annotations only (``from ioc.core.hints import ...`` under ``TYPE_CHECKING``).

Every alias lives in the ``TYPE_CHECKING`` block: the package's modules write their annotations as
strings (``from __future__ import annotations``), so nothing here is imported at run time and
``import ioc`` stays free of NumPy. The aliases name no class of the package (structural types
instead), so that a module of any layer may use them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__all__: list[str] = []

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Mapping
    from typing import Any, Protocol, TypeAlias

    from numpy.typing import ArrayLike

    class StateSpaceLike(Protocol):
        """A plant with ``A`` and ``B``: an :class:`ioc.LinearSystem` or a ``control.StateSpace``."""

        @property
        def A(self) -> Any: ...

        @property
        def B(self) -> Any: ...

    #: A file path.
    PathLike: TypeAlias = str | os.PathLike[str]
    #: A plant: an :class:`ioc.LinearSystem` or ``control.StateSpace``, ``(A, B)`` or ``(A, B, dt)``.
    SystemLike: TypeAlias = StateSpaceLike | tuple[ArrayLike, ArrayLike] | tuple[ArrayLike, ArrayLike, float | None]
    #: Expert data in any form ``ioc.fit`` reads (``ioc.data.dataset.as_dataset``): a Dataset, a Trajectory or a
    #: list of them, a path, a DataFrame, a ``control.TimeResponseData`` or arrays ``(t, X, U[, V, xi])``.
    DataLike: TypeAlias = Any
    #: Column renames ``{ours: theirs}`` or ``"t=time,x1=theta"``.
    Columns: TypeAlias = str | Mapping[str, str]
    #: A progress callback ``callback(i, total, note)``.
    Progress: TypeAlias = Callable[[int, int, str], Any]

    __all__ += ["ArrayLike", "StateSpaceLike", "PathLike", "SystemLike", "DataLike", "Columns", "Progress"]
