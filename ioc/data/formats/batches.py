"""Data files read in record batches: the streamed path of large logs (issue 14).

:func:`batches` yields a data file's rows a batch at a time — pyarrow's streaming CSV reader or
Parquet's row groups — as checked numeric arrays in our column order and the trajectory id of
every row, so that no more than a batch of the file is ever in memory. The checks are those of
the whole-file readers, vectorised per batch.

A CSV file is read in one streamed pass (:func:`_csv_read`). pyarrow parses every numeric
column, ``xi`` too, as numbers. A batch it refuses (or that fails the checks) is read again from
its first record as a short slow chunk (:func:`_slow_batches`): :class:`.text.LineFilter` drops
the comment and blank lines (a comment with as many cells as the header is a row to pyarrow)
and ``xi`` is read as text (:func:`_xi_floats`: a cell of only spaces is empty, not measured);
then the fast pass goes on after the chunk. A chunk that fails too holds a bad cell, which the
careful reader (:func:`.text.explain_from`) names by its line and column exactly.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...core.parallel import capacity
from ...errors import InputError, NotIdentifiableError
from ..model import MIN_WINDOW
from .arrow import PARQUET_MAGIC, convert_options, factorize, floats, read_header, skip_comment, suspicious
from .layout import Layout, resolve_columns
from .text import NUMBER_SPACE, LineFilter, explain_from, find_record, open_bytes

__all__ = ["Batch", "Fallback", "checked_batches", "gather", "BATCH_ROWS", "check_sample_count"]

#: Rows per batch.
BATCH_ROWS = 1 << 16


@dataclass
class Batch:
    """Rows of one file: ``data`` (rows, ``layout.numeric``) and each row's trajectory id."""

    layout: Layout
    data: np.ndarray
    codes: np.ndarray  # index into ``ids``
    ids: list


def checked_batches(path, name: str, default_id: str, columns=None) -> Iterator[Batch]:
    """The batches of one data file (CSV, ``.csv.gz`` or Parquet).

    A CSV file's problem is an :class:`InputError` naming its line and column; a Parquet file's
    is :class:`Fallback`, for its whole-table reader to name.
    """
    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError:
        magic = b""
    if magic == PARQUET_MAGIC or Path(path).name.lower().endswith((".parquet", ".pq")):
        for lay, table, names, col, _, _ in _parquet_batches(path, name, columns):
            yield _with_ids((lay, _numeric(table, lay, names), col), default_id)
        return

    def take(lay, table, names, col, rows_hint, done):
        return _with_ids((lay, _numeric(table, lay, names), col), default_id)

    rows = 0
    for out in _csv_read(_csv_plan(path, name, columns), take):
        rows += out.data.shape[0]
        yield out
    if not rows:
        raise InputError(f"{name}: header only, no data rows")


def check_sample_count(samples: int, n: int, m: int, name: str = "", at_most: bool = False) -> None:
    """Refuse data with fewer samples than states (:class:`~ioc.errors.NotIdentifiableError`, exit 3).

    The expert gain ``u = -K x`` has ``n m`` entries and each sample gives ``m`` equations, so at
    least ``n`` samples are needed for the states to span their ``n`` directions; no method
    determines the cost from fewer (the gain regression refuses such data too, but only after
    the work of a fit, which for thousands of states runs for minutes and out of memory).
    ``at_most``: ``samples`` is an upper bound (a file too short to hold more rows).
    """
    if samples >= n:
        return
    count = f"at most {samples}" if at_most else f"{samples}"
    raise NotIdentifiableError(
        f"{name + ': ' if name else ''}the data have {count} samples of n = {n} states and m = {m} inputs: the expert "
        f"gain alone has n·m = {n * m} unknowns and needs at least n = {n} samples (the cost adds n(n+1)/2 + "
        f"m(m+1)/2 = {n * (n + 1) // 2 + m * (m + 1) // 2}); record more samples")


class Fallback(Exception):
    """Something the streamed reader does not handle itself, met in the batch starting at data row ``rows``."""

    def __init__(self, rows: int = 0):
        super().__init__(rows)
        self.rows = rows


def gather(path, name: str, columns=None, parquet: bool = False, progress=None):
    """A whole file read in one streamed pass: ``(layout, data, codes, ids)``, or ``None``.

    The whole-file readers' fast path. Each batch is copied into one array as it arrives, so
    the file's text or Arrow table is never in memory whole: pyarrow's read of the whole file
    at once held about 3x the table (227 MB for a 10^6-row CSV), and on a machine whose
    fresh pages are slow to fault in that cost more than the parsing. The array is sized from
    the length of the file's first lines, with room to spare; pages beyond the rows written
    are never touched, so they cost neither time nor memory. ``codes`` is ``None``
    without a trajectory column; ``None`` for a file without data rows. A CSV file's bad cell is
    an :class:`InputError` naming its line and column (:func:`_csv_read`); a Parquet file's
    problem is :class:`Fallback`.
    ``progress(fraction)`` is called after each batch with the share of the file read.

    A plain CSV file of at least twice :data:`SPLIT_BYTES` is parsed as byte ranges cut at line
    ends, one thread each (:func:`_parallel`), quoted cells not read, where a core is idle beside
    this one (:func:`reading_threads`); if a range meets a quote (or anything else the fast pass
    refuses), the file is read again in one serial pass.
    """
    if parquet:
        return _drain(_parquet_batches(path, name, columns), progress)
    plan = _csv_plan(path, name, columns)
    spans = plan.spans(reading_threads())
    if len(spans) > 1:
        got = _parallel(plan, spans, progress)
        if got is not None:
            return got
    sink = _Sink()

    def take(lay, table, names, col, rows_hint, done):
        sink.add(lay, table, names, col, rows_hint)
        return done

    for done in _csv_read(plan, take):
        if progress is not None:
            progress(done)
    return sink.result()


def reading_threads() -> int:
    """Threads a large CSV file is parsed on: this one and each idle core beside it (``parallel.capacity``).

    On a busy machine a second range's thread only takes turns with the first on the same cores, and
    the ranges' slots held about 30 MB more at the peak (docs/design.md §6.6).
    """
    return int(capacity())


@dataclass
class _Point:
    """A record of a CSV file: its first byte (after a byte-order mark), its physical line and its data row."""

    offset: int
    lineno: int
    row: int


#: Bytes of the first slow chunk after a batch the fast pass refuses (pyarrow's block).
CHUNK_BYTES = 1 << 20
#: pyarrow's block in a slow chunk: a bad cell's batch, which the careful reader checks in Python
#: from its first record, is this short.
SLOW_BLOCK = 1 << 16


def _csv_read(plan, take):
    """What ``take(layout, table, names, col, rows_hint, done)`` returns for each batch of a CSV file, in file order.

    The fast pass (:func:`_csv_batches`) reads ``xi`` as numbers. From the first record of a
    batch that it refuses, or that ``take`` refuses (:class:`Fallback`), a slow chunk of about
    :data:`CHUNK_BYTES` is read (:func:`_slow_batches`), and the fast pass goes on after it. Each
    chunk that directly follows a chunk, the fast pass refusing its first batch, is twice as
    long: a file whose every batch holds such a cell is read in a few chunks, not one per batch.
    A chunk that fails holds a bad cell: the careful reader names it (:class:`InputError`).
    """
    at, rows, chunk, resumed = _Point(plan.header_end, plan.lineno, 0), 0, CHUNK_BYTES, False
    while True:
        try:
            for item in _csv_batches(plan, start=at.offset):
                out = take(*item)
                rows += item[1].num_rows
                yield out
            return
        except Fallback:
            pass
        chunk = 2 * chunk if resumed and rows == at.row else CHUNK_BYTES
        rec = find_record(plan.path, plan.name, rows - at.row, at=(at.offset, at.lineno))
        if rec is None:
            return  # only comment lines (taken for rows) after the last row
        first = _Point(rec.start, rec.lineno, rows)
        with open_bytes(plan.path, plan.name) as raw:
            filt = LineFilter(raw, plan.name, first.offset, first.lineno, stop=first.offset + chunk)
            try:
                for item in _slow_batches(plan, filt):
                    out = take(*item)
                    rows += item[1].num_rows
                    yield out
            except Fallback:
                explain_from(plan.path, plan.name, plan.lay, rows - first.row,
                             at=(first.offset, first.lineno))  # the first bad cell from the failing batch: raises
                raise InputError(f"{plan.name}: pyarrow could not read the data from row {rows + 1} on, but the "
                                 "careful reader finds nothing wrong there; please report this file") from None
        if not filt.stopped:
            return
        at, resumed = _Point(filt.offset, filt.lineno, rows), True


def _drain(gen, progress=None):
    """All the batches of ``gen`` in one array (:meth:`_Sink.result`); :class:`Fallback` names the failing batch."""
    sink = _Sink()
    try:
        for layout, table, names, col, rows_hint, done in gen:
            sink.add(layout, table, names, col, rows_hint)
            if progress is not None:
                progress(done)
    except Fallback:
        raise Fallback(sink.k) from None
    return sink.result()


class _Sink:
    """Batches copied into one array as they arrive, the trajectory ids coded in order of first appearance.

    The array is allocated at the first batch from the rows hint, or given (``slot``: a view of
    rows reserved in a shared array, :func:`_parallel`); it grows by a copy when the hint was short.
    """

    def __init__(self, slot=None, slot_codes=None):
        self.data, self.codes, self.in_slot = slot, slot_codes, slot is not None
        self.lay, self.index, self.k = None, {}, 0

    def add(self, layout, table, names, col, rows_hint):

        self.lay, b, k = layout, table.num_rows, self.k
        if self.data is None:
            cap = max(rows_hint, b)
            self.data = np.empty((cap, len(names)))
            self.codes = np.empty(cap, np.intp) if col is not None else None
        if k + b > self.data.shape[0]:  # the estimate was short: grow (rare; one copy)
            cap = 2 * (k + b)
            self.data = np.concatenate([self.data[:k], np.empty((cap - k, self.data.shape[1]))])
            if col is not None:
                self.codes = np.concatenate([self.codes[:k], np.empty(cap - k, np.intp)])
            self.in_slot = False
        _numeric(table, layout, names, self.data[k:k + b])
        if col is not None:  # batch-local ids to the file's, in order of first appearance
            local, local_ids = factorize(col)
            self.codes[k:k + b] = np.array([self.index.setdefault(t, len(self.index)) for t in local_ids],
                                           np.intp)[local]
        self.k = k + b

    def result(self):
        if self.k == 0:
            return None
        return self.lay, self.data[:self.k], None if self.codes is None else self.codes[:self.k], list(self.index)


def _joined(sinks, data, codes, bases):
    """The sinks of consecutive byte ranges as one result: their rows moved together in ``data``.

    Each range's rows sit at its slot's base (``bases``); moving them down in file order never
    overwrites a later range's rows. A range that outgrew its slot makes it one concatenation.
    """
    bases = [b for b, s in zip(bases, sinks) if s.k]
    sinks = [s for s in sinks if s.k]
    if not sinks:
        return None
    ids, remaps = {}, []
    for s in sinks:
        remaps.append(np.array([ids.setdefault(t, len(ids)) for t in s.index], np.intp))
    has_codes = sinks[0].codes is not None
    if not all(s.in_slot for s in sinks):
        data = np.concatenate([s.data[:s.k] for s in sinks])
        codes = np.concatenate([r[s.codes[:s.k]] for s, r in zip(sinks, remaps)]) if has_codes else None
        return sinks[0].lay, data, codes, list(ids)
    k, step = 0, 1 << 16
    for s, r, base in zip(sinks, remaps, bases):
        for i in range(0, s.k, step):  # in pieces: an overlapping move buffers one piece, not the range
            j = min(s.k, i + step)
            if base != k:
                data[k + i:k + j] = data[base + i:base + j]
            if has_codes:
                codes[k + i:k + j] = r[codes[base + i:base + j]]
        k += s.k
    return sinks[0].lay, data[:k], codes[:k] if has_codes else None, list(ids)


#: Least size of a byte range of a CSV file parsed in parallel ranges (:func:`gather`): a file is
#: cut into one range per core, at most :data:`MAX_SPANS` and none smaller than this (so from
#: twice this size on). pyarrow's streaming reader parses on one core.
SPLIT_BYTES = 32 << 20
MAX_SPANS = 4


def _parallel(plan, spans, progress):
    """:func:`gather` of a CSV file's byte ranges, one thread each, joined in file order.

    The rows go straight into one array, each range into a slot sized from the rows hint (pages
    of a slot not written are never touched). The main thread waits and draws the progress; a
    range that meets something the fast path does not take stops the others after a batch.
    """
    import threading
    from concurrent.futures import FIRST_EXCEPTION, ThreadPoolExecutor, wait

    body = plan.size - plan.start
    caps = [int(plan.rows_hint * (b - a) / body) + 1024 for a, b in spans]
    bases = np.concatenate([[0], np.cumsum(caps)[:-1]]).astype(int)
    data = np.empty((sum(caps), len(plan.lay.numeric)))
    codes = np.empty(sum(caps), np.intp) if plan.lay.has_traj else None
    sinks = [_Sink(data[a:a + c], None if codes is None else codes[a:a + c]) for a, c in zip(bases, caps)]
    done = [0.0] * len(spans)
    stop = threading.Event()

    def read(j):
        for layout, table, names, col, _, frac in _csv_batches(plan, spans[j]):
            if stop.is_set():
                return
            sinks[j].add(layout, table, names, col, caps[j])
            done[j] = frac

    with ThreadPoolExecutor(len(spans), thread_name_prefix="ioc-read") as pool:
        futures = [pool.submit(read, j) for j in range(len(spans))]
        try:
            pending = futures
            while pending:
                finished, pending = wait(pending, timeout=0.1, return_when=FIRST_EXCEPTION)
                if any(f.exception() is not None for f in finished):
                    break
                if progress is not None:
                    progress(sum(done))
        finally:
            stop.set()
    for f in futures:
        exc = f.exception()
        if isinstance(exc, Fallback):
            return None
        if exc is not None:
            raise exc
    return _joined(sinks, data, codes, bases)


def _with_ids(item, default_id):
    lay, data, col = item
    if col is None:
        return Batch(lay, data, np.zeros(data.shape[0], np.intp), [default_id])

    codes, ids = factorize(col)
    return Batch(lay, data, codes, ids)


def _numeric(table, lay: Layout, names, out=None):
    """The numeric columns of a batch as one array (or written into ``out``), checked (``Fallback`` on any bad cell).

    An ``xi`` cell reading ``nan`` is a bad cell too (an empty one means not measured).
    """
    import pyarrow as pa


    data = np.empty((table.num_rows, len(lay.numeric))) if out is None else out
    for c, ours in enumerate(lay.numeric):
        col = table.column(names[c])
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
            raise Fallback
        if not pa.types.is_float64(col.type):
            col = col.cast(pa.float64())
        null = floats(col, data[:, c])
        if ours == "xi":
            if np.isinf(data[:, c]).any() or (np.isnan(data[:, c]) & ~null).any():
                raise Fallback
            if null.any():
                data[null, c] = np.nan
        elif null.any() or not np.isfinite(data[:, c]).all():
            raise Fallback
    return data


def _xi_floats(col):
    """A slow chunk's ``xi`` column (text) as numbers: an empty cell, or one of only spaces and tabs, is null.

    The cells go through pyarrow's CSV reader once more, a line each, so that their number
    grammar is the fast pass's; a cell it does not take is :class:`Fallback`, for the careful
    reader to name. Without ``pyarrow.compute``, which is slow to import.
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    lines = []
    for chunk in col.chunks:
        if not len(chunk):
            continue
        _, offsets, data = chunk.buffers()
        ends = np.frombuffer(offsets, np.int32, count=chunk.offset + len(chunk) + 1)[chunk.offset:]
        text = np.frombuffer(data, np.uint8)[ends[0]:ends[-1]] if ends[-1] > ends[0] else np.zeros(0, np.uint8)
        ends = ends - ends[0]
        if _LINE_CUTS[text].any():
            raise Fallback  # a line end, comma or quote: no number, and it would cut the lines wrongly
        solid = np.concatenate(([0], np.cumsum(~_NUMBER_SPACE[text])))[ends]  # bytes not space nor tab so far
        blank = solid[1:] == solid[:-1]
        if blank.any():  # only spaces and tabs: made empty (pyarrow takes only an empty cell for null)
            sizes = np.where(blank, 0, np.diff(ends))
            text = text[np.repeat(~blank, np.diff(ends))]
            ends = np.concatenate(([0], np.cumsum(sizes)))
        lines.append(np.insert(text, ends[1:], 10))
    if not lines:
        return pa.chunked_array([], pa.float64())
    try:
        table = pacsv.read_csv(pa.BufferReader(pa.py_buffer(np.concatenate(lines))),
                               read_options=pacsv.ReadOptions(column_names=["xi"], use_threads=False),
                               parse_options=pacsv.ParseOptions(quote_char=False, ignore_empty_lines=False),
                               convert_options=pacsv.ConvertOptions(column_types={"xi": pa.float64()},
                                                                    null_values=[""]))
    except pa.ArrowInvalid:
        raise Fallback from None
    if table.num_rows != len(col):
        raise Fallback
    return table.column("xi")


_NUMBER_SPACE = np.zeros(256, dtype=bool)
_NUMBER_SPACE[[ord(c) for c in NUMBER_SPACE]] = True
_LINE_CUTS = np.zeros(256, dtype=bool)
_LINE_CUTS[[10, 13, 44, 34]] = True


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


    try:
        pf = pq.ParquetFile(path, pre_buffer=False)  # column chunks read as decoded: a third less memory
        fnames = pf.schema_arrow.names
    except (pa.ArrowException, OSError):
        raise Fallback from None
    lay = resolve_columns([str(h).strip() for h in fnames], name, columns=columns)
    numeric = [fnames[lay.pos[c]] for c in lay.numeric]
    traj = fnames[lay.pos["trajectory"]] if lay.has_traj else None
    if traj is not None and pa.types.is_string(pf.schema_arrow.field(traj).type):
        try:  # string ids dictionary-encoded as read: csv.factorize codes each batch's few distinct values
            pf = pq.ParquetFile(path, read_dictionary=[traj], pre_buffer=False)
        except (pa.ArrowException, OSError):
            raise Fallback from None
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
                    raise Fallback
            yield lay, table, numeric, col, total, done / total
    except (pa.ArrowException, OSError):
        raise Fallback from None
    finally:
        pa.set_memory_pool(pool)


@dataclass
class _CsvPlan:
    """What the batched CSV reader needs to know before the first batch: the layout and pyarrow's options."""

    path: str
    name: str
    lay: Layout
    cname: list
    read: object
    convert: object
    read_slow: object  # ``read`` with blocks of :data:`SLOW_BLOCK`, for the slow chunks
    convert_text: object  # ``convert`` with ``xi`` read as text, for the slow chunks
    start: int  # the first data byte (after a byte-order mark and the header)
    header_end: int  # the first data byte after a byte-order mark (:class:`.text.LineFilter` counts so)
    lineno: int  # the physical line of the first data byte
    size: int
    rows_hint: int  # rows ahead, from the length of the first lines, with a margin
    gzip: bool = False  # ``start`` counts the decompressed text

    def spans(self, cores: int) -> list:
        """Byte ranges ``[a, b)`` of the data cut just after line ends: one per core, none under :data:`SPLIT_BYTES`."""
        body = self.size - self.start
        count = 1 if self.gzip else min(MAX_SPANS, cores, body // SPLIT_BYTES)
        cuts = [self.start]
        if count > 1:
            with open(self.path, "rb") as f:
                for j in range(1, count):
                    f.seek(self.start + body * j // count)
                    ahead = f.read(1 << 20)
                    end = ahead.find(b"\n")
                    cut = f.tell() - len(ahead) + end + 1  # just after the line end
                    if end >= 0 and cut > cuts[-1]:
                        cuts.append(cut)
        return list(zip(cuts, cuts[1:] + [self.size]))


def _csv_plan(path, name, columns):
    """The :class:`_CsvPlan` of a CSV file (plain or gzip)."""
    import gzip

    import pyarrow as pa


    header, lay = read_header(path, name, columns)
    width = len(lay.names)
    cname = [f"c{j}" for j in range(width)]
    types = {cname[lay.pos[c]]: pa.float64() for c in lay.numeric}
    if lay.has_traj:
        types[cname[lay.pos["trajectory"]]] = pa.dictionary(pa.int32(), pa.string())  # see csv.factorize
    include = [cname[lay.pos[c]] for c in lay.used]
    read, convert = convert_options((cname, types, include))
    convert_text = convert
    if lay.has_xi:  # a cell of only spaces is no number to pyarrow: the slow chunks trim it (_xi_floats)
        _, convert_text = convert_options((cname, {**types, cname[lay.pos["xi"]]: pa.string()}, include))
    read.block_size, read.use_threads = 1 << 20, False  # one block in flight: a batch's memory
    read_slow, _ = convert_options((cname, types, include))
    read_slow.block_size, read_slow.use_threads = SLOW_BLOCK, False
    with open(path, "rb") as f:
        gz = f.read(2) == b"\x1f\x8b"
        size = max(1, f.seek(0, 2))
        f.seek(0)
        text = gzip.GzipFile(fileobj=f) if gz else f
        start = (3 if text.read(3) == b"\xef\xbb\xbf" else 0) + header.end
        text.seek(start)
        sample = text.read(1 << 18)
    if not gz:  # a file too short for n rows is refused at once (a wide file's batches cost per column)
        shortest = sum(c != "xi" for c in lay.numeric) + width  # a character a numeric cell, the commas, a line end
        most = (size - start + 1) // max(shortest, 1)
        if most > MIN_WINDOW:  # room for too few rows for a trajectory: the reader says what the file holds
            check_sample_count(most, lay.n, lay.m, name, at_most=True)
    body = (4 if gz else 1) * (size - (0 if gz else start))  # gzip: about 4 text bytes a byte; short: the sink grows
    rows_hint = int(1.3 * body * max(1, sample.count(b"\n")) / max(1, len(sample))) + 1024
    text = header.text
    lineno = header.lineno + text.count("\n") + text.count("\r") - text.count("\r\n") + 1
    return _CsvPlan(str(path), name, lay, cname, read, convert, read_slow, convert_text, start, header.end, lineno,
                    size, rows_hint, gz)


class _Span:
    """The bytes ``[a, b)`` of a file as a stream (pyarrow reads it through its Python file wrapper)."""

    def __init__(self, path, a: int, b: int):
        self._f = open(path, "rb", buffering=0)
        self._f.seek(a)
        self.left, self.closed = b - a, False

    def readable(self):
        return True

    def seekable(self):
        return False

    def read(self, n=-1):
        n = self.left if n is None or n < 0 else min(n, self.left)
        out = self._f.read(n) if n else b""
        self.left -= len(out)
        return out

    def tell(self):
        return self._f.tell()

    def close(self):
        self._f.close()
        self.closed = True


def _csv_batches(plan, span=None, start=None):
    """The batches of a CSV file (:func:`_csv_plan`) from byte ``start`` on, or of its byte range ``span`` (plain).

    ``start`` counts the text after a byte-order mark, as :class:`.text.LineFilter` does; it is
    a record's first byte (the header's end by default). The file is read with quoted cells. A
    range is not unquoted (``quote_char=False``), since it may start at any line end: a quote in
    a number fails its conversion and one in a trajectory id is :func:`.arrow.suspicious`, and
    both send the file to one serial pass.
    """
    import pyarrow as pa


    lay = plan.lay
    first = plan.start if start is None else plan.start - plan.header_end + start  # a byte-order mark counted
    if span is not None:
        a, b = span
        raw = stream = _Span(plan.path, a, b)
    elif plan.gzip:
        a = 0
        raw = pa.OSFile(plan.path)
        stream = pa.CompressedInputStream(raw, "gzip")
        skip = first
        while skip > 0:
            got = len(stream.read(min(skip, 1 << 20)))
            if not got:
                raw.close()
                raise Fallback
            skip -= got
    else:
        a = 0
        raw = stream = _Span(plan.path, first, plan.size)
    quoted = span is None
    try:
        for table, numeric, col in _arrow_batches(plan, stream, plan.read, plan.convert, quoted):
            if col is not None and suspicious(col, quoted):
                raise Fallback
            yield lay, table, numeric, col, plan.rows_hint, min(1.0, (raw.tell() - a) / plan.size)
    finally:
        raw.close()


def _slow_batches(plan, filt):
    """The batches of the records :class:`.text.LineFilter` ``filt`` hands on, ``xi`` read as text (:func:`_xi_floats`).

    No comment or blank line reaches pyarrow, so an id starting with ``#`` is one.
    """
    lay = plan.lay
    xi = plan.cname[lay.pos["xi"]] if lay.has_xi else None
    for table, numeric, col in _arrow_batches(plan, filt, plan.read_slow, plan.convert_text, True):
        if xi is not None:
            table = table.set_column(table.schema.get_field_index(xi), xi, _xi_floats(table.column(xi)))
        yield lay, table, numeric, col, plan.rows_hint, min(1.0, filt.raw.tell_raw() / plan.size)
    if filt.pending is not None:
        raise Fallback  # a quoted cell never closed: the careful reader names its line


def _arrow_batches(plan, stream, read, convert, quoted: bool):
    """``(table, numeric column names, trajectory column)`` of each record batch pyarrow parses from ``stream``.

    :class:`Fallback` when pyarrow refuses the text or a trajectory id is missing.
    """
    import pyarrow as pa
    import pyarrow.csv as pacsv

    lay, cname = plan.lay, plan.cname
    guard = None if isinstance(stream, pa.NativeFile) else _ReadGuard(stream)
    reader = None
    try:
        parse = pacsv.ParseOptions(quote_char='"' if quoted else False, newlines_in_values=quoted,
                                   ignore_empty_lines=True, invalid_row_handler=skip_comment)
        reader = pacsv.open_csv(stream if guard is None else guard, read_options=read, parse_options=parse,
                                convert_options=convert, memory_pool=reading_pool())
        numeric = [cname[lay.pos[c]] for c in lay.numeric]
        for rb in reader:
            table = pa.Table.from_batches([rb])
            col = None
            if lay.has_traj:
                col = table.column(cname[lay.pos["trajectory"]])
                if col.null_count:
                    raise Fallback
            yield table, numeric, col
    except (pa.ArrowException, OSError, EOFError, ValueError):  # ValueError: also an InputError of the line filter
        raise Fallback from None
    finally:
        # pyarrow reads a Python stream on its read-ahead thread, which may still be inside ``read``
        # when an error ends the parse. The stream is closed next, and a read still running when the
        # interpreter exits aborts the process (PyGILState_Release): wait for it here.
        if reader is not None:
            with contextlib.suppress(pa.ArrowException, OSError, ValueError):  # the outcome is already known
                reader.close()
        if guard is not None:
            guard.finish()


class _ReadGuard:
    """A Python stream as pyarrow's read-ahead thread reads it: :meth:`finish` waits for a read in progress.

    After :meth:`finish` every read returns end of file, so no read of a closed stream is left running.
    """

    def __init__(self, stream):
        self._stream, self._lock, self._done = stream, threading.Lock(), False

    def readable(self):
        return True

    def seekable(self):
        return False

    @property
    def closed(self):
        return self._done

    def read(self, n=-1):
        with self._lock:
            return b"" if self._done else self._stream.read(n)

    def finish(self):
        with self._lock:  # blocks (the GIL released) until a read in progress returns
            self._done = True
