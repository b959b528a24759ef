"""Parquet data files: the data CSV's columns and checks, read by pyarrow.parquet.

Numeric columns must hold numbers (integer or floating); a null is an empty cell (allowed
only in ``xi``: not measured), NaN and infinities are errors. Messages name the data row
(``row 1`` is the first row of the table) and the column.
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from .arrow import PARQUET_MAGIC, factorize, floats
from .batches import Fallback, gather
from .layout import resolve_columns
from .tables import Columns

__all__ = ["read_parquet_file", "PARQUET_MAGIC"]


def read_parquet_file(path, name: str, columns=None) -> Columns:
    """Read and check one Parquet data file into :class:`Columns` (``columns``: a renaming)."""
    import pyarrow as pa
    import pyarrow.parquet as pq


    try:
        got = gather(path, name, columns, parquet=True)
    except Fallback:
        got = None  # the whole-table read below names the problem
    if got is not None:  # the fast path: row groups copied as they are read
        lay, data, codes, ids = got
        return Columns(name, lay, data, codes, ids, lambda r: f"row {r + 1}")
    try:
        pf = pq.ParquetFile(path)
        names = pf.schema_arrow.names
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except (pa.ArrowException, OSError) as exc:
        raise InputError(f"{name}: not a readable Parquet file ({' '.join(str(exc).split())})") from None
    lay = resolve_columns([str(h).strip() for h in names], name, columns=columns)
    try:
        table = pf.read(columns=[names[lay.pos[c]] for c in lay.used])
    except (pa.ArrowException, OSError) as exc:
        raise InputError(f"{name}: not a readable Parquet file ({' '.join(str(exc).split())})") from None
    k = table.num_rows
    if k == 0:
        raise InputError(f"{name}: no data rows")
    numeric = lay.numeric
    data = np.empty((k, len(numeric)))
    first_bad = []  # (row, column order in the file, message)
    for c, ours in enumerate(numeric):
        col = table.column(names[lay.pos[ours]])
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise InputError(f"{name}: column {lay.label(ours)} holds {col.type}, not numbers")
        null = floats(col.cast(pa.float64()), data[:, c])
        data[null, c] = np.nan
        bad = np.isinf(data[:, c]) | (np.isnan(data[:, c]) & ~null) | (null if ours != "xi" else False)
        if bad.any():
            r = int(np.argmax(bad))
            what = "empty value" if null[r] else f"non-finite ({data[r, c]!r}) value"
            first_bad.append((r, lay.pos[ours], f"{name}: row {r + 1}, column {lay.label(ours)}: {what}"))
    if first_bad:
        raise InputError(min(first_bad)[2])
    codes, ids = None, []
    if lay.has_traj:
        col = table.column(names[lay.pos["trajectory"]])
        col = col.cast(pa.string())
        if col.null_count:
            import pyarrow.compute as pc

            r = int(np.argmax(pc.is_null(col).to_pylist()))
            raise InputError(f"{name}: row {r + 1}, column {lay.label('trajectory')}: empty trajectory id")
        codes, ids = factorize(col)
    del table, col
    pa.default_memory_pool().release_unused()  # else the pool keeps ~the table's size while the fit runs
    return Columns(name, lay, data, codes, ids, lambda r: f"row {r + 1}")
