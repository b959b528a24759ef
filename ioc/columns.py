"""Column names of data files and tables: the ``--columns`` mapping and python-control's names.

Our names (docs/design.md §5): ``trajectory``, ``t``, ``x1..xn``, ``u1..um``, ``v1..vm``, ``xi``.

- ``--columns "t=time,x1=theta,u1=force"`` renames the file's columns to ours (our name = the
  file's name, docs/design.md §7); :func:`parse_columns` reads that text, and a dict ``{ours: theirs}``
  is accepted wherever a mapping is.
- python-control's ``TimeResponseData.to_pandas()`` names are recognised as they are:
  ``time`` → ``t``, ``x[0]`` → ``x1``, ``u[0]`` → ``u1`` (zero-based), ``trace`` →
  ``trajectory``; its output columns ``y[0]``, … are not data of ours and are dropped.

:func:`rename_header` applies both to a header; readers call it with the ``columns=`` they were
given. :func:`read_csv` passes ``columns`` to :func:`ioc.io.read_csv` when that reader takes it
and otherwise rewrites the header into a temporary copy of the file (line numbers kept).
"""

from __future__ import annotations

import re

from .errors import InputError

__all__ = ["parse_columns", "rename_header", "OUR_NAME", "read_csv"]

#: A name of ours (the data CSV's columns).
OUR_NAME = re.compile(r"^(t|xi|trajectory|[xuv][1-9][0-9]*)$")
_CONTROL = re.compile(r"^([xu])\[([0-9]+)\]$")
_CONTROL_OUTPUT = re.compile(r"^y\[[0-9]+\]$")
_CONTROL_PLAIN = {"time": "t", "trace": "trajectory"}


def parse_columns(spec, flag: str = "columns") -> dict:
    """``"t=time,x1=theta"`` (or a dict) → ``{ours: theirs}``, checked.

    Our names must be names of the data CSV; neither side may repeat. Names are taken as
    written (surrounding spaces removed); a file column whose name contains ``,`` or ``=``
    cannot be renamed from the command line (rename it in the file, or pass a dict).
    """
    if spec is None:
        return {}
    if isinstance(spec, dict):
        pairs = [(str(k).strip(), str(v).strip()) for k, v in spec.items()]
    elif isinstance(spec, str):
        items = [s for s in (p.strip() for p in spec.split(",")) if s]
        if not items:
            raise InputError(f"{flag} is empty; give ours=theirs pairs, e.g. t=time,x1=theta")
        pairs = []
        for item in items:
            if item.count("=") != 1:
                raise InputError(f"{flag}: {item!r} is not of the form ours=theirs (e.g. t=time)")
            ours, theirs = (s.strip() for s in item.split("="))
            pairs.append((ours, theirs))
    else:
        raise InputError(f"{flag} must be a string 'ours=theirs,...' or a dict {{ours: theirs}}, "
                         f"got {type(spec).__name__}")
    out = {}
    seen = {}
    for ours, theirs in pairs:
        if not OUR_NAME.match(ours):
            raise InputError(f"{flag}: {ours!r} is not one of our column names (trajectory, t, x1..xn, u1..um, "
                             "v1..vm, xi); the form is ours=theirs")
        if not theirs:
            raise InputError(f"{flag}: {ours}= names no column of the file")
        if ours in out:
            raise InputError(f"{flag}: {ours!r} is mapped twice")
        if theirs in seen:
            raise InputError(f"{flag}: the file's column {theirs!r} is mapped to both {seen[theirs]!r} and {ours!r}")
        out[ours] = theirs
        seen[theirs] = ours
    return out


def rename_header(header, columns=None, *, source: str = "the data", flag: str = "columns") -> list:
    """Our name for each of ``header`` (``None``: a column to drop, python-control's outputs).

    ``columns`` (text or ``{ours: theirs}``) is applied first; then python-control names not
    already taken are translated. A mapped column the header lacks, or two columns that end up
    with one name, are input errors.
    """
    mapping = parse_columns(columns, flag)
    names = [str(h).strip() for h in header]
    theirs_to_ours = {v: k for k, v in mapping.items()}
    missing = [v for v in theirs_to_ours if v not in names]
    if missing:
        raise InputError(f"{source}: {flag} names the column {missing[0]!r}, which is not in the header "
                         f"(columns: {', '.join(names)})")
    out = [theirs_to_ours.get(h, h) for h in names]
    taken = set(out)
    for j, h in enumerate(names):
        if h in theirs_to_ours:
            continue
        m = _CONTROL.match(h)
        alias = f"{m.group(1)}{int(m.group(2)) + 1}" if m else _CONTROL_PLAIN.get(h)
        if alias is not None and alias not in taken:
            out[j] = alias
            taken.add(alias)
        elif _CONTROL_OUTPUT.match(h):
            out[j] = None
    seen = {}
    for h, new in zip(names, out):
        if new is None:
            continue
        if new in seen:
            raise InputError(f"{source}: duplicate column {new!r}" + ("" if h == seen[new] else
                             f" (the columns {seen[new]!r} and {h!r} both give it)"))
        seen[new] = h
    return out


def _signature_takes_columns(fn) -> bool:
    import inspect

    try:
        return "columns" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def read_csv(path, system=None, columns=None):
    """:func:`ioc.io.read_csv` with column renaming (``columns`` and python-control's names).

    When the reader takes ``columns=`` it is passed through; otherwise, if the header needs a
    change, a temporary copy with the header rewritten (dropped columns removed from every
    row, comment lines kept so line numbers stay right) is read, and messages name the
    original file.
    """
    import csv
    import os
    import tempfile
    from io import StringIO as _StringIO
    from pathlib import Path

    from . import io as _io

    reader = _io.read_csv
    if _signature_takes_columns(reader):
        return reader(path, system, columns=columns)
    p = Path(path)
    if p.suffix.lower() != ".csv" or not p.is_file():
        if columns and p.exists():
            parse_columns(columns)
            raise InputError(f"{path}: a column mapping renames the columns of one plain .csv file only (for now)")
        return reader(path, system)  # the reader's own messages (missing file, other formats)
    try:
        raw = p.read_bytes()
        text = raw.decode("utf-8-sig")
    except (OSError, UnicodeDecodeError):
        return reader(path, system)  # the reader names the problem
    if "\x00" in text:
        return reader(path, system)
    lines = text.splitlines()
    head = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if head is None:
        return reader(path, system)
    try:
        header = next(csv.reader([lines[head]]))
    except csv.Error:
        return reader(path, system)
    new = rename_header(header, columns, source=str(path))
    if new == [h.strip() for h in header]:
        return reader(path, system)
    keep = [j for j, h in enumerate(new) if h is not None]

    def join(cells):
        buf = _StringIO()
        csv.writer(buf, lineterminator="").writerow(cells)
        return buf.getvalue()

    out_lines = list(lines)
    out_lines[head] = join([new[j] for j in keep])
    if len(keep) < len(new):
        for i in range(head + 1, len(lines)):
            ln = lines[i]
            if not ln.strip() or ln.lstrip().startswith("#"):
                continue
            try:
                cells = next(csv.reader([ln]))
            except csv.Error:
                continue  # the reader reports it
            if len(cells) == len(new):
                out_lines[i] = join([cells[j] for j in keep])
    fd, tmp = tempfile.mkstemp(prefix="ioc-columns-", suffix=".csv")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write("\n".join(out_lines) + "\n")
        try:
            ds = reader(tmp, system)
        except InputError as exc:
            raise InputError(str(exc).replace(tmp, str(path))) from None
    finally:
        os.unlink(tmp)
    ds.meta["source"] = str(path)
    return ds
