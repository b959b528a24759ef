"""File formats (DESIGN §5): the data CSV, the system file, the truth and result JSON.

Data CSV: a header row, ``#`` comment lines allowed, columns by name in any order:
``trajectory`` (optional id), ``t``, ``x1..xn``, ``u1..um``, optional ``v1..vm``, optional
``xi`` (an empty cell means not measured). Any other empty or non-finite cell is an input
error naming the line and the column.
"""

from __future__ import annotations

import csv
import io as _io
import json
import re
from pathlib import Path

import numpy as np

from .errors import InputError
from .model import Dataset, LinearSystem, Trajectory

__all__ = ["read_csv", "write_csv", "read_system", "write_system", "read_truth", "write_json"]

_COLUMN = re.compile(r"^(x|u|v)([1-9][0-9]*)$")


def _numbered(name: str, cols: dict, prefix: str, required: bool) -> list[int]:
    nums = sorted(int(k[1:]) for k in cols if _COLUMN.match(k) and k[0] == prefix)
    if not nums:
        if required:
            raise InputError(f"{name}: no {prefix}1.. column (need t, x1..xn and u1..um)")
        return []
    missing = sorted(set(range(1, nums[-1] + 1)) - set(nums))
    if missing:
        raise InputError(
            f"{name}: column {prefix}{missing[0]} is missing (found {prefix}1..{prefix}{nums[-1]} with a gap)")
    return [cols[f"{prefix}{i}"] for i in nums]


def _read_text(path) -> str:
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, not a file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    if b"\x00" in raw:
        raise InputError(f"{path}: binary data, not a text CSV")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None


def read_csv(path, system=None) -> Dataset:
    """Read a data CSV into a :class:`Dataset` (see the module docstring for the format)."""
    name = str(path)
    text = _read_text(path)
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{name}: empty file (no header row)")
    try:
        rows = list(csv.reader([ln for _, ln in lines], strict=True))
    except csv.Error as exc:
        raise InputError(f"{name}: malformed CSV: {exc}") from None
    header = [h.strip() for h in rows[0]]
    lineno = [i for i, _ in lines]
    cols = {}
    for j, h in enumerate(header):
        if h in cols:
            raise InputError(f"{name}: duplicate column {h!r}")
        if not (h in ("t", "xi", "trajectory") or _COLUMN.match(h)):
            raise InputError(f"{name}: unknown column {h!r} (allowed: trajectory, t, x1..xn, u1..um, v1..vm, xi)")
        cols[h] = j
    if "t" not in cols:
        raise InputError(f"{name}: no 't' column")
    xs = _numbered(name, cols, "x", True)
    us = _numbered(name, cols, "u", True)
    vs = _numbered(name, cols, "v", False)
    if vs and len(vs) != len(us):
        raise InputError(f"{name}: {len(vs)} probe columns v1..v{len(vs)} for {len(us)} inputs u1..u{len(us)}")
    body = rows[1:]
    if not body:
        raise InputError(f"{name}: header only, no data rows")
    width = len(header)
    for r, row in enumerate(body):
        if len(row) != width:
            raise InputError(f"{name}: line {lineno[r + 1]} has {len(row)} cells, the header has {width}")
    cells = np.array(body, dtype=object).reshape(len(body), width)
    numeric = [cols["t"], *xs, *us, *vs]
    data = np.empty((len(body), len(numeric)))
    for c, j in enumerate(numeric):
        data[:, c] = _column(cells[:, j], header[j], name, lineno[1:], allow_empty=False)
    xi = _column(cells[:, cols["xi"]], "xi", name, lineno[1:], allow_empty=True) if "xi" in cols else None
    ids = cells[:, cols["trajectory"]].astype(str) if "trajectory" in cols else np.full(len(body), "0")
    n, m = len(xs), len(us)
    order = list(dict.fromkeys(ids.tolist()))
    trajs = []
    for tid in order:
        sel = np.flatnonzero(ids == tid)
        d = data[sel]
        t = d[:, 0]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            b = sel[bad[0] + 1]
            raise InputError(f"{name}: line {lineno[b + 1]}: t is not strictly increasing within trajectory {tid!r}")
        V = d[:, 1 + n + m:] if vs else None
        if V is not None and not V.any():
            V = None  # an all-zero probe is a pure expert trajectory
        try:
            trajs.append(Trajectory(t, d[:, 1:1 + n], d[:, 1 + n:1 + n + m], V,
                                    None if xi is None else xi[sel], name=tid))
        except InputError as exc:
            raise InputError(f"{name}: trajectory {tid!r}: {exc}") from None
    return Dataset(tuple(trajs), system, {"source": name})


def _column(cells, col, name, linenos, allow_empty):
    try:
        values = np.array([c.strip() or "nan" for c in cells], dtype=float)
    except ValueError:
        values = None
    if values is None:
        for r, c in enumerate(cells):
            try:
                float(c.strip() or "nan")
            except ValueError:
                raise InputError(f"{name}: line {linenos[r]}, column {col!r}: {c!r} is not a number") from None
    bad = np.isinf(values) if allow_empty else ~np.isfinite(values)
    if bad.any():
        r = int(np.argmax(bad))
        what = "empty" if not cells[r].strip() else f"non-finite ({cells[r].strip()!r})"
        raise InputError(f"{name}: line {linenos[r]}, column {col!r}: {what} value")
    return values


def write_csv(dataset: Dataset, path) -> None:
    """Write ``dataset`` as a data CSV (17 significant digits: the round trip is exact)."""
    n, m = dataset.n, dataset.m
    has_v = any(tr.V is not None for tr in dataset)
    has_xi = any(tr.xi is not None for tr in dataset)
    header = ["trajectory", "t", *(f"x{i + 1}" for i in range(n)), *(f"u{i + 1}" for i in range(m))]
    header += [f"v{i + 1}" for i in range(m)] if has_v else []
    header += ["xi"] if has_xi else []
    out = _io.StringIO()
    out.write(",".join(header) + "\n")
    for i, tr in enumerate(dataset):
        cols = [tr.t[:, None], tr.X, tr.U]
        if has_v:
            cols.append(np.zeros_like(tr.U) if tr.V is None else tr.V)
        if has_xi:
            cols.append((np.full(tr.k, np.nan) if tr.xi is None else tr.xi)[:, None])
        block = np.hstack(cols)
        tid = str(tr.name or i).replace(",", "_")
        buf = _io.StringIO()
        np.savetxt(buf, block, fmt="%.17g", delimiter=",")
        text = buf.getvalue().replace("nan", "")
        out.write("".join(f"{tid},{row}\n" for row in text.splitlines()))
    Path(path).write_text(out.getvalue())


def _matrix(obj, key, name):
    if key not in obj:
        raise InputError(f"{name}: missing {key!r}")
    try:
        M = np.array(obj[key], dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name}: {key!r} is not a numeric matrix (nested lists of numbers)") from None
    return M


def read_system(path) -> LinearSystem:
    """Read a system file: JSON ``{"A": [[...]], "B": [[...]]}`` or NPZ with arrays ``A``, ``B``."""
    name = str(path)
    p = Path(path)
    try:
        head = p.read_bytes()[:4]
    except FileNotFoundError:
        raise InputError(f"{name}: no such file") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot read: {exc.strerror}") from None
    if head.startswith(b"PK"):
        try:
            with np.load(p, allow_pickle=False) as z:
                obj = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile / numpy raise many types on corrupt files
            raise InputError(f"{name}: not a readable NPZ file ({type(exc).__name__})") from None
    else:
        try:
            obj = json.loads(_read_text(p))
        except json.JSONDecodeError as exc:
            raise InputError(f"{name}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        if not isinstance(obj, dict):
            raise InputError(f"{name}: the system file must be a JSON object with keys 'A' and 'B'")
    A, B = _matrix(obj, "A", name), _matrix(obj, "B", name)
    try:
        return LinearSystem(A, B)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def write_system(system: LinearSystem, path) -> None:
    write_json({"A": system.A, "B": system.B}, path)


def read_truth(path) -> dict:
    """Read a truth JSON (``S``, ``R`` and optionally ``K``, ``P``)."""
    name = str(path)
    try:
        obj = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{name}: the truth file must be a JSON object with keys 'S' and 'R'")
    out = {k: _matrix(obj, k, name) for k in ("S", "R")}
    for k in ("K", "P"):
        if obj.get(k) is not None:
            out[k] = _matrix(obj, k, name)
    return out


def write_json(obj, path) -> None:
    """Write a dict (numpy arrays become nested lists) as JSON."""
    from .result import _jsonable

    Path(path).write_text(json.dumps(_jsonable(obj), indent=2) + "\n")
