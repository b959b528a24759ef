"""The data CSV (docs/design.md §5): a fast reader (pyarrow) with exact error locations, and the writer.

Format: a header row, ``#`` comment lines and blank lines allowed anywhere outside a quoted
cell, columns by name in any order: ``trajectory`` (optional id), ``t``, ``x1..xn``,
``u1..um``, optional ``v1..vm``, optional ``xi`` (an empty cell means not measured). Every
other numeric cell is a plain decimal number ``[+-]?(digits[.digits]|.digits)([eE][+-]?digits)?``
(surrounding spaces and tabs allowed); an empty, non-finite or non-numeric cell is an
:class:`~ioc.errors.InputError` naming the file, the physical line and the column.

How it reads: every file (plain or gzip) goes through one streamed pass of pyarrow record
batches (:func:`.batches.gather`, docs/design.md §6.6), checked vectorised batch by batch. When a
batch fails, the careful reader (:func:`.text.records`) checks that batch's records and names the
line and column of the first bad cell. Only a file that is valid but that pyarrow misreads (a
comment line with as many cells as the header, an ``xi`` cell of spaces) is read again, through
:class:`.text.LineFilter` and, failing that, by the careful reader alone.
"""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np

from ...core.progress import Progress
from ...errors import InputError
from ..model import TrajectorySet
from .arrow import convert_options, factorize, floats, read_header
from .batches import Fallback, gather
from .layout import Layout
from .tables import Columns
from .text import LineFilter, cell_problem, file_size, open_bytes, records, strip_cell

__all__ = ["read_csv_file", "write_csv", "PROGRESS_BYTES"]

#: Files larger than this show a progress bar (on a terminal) while they are read.
PROGRESS_BYTES = 50 << 20


def read_csv_file(path, name: str, columns=None) -> Columns:
    """Read and check one data CSV (plain or gzip) into :class:`Columns` (``columns``: a renaming)."""
    import pyarrow as pa


    size = file_size(path)
    bar = _reading_bar(path, size)
    try:
        mib = size >> 20
        got = gather(path, name, columns, progress=None if bar is None else (lambda f: bar.update(int(f * mib))))
        if got is None:
            raise InputError(f"{name}: header only, no data rows")
        lay, data, codes, ids = got
        return Columns(name, lay, data, codes, ids, lambda r: f"line {_line_of(path, name, r)}")
    except Fallback as stop:
        failed = stop.rows
    finally:
        if bar is not None:
            bar.close()
    # A bad cell in the failing batch is named; else comments pyarrow took for rows go through the line filter.
    header, lay = read_header(path, name, columns)
    _explain_from(path, name, lay, failed)
    width = len(lay.names)
    cname = [f"c{j}" for j in range(width)]
    numeric = lay.numeric
    types = {cname[lay.pos[c]]: pa.float64() for c in numeric}
    if lay.has_traj:
        types[cname[lay.pos["trajectory"]]] = pa.string()
    bar = _reading_bar(path, size)
    try:
        table = _parse_filtered(path, name, header, (cname, types, [cname[lay.pos[c]] for c in lay.used]), bar)
    finally:
        if bar is not None:
            bar.close()
    if table is None:
        return _careful(path, name, lay)
    k = table.num_rows
    if k == 0:
        raise InputError(f"{name}: header only, no data rows")
    data = np.empty((k, len(numeric)))
    xi_nan = None
    codes, ids = None, []
    if lay.has_traj:
        codes, ids = factorize(table.column(cname[lay.pos["trajectory"]]))
    for c, col in enumerate(numeric):
        key = cname[lay.pos[col]]
        null = floats(table.column(key), data[:, c])
        table = table.drop_columns([key])  # free each column once copied: a lower peak
        if col == "xi":
            # A cell reading "nan" is an error in xi; an empty one (null) means not measured.
            xi_nan = np.isnan(data[:, c]) & ~null
        if null.any():
            data[null, c] = np.nan  # an empty cell: an error except in xi
    del table
    pa.default_memory_pool().release_unused()  # else the pool keeps ~the table's size while the fit runs
    rows = _bad_rows(data, lay, xi_nan)
    if rows.size:
        _explain(path, name, lay, int(rows[0]))
        return _careful(path, name, lay)  # not reached unless the two readers disagree
    return Columns(name, lay, data, codes, ids, lambda r: f"line {_line_of(path, name, r)}")


#: Records the careful reader checks from the start of a failing batch (more than a 1 MiB block holds).
LOCATE_RECORDS = 1 << 17


def _reading_bar(path, size: int):
    """A progress bar over the file's MiB for a large file on a terminal, else ``None``."""
    if size <= PROGRESS_BYTES:
        return None

    bar = Progress(size >> 20, f"reading {Path(path).name} (MiB)")
    return bar if bar.enabled else None


def _explain_from(path, name: str, lay: Layout, r: int) -> None:
    """Raise the error of the first bad record among the :data:`LOCATE_RECORDS` from data row ``r``, if any."""
    width = len(lay.names)
    with open_bytes(path, name) as raw:
        for count, rec in enumerate(records(raw, name, skip=r + 1)):
            if count == LOCATE_RECORDS:
                return
            _check_record(rec, name, lay, width)


def _parse_filtered(path, name, header, opts, bar):
    """pyarrow after the line filter has dropped comment and blank lines; ``None`` when it refuses the file."""
    import pyarrow as pa
    import pyarrow.csv as pacsv


    read, convert = convert_options(opts)
    text = header.text
    first_line = header.lineno + text.count("\n") + text.count("\r") - text.count("\r\n") + 1
    with open_bytes(path, name) as raw:
        filt = LineFilter(raw, name, header.end, first_line,
                          progress=None if bar is None else (lambda pos: bar.update(pos >> 20)))
        try:
            table = pacsv.read_csv(filt, read_options=read, convert_options=convert, parse_options=pacsv.ParseOptions(
                newlines_in_values=True, ignore_empty_lines=True))
        except pa.ArrowInvalid:
            return None  # ragged rows, text cells, ...: the careful reader says which and where
    return None if filt.pending is not None else table


def _bad_rows(data, lay: Layout, xi_nan) -> np.ndarray:
    """Data rows (sorted) holding an empty, non-finite or (in ``xi``) NaN cell."""
    body = data[:, :-1] if lay.has_xi else data
    if np.isfinite(body).all() and (not lay.has_xi or not (np.isinf(data[:, -1]).any() or xi_nan.any())):
        return np.empty(0, dtype=np.intp)
    bad = ~np.isfinite(body).all(axis=1)
    if lay.has_xi:
        bad |= np.isinf(data[:, -1]) | xi_nan
    return np.flatnonzero(bad)


def _line_of(path, name: str, r: int) -> int:
    """Physical line of data row ``r`` (the careful reader, skipping the rows before it)."""
    with open_bytes(path, name) as raw:
        rec = next(records(raw, name, skip=r + 1), None)
    return rec.lineno if rec is not None else -1


def _check_record(rec, name: str, lay: Layout, width: int):
    """The record's cells; raises :class:`InputError` for its first bad cell (file order)."""
    if not rec.closed:
        raise InputError(f"{name}: line {rec.lineno}: a quoted cell is never closed")
    try:
        cells = rec.cells()
    except ValueError:
        raise InputError(f"{name}: line {rec.lineno}: a quoted cell is never closed") from None
    if len(cells) != width:
        raise InputError(f"{name}: line {rec.lineno} has {len(cells)} cells, the header has {width}")
    for ours in sorted(lay.numeric, key=lay.pos.__getitem__):
        text, offset, _ = cells[lay.pos[ours]]
        problem = cell_problem(text, ours)
        if problem:
            raise InputError(f"{name}: line {rec.cell_line(offset)}, column {lay.label(ours)}: {problem}")
    return cells


def _explain(path, name: str, lay: Layout, r: int) -> None:
    """Raise the error of data row ``r``, which the vectorised checks found bad."""
    with open_bytes(path, name) as raw:
        rec = next(records(raw, name, skip=r + 1), None)
    if rec is not None:
        _check_record(rec, name, lay, len(lay.names))


def _careful(path, name: str, lay: Layout) -> Columns:
    """Read the data rows in Python: slow, but it names the line and cell of the first problem."""
    width = len(lay.names)
    numeric = lay.numeric
    pos = [lay.pos[c] for c in numeric]
    values, lines, tids = [], [], []
    tpos = lay.pos.get("trajectory")
    with open_bytes(path, name) as raw:
        for rec in records(raw, name, skip=1):
            cells = _check_record(rec, name, lay, width)
            values.append([float(cells[j][0].strip(" \t") or "nan") for j in pos])
            lines.append(rec.lineno)
            if tpos is not None:
                tids.append(strip_cell(cells[tpos][0]))
    if not values:
        raise InputError(f"{name}: header only, no data rows")
    codes, ids = None, []
    if tpos is not None:
        first = dict.fromkeys(tids)
        index = {t: i for i, t in enumerate(first)}
        codes, ids = np.array([index[t] for t in tids], dtype=np.intp), list(first)
    return Columns(name, lay, np.array(values, dtype=float), codes, ids, lambda r: f"line {lines[r]}")


def write_csv(dataset: TrajectorySet, path) -> None:
    """Write ``dataset`` as a data CSV (shortest round-trip digits: reading it back is exact).

    Parameters
    ----------
    dataset : Dataset
    path : str or Path
        A name ending ``.gz`` writes a gzip-compressed CSV.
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
