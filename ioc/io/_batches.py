"""Data files read in record batches: the streamed path of large logs (issue 14).

:func:`batches` yields a data file's rows a batch at a time — pyarrow's streaming CSV reader or
Parquet's row groups — as checked numeric arrays in our column order and the trajectory id of
every row, so that no more than a batch of the file is ever in memory. The checks are those of
the whole-file readers, vectorised per batch; when a batch fails them (or pyarrow refuses the
file) the whole-file reader is run to name the first bad cell by its line and column exactly
(and, for the few valid files only the careful reader reads, to read it after all).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._columns import Layout

__all__ = ["Batch", "batches", "gather", "BATCH_ROWS"]

#: Rows per batch.
BATCH_ROWS = 1 << 16


@dataclass
class Batch:
    """Rows of one file: ``data`` (rows, ``layout.numeric``) and each row's trajectory id."""

    layout: Layout
    data: np.ndarray
    codes: np.ndarray  # index into ``ids``
    ids: list


def batches(path, name: str, default_id: str, columns=None) -> Iterator[Batch]:
    """The batches of one data file (CSV, ``.csv.gz`` or Parquet)."""
    from . import _read_one
    from .parquet import PARQUET_MAGIC

    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError:
        magic = b""
    parquet = magic == PARQUET_MAGIC or Path(path).name.lower().endswith((".parquet", ".pq"))
    gen = _parquet_batches(path, name, columns) if parquet else _csv_batches(path, name, columns)
    rows = 0
    try:
        for *b, _, _ in gen:
            out = _with_ids(b, default_id)
            rows += out.data.shape[0]
            yield out
    except _Fallback:
        # a bad cell or a file only the careful reader takes: the whole-file reader names it
        # (raises), or reads the file after all, as one batch
        cols = _read_one(Path(path), name, columns)
        if rows:
            raise InputError(f"{name}: the streamed reader stopped after {rows} rows at something only the "
                             "whole-file reader reads (a comment line with as many cells as the header?); "
                             "remove it, or read the file without streaming") from None
        codes = np.zeros(cols.data.shape[0], np.intp) if cols.codes is None else cols.codes
        yield Batch(cols.layout, cols.data, codes, [default_id] if cols.codes is None else cols.ids)


class _Fallback(Exception):
    """Something the streamed reader does not handle itself."""


def gather(path, name: str, columns=None, parquet: bool = False, progress=None):
    """A whole file read in one streamed pass: ``(layout, data, codes, ids)``, or ``None``.

    The whole-file readers' fast path. Each batch is copied into one array as it arrives, so
    the file's text or Arrow table is never in memory whole: pyarrow's read of the whole file
    at once held about 3x the table (227 MB for a 10^6-row CSV), and on a machine whose
    fresh pages are slow to fault in that cost more than the parsing. The array is sized from
    the length of the file's first lines, with room to spare; pages beyond the rows written
    are never touched, so they cost neither time nor memory. ``codes`` is ``None``
    without a trajectory column. ``None`` means the careful whole-file reader must take the
    file (a bad cell to name, gzip, an empty file, a comment line pyarrow took for a row).
    ``progress(fraction)`` is called after each batch with the share of the file read.
    """
    from .csv import _factorize

    gen = _parquet_batches(path, name, columns) if parquet else _csv_batches(path, name, columns)
    data = codes = lay = None
    index, k = {}, 0
    try:
        for layout, part, col, rows_hint, done in gen:
            lay, b = layout, part.shape[0]
            if data is None:
                cap = max(rows_hint, b)
                data = np.empty((cap, part.shape[1]))
                codes = np.empty(cap, np.intp) if col is not None else None
            if k + b > data.shape[0]:  # the estimate was short: grow (rare; one copy)
                cap = 2 * (k + b)
                data = np.concatenate([data[:k], np.empty((cap - k, data.shape[1]))])
                if codes is not None:
                    codes = np.concatenate([codes[:k], np.empty(cap - k, np.intp)])
            data[k:k + b] = part
            if col is not None:  # batch-local ids to the file's, in order of first appearance
                local, local_ids = _factorize(col)
                codes[k:k + b] = np.array([index.setdefault(t, len(index)) for t in local_ids], np.intp)[local]
            k += b
            if progress is not None:
                progress(done)
    except _Fallback:
        return None
    if k == 0:
        return None
    return lay, data[:k], None if codes is None else codes[:k], list(index)


def _with_ids(item, default_id):
    lay, data, col = item
    if col is None:
        return Batch(lay, data, np.zeros(data.shape[0], np.intp), [default_id])
    from .csv import _factorize

    codes, ids = _factorize(col)
    return Batch(lay, data, codes, ids)


def _numeric(table, lay: Layout, names, xi_text_nan: bool):
    """The numeric columns of a batch as one array, checked (``_Fallback`` on any bad cell)."""
    import pyarrow as pa

    from .csv import _floats

    k = table.num_rows
    data = np.empty((k, len(lay.numeric)))
    for c, ours in enumerate(lay.numeric):
        col = table.column(names[c])
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise _Fallback
        if not pa.types.is_float64(col.type):
            col = col.cast(pa.float64())
        null = _floats(col, data[:, c])
        if ours == "xi":
            if np.isinf(data[:, c]).any() or (xi_text_nan and (np.isnan(data[:, c]) & ~null).any()):
                raise _Fallback
            if null.any():
                data[null, c] = np.nan
        elif null.any() or not np.isfinite(data[:, c]).all():
            raise _Fallback
    return data


def reading_pool():
    """The pyarrow memory pool the batched readers allocate from: the system allocator.

    Each batch's buffers are freed before the next batch is read. Measured on this project's
    machines (10^6-row CSV, fresh process), pyarrow's default mimalloc pool returned those pages
    and faulted them in again batch after batch: 1.9-2.1 s to read, 0.6-1.2 s of it in the
    kernel. glibc's malloc reuses them: 0.92-0.96 s. ``ARROW_DEFAULT_MEMORY_POOL`` set in the
    environment is the user's choice and is kept. The Parquet reader takes no pool argument, so
    pyarrow's default pool is this one while a Parquet file's batches are read.
    """
    import os

    import pyarrow as pa

    return pa.default_memory_pool() if os.environ.get("ARROW_DEFAULT_MEMORY_POOL") else pa.system_memory_pool()


def _parquet_batches(path, name, columns):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ._columns import resolve_columns

    try:
        pf = pq.ParquetFile(path, pre_buffer=False)  # column chunks read as decoded: a third less memory
        fnames = pf.schema_arrow.names
    except (pa.ArrowException, OSError):
        raise _Fallback from None
    lay = resolve_columns([str(h).strip() for h in fnames], name, columns=columns)
    numeric = [fnames[lay.pos[c]] for c in lay.numeric]
    traj = fnames[lay.pos["trajectory"]] if lay.has_traj else None
    if traj is not None and pa.types.is_string(pf.schema_arrow.field(traj).type):
        try:  # string ids dictionary-encoded as read: csv._factorize codes each batch's few distinct values
            pf = pq.ParquetFile(path, read_dictionary=[traj], pre_buffer=False)
        except (pa.ArrowException, OSError):
            raise _Fallback from None
    total, done = max(1, pf.metadata.num_rows), 0
    pool = pa.default_memory_pool()
    try:
        pa.set_memory_pool(reading_pool())  # the Parquet reader takes no pool of its own
        for rb in pf.iter_batches(batch_size=BATCH_ROWS, columns=numeric + ([traj] if traj else [])):
            table = pa.Table.from_batches([rb])
            done += table.num_rows
            col = None
            if traj is not None:
                col = table.column(traj)
                if not pa.types.is_dictionary(col.type):
                    col = col.cast(pa.string())
                if col.null_count:
                    raise _Fallback
            yield lay, _numeric(table, lay, numeric, True), col, total, done / total
    except (pa.ArrowException, OSError):
        raise _Fallback from None
    finally:
        pa.set_memory_pool(pool)


def _csv_batches(path, name, columns):
    import pyarrow as pa
    import pyarrow.csv as pacsv

    from .csv import _convert_options, _header, _skip_comment, _suspicious

    header, lay = _header(path, name, columns)
    width = len(lay.names)
    cname = [f"c{j}" for j in range(width)]
    types = {cname[lay.pos[c]]: pa.float64() for c in lay.numeric}
    if lay.has_traj:
        types[cname[lay.pos["trajectory"]]] = pa.dictionary(pa.int32(), pa.string())  # see csv._factorize
    read, convert = _convert_options((cname, types, [cname[lay.pos[c]] for c in lay.used]))
    read.block_size, read.use_threads = 1 << 20, False  # one block in flight: a batch's memory
    raw = pa.OSFile(str(path))
    try:
        magic = raw.read(3)
        if magic[:2] == b"\x1f\x8b":
            raise _Fallback  # gzip: the whole-file reader (its offsets are in the decompressed text)
        start = (3 if magic == b"\xef\xbb\xbf" else 0) + header.end
        size = max(1, raw.size())
        raw.seek(start)
        sample = raw.read(1 << 18)  # the rows ahead from the length of the first lines, with a margin
        rows_hint = int(1.3 * (size - start) * max(1, sample.count(b"\n")) / max(1, len(sample))) + 1024
        raw.seek(start)
        parse = pacsv.ParseOptions(newlines_in_values=True, ignore_empty_lines=True, invalid_row_handler=_skip_comment)
        reader = pacsv.open_csv(raw, read_options=read, parse_options=parse, convert_options=convert,
                                memory_pool=reading_pool())
        numeric = [cname[lay.pos[c]] for c in lay.numeric]
        for rb in reader:
            table = pa.Table.from_batches([rb])
            col = None
            if lay.has_traj:
                col = table.column(cname[lay.pos["trajectory"]])
                if col.null_count or _suspicious(col):
                    raise _Fallback
            yield lay, _numeric(table, lay, numeric, True), col, rows_hint, raw.tell() / size
    except (pa.ArrowException, OSError, EOFError, ValueError):
        raise _Fallback from None
    finally:
        raw.close()
