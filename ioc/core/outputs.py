"""Writing outputs safely: checks before any work, atomic replacement, one JSON encoder.

- :func:`check_output_file` / :func:`check_output_dir` validate a destination before a
  command does any work (an :class:`~ioc.errors.InputError`, exit 2, naming the flag).
- :func:`atomic_path` yields a uniquely named temporary file in the destination's folder and
  moves it into place with :func:`os.replace` only when the writer succeeded, so a reader never
  sees a half-written file and concurrent writers never share a temporary name. Destinations
  that are not regular files (``/dev/null``, ``/dev/full``, a FIFO) are written directly.
- :func:`dumps_json` is the one JSON encoding of results, truths and reports (numpy arrays as
  nested lists, non-finite numbers as null).
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
from pathlib import Path

import numpy as np

from ..errors import InputError, OutputError

__all__ = ["check_output_file", "check_output_dir", "atomic_path", "atomic_write_text", "dumps_json", "jsonable",
           "write_json_atomic"]


def _label(path, flag) -> str:
    return f"{flag} {str(path)!r}" if flag else repr(str(path))


def _existing_ancestor(p: Path) -> Path:
    q = p
    while not q.exists() and q != q.parent:
        q = q.parent
    return q


def check_output_file(path, flag: str = "") -> Path:
    """A path a file can be written to: not empty, not a folder, in an existing writable folder."""
    if path is None or str(path).strip() == "":
        raise InputError(f"{flag or 'the output path'} is empty; give a file name")
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{_label(path, flag)} is a folder; give a file name (e.g. {p / 'out.json'})")
    if p.exists() and not p.is_file():
        return p  # a device or FIFO: written directly
    parent = p.parent
    if not parent.exists():
        raise InputError(f"{_label(path, flag)}: the folder {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise InputError(f"{_label(path, flag)}: {str(parent)!r} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{_label(path, flag)}: the folder {str(parent)!r} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise InputError(f"{_label(path, flag)}: the file exists and is not writable")
    return p


def check_output_dir(path, flag: str = "") -> Path:
    """A folder outputs can be written into: an existing writable folder, or one that can be created."""
    if path is None or str(path).strip() == "":
        raise InputError(f"{flag or 'the output folder'} is empty; give a folder name")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{_label(path, flag)} exists and is not a folder")
    base = _existing_ancestor(p)
    if not base.is_dir():
        raise InputError(f"{_label(path, flag)}: {str(base)!r} is not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{_label(path, flag)}: {str(base)!r} is not writable")
    return p


def _is_special(p: Path) -> bool:
    try:
        return not stat.S_ISREG(os.stat(p).st_mode)
    except FileNotFoundError:
        return False


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    The temporary name is unique (:func:`tempfile.mkstemp`) and keeps the suffix, so writers
    that infer the format from it (matplotlib) work. On failure it is removed and ``path`` is
    left as it was. An :class:`OSError` becomes an :class:`~ioc.errors.OutputError`.
    """
    p = Path(path)
    if _is_special(p):
        try:
            yield p
        except OSError as exc:
            raise OutputError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
        return
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp" + p.suffix, dir=p.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        with contextlib.suppress(OSError):  # keep the usual permissions, not mkstemp's 0600
            mask = os.umask(0)
            os.umask(mask)
            os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, p)
    except OSError as exc:
        raise OutputError(f"cannot write {str(p)!r}: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()


def dumps_json(obj) -> str:
    """The JSON text of ``obj`` (numpy arrays as nested lists, non-finite numbers as null)."""
    return json.dumps(jsonable(obj), indent=2) + "\n"


def write_json_atomic(obj, path) -> None:
    """:func:`dumps_json` written atomically."""
    atomic_write_text(path, dumps_json(obj))


def jsonable(value):
    """``value`` with NumPy arrays and scalars as lists and Python numbers (non-finite floats as None)."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if np.isfinite(v) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value
