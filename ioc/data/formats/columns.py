"""Column names of data files and tables: the ``--columns`` mapping and python-control's names.

Our names (docs/design.md §5): ``trajectory``, ``t``, ``x1..xn``, ``u1..um``, ``v1..vm``, ``xi``.

- ``--columns "t=time,x1=theta,u1=force"`` renames the file's columns to ours (our name = the
  file's name, docs/design.md §7); :func:`parse_columns` reads that text, and a dict ``{ours: theirs}``
  is accepted wherever a mapping is.
- python-control's ``TimeResponseData.to_pandas()`` names are recognised as they are:
  ``time`` → ``t``, ``x[0]`` → ``x1``, ``u[0]`` → ``u1`` (zero-based), ``trace`` →
  ``trajectory``; its output columns ``y[0]``, … are not data of ours and are dropped.

:func:`rename_header` applies both to a header; readers call it with the ``columns=`` they were
given.
"""

from __future__ import annotations

import re

from ...errors import InputError

__all__ = ["parse_columns", "rename_header", "OUR_NAME"]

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
