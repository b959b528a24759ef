"""The data CSV (docs/design.md §5): a fast reader (pyarrow) with exact error locations, and the writer.

Format: a header row, ``#`` comment lines and blank lines allowed anywhere outside a quoted
cell, columns by name in any order: ``trajectory`` (optional id), ``t``, ``x1..xn``,
``u1..um``, optional ``v1..vm``, optional ``xi`` (an empty cell means not measured). Every
other numeric cell is a plain decimal number ``[+-]?(digits[.digits]|.digits)([eE][+-]?digits)?``
(surrounding spaces and tabs allowed); an empty, non-finite or non-numeric cell is an
:class:`~ioc.errors.InputError` naming the file, the physical line and the column.

How it reads: every file (plain or gzip) goes through one streamed pass of pyarrow record
batches (:func:`.batches.gather`, docs/design.md §6.6), checked vectorised batch by batch, every
numeric column parsed as numbers. A batch pyarrow refuses though the file is valid (a comment
line with as many cells as the header, an ``xi`` cell of only spaces) is read again as a short
slow chunk in the same pass, through :class:`.text.LineFilter` (which drops comment and blank
lines) with ``xi`` as text; when that fails too, the careful reader (:func:`.text.records`)
names the line and column of the first bad cell.
"""

from __future__ import annotations

import gzip
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...core.progress import Progress
from ...errors import InputError
from ..model import TrajectorySet
from .batches import gather
from .tables import Columns
from .text import file_size, open_bytes, records

if TYPE_CHECKING:
    from ...core.hints import PathLike

__all__ = ["read_csv_file", "write_csv", "PROGRESS_BYTES"]

#: Files larger than this show a progress bar (on a terminal) while they are read.
PROGRESS_BYTES = 50 << 20


def read_csv_file(path, name: str, columns=None) -> Columns:
    """Read and check one data CSV (plain or gzip) into :class:`Columns` (``columns``: a renaming)."""
    size = file_size(path)
    bar = _reading_bar(path, size)
    try:
        mib = size >> 20
        got = gather(path, name, columns, progress=None if bar is None else (lambda f: bar.update(int(f * mib))))
    finally:
        if bar is not None:
            bar.close()
    if got is None:
        raise InputError(f"{name}: header only, no data rows")
    lay, data, codes, ids = got
    return Columns(name, lay, data, codes, ids, lambda r: f"line {_line_of(path, name, r)}")


def _reading_bar(path, size: int):
    """A progress bar over the file's MiB for a large file on a terminal, else ``None``."""
    if size <= PROGRESS_BYTES:
        return None

    bar = Progress(size >> 20, f"reading {Path(path).name} (MiB)")
    return bar if bar.enabled else None


def _line_of(path, name: str, r: int) -> int:
    """Physical line of data row ``r`` (the careful reader, skipping the rows before it)."""
    with open_bytes(path, name) as raw:
        rec = next(records(raw, name, skip=r + 1), None)
    return rec.lineno if rec is not None else -1


def write_csv(dataset: TrajectorySet, path: PathLike) -> None:
    """Write ``dataset`` as a data CSV (shortest round-trip digits: reading it back is exact).

    Parameters
    ----------
    dataset : Dataset
    path : str or Path
        A name ending ``.gz`` writes a gzip-compressed CSV.

    See Also
    --------
    ioc.read_csv : Reads it back (and Parquet, directories and glob patterns).
    ioc.io.write_system : The system file that goes with it.
    ioc.Dataset.of : A dataset of trajectories, to write.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import ioc
    >>> data = ioc.get_scenario("f16-nondiagonal").dataset()
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     ioc.write_csv(data, Path(folder) / "data.csv")
    ...     header = (Path(folder) / "data.csv").read_text().splitlines()[0]
    ...     back = ioc.read_csv(Path(folder) / "data.csv")
    >>> header
    'trajectory,t,x1,x2,x3,u1,v1,xi'
    >>> bool(all((a.X == b.X).all() and (a.U == b.U).all() for a, b in zip(data, back)))
    True
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    n, m = dataset.n, dataset.m
    trajs = list(dataset)
    has_v = any(tr.V is not None for tr in trajs)
    has_xi = any(tr.xi is not None for tr in trajs)
    header = ["trajectory", "t", *(f"x{i + 1}" for i in range(n)), *(f"u{i + 1}" for i in range(m))]
    header += [f"v{i + 1}" for i in range(m)] if has_v else []
    header += ["xi"] if has_xi else []
    names = [str(tr.name or i) for i, tr in enumerate(trajs)]
    lengths = np.array([tr.k for tr in trajs])
    ids = pc.take(pa.array(names, pa.string()), pa.array(np.repeat(np.arange(len(trajs)), lengths)))
    cols = [ids, np.concatenate([tr.t for tr in trajs])]
    cols += list(np.concatenate([tr.X for tr in trajs]).T) + list(np.concatenate([tr.U for tr in trajs]).T)
    if has_v:
        cols += list(np.concatenate([np.zeros_like(tr.U) if tr.V is None else tr.V for tr in trajs]).T)
    if has_xi:
        xi = np.concatenate([np.full(tr.k, np.nan) if tr.xi is None else tr.xi for tr in trajs])
        cols.append(pa.array(xi, mask=np.isnan(xi)))  # not measured: an empty cell
    table = pa.table([c if isinstance(c, (pa.Array, pa.ChunkedArray)) else pa.array(np.ascontiguousarray(c))
                      for c in cols], names=header)
    # Quote ids only when one needs it (a comma, quote or line break; or it would read as a comment).
    plain = all(not any(ch in s for ch in ',"\r\n') and s == s.strip() and not s.startswith("#") for s in names)
    options = pacsv.WriteOptions(include_header=False, quoting_style="none" if plain else "needed")
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "wb") as f:
        f.write((",".join(header) + "\n").encode())
        pacsv.write_csv(table, f, write_options=options)
