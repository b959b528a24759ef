"""The system file, the truth JSON and the result JSON (docs/design.md §5)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ...core.outputs import write_json_atomic
from ...errors import InputError
from ..model import LinearSystem
from .text import check_regular, readable

if TYPE_CHECKING:
    from ...core.hints import PathLike

#: Largest system, truth or result JSON file read (a system of thousands of states is megabytes).
JSON_CAP = 1 << 28

__all__ = ["read_system", "write_system", "read_truth", "write_json"]


def _read_bytes(path) -> bytes:
    """The bytes of a regular file of at most :data:`JSON_CAP` bytes."""
    check_regular(path, str(path), stdin=False)
    with readable(str(path)), open(path, "rb") as fh:
        raw = fh.read(JSON_CAP + 1)
    if len(raw) > JSON_CAP:
        raise InputError(f"{path}: larger than {JSON_CAP >> 20} MiB; not a system or truth file")
    return raw


def _read_text(path) -> str:
    raw = _read_bytes(path)
    if b"\x00" in raw:
        raise InputError(f"{path}: binary data, not a text file")
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.start})") from None


def _json_object(path, what: str) -> dict:
    """The JSON object in ``path`` (``what`` says what it must be when it is not an object)."""
    try:
        obj = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deeply to read") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise InputError(f"{path}: not valid JSON ({' '.join(str(exc).split())[:200]})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{path}: {what}")
    return obj


def _matrix(obj, key, name):
    if key not in obj:
        raise InputError(f"{name}: missing {key!r}")
    value = obj[key]
    if isinstance(value, np.ndarray) and value.dtype.kind not in "biuf":  # an NPZ array of text or complex
        raise InputError(f"{name}: {key!r} is a {value.dtype} array, not a real numeric matrix")
    if _has_text(value):
        raise InputError(f"{name}: {key!r} is not a numeric matrix: it holds text or booleans (nested lists of "
                         "numbers)")
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise InputError(f"{name}: {key!r} is not a numeric matrix (nested lists of numbers)") from None
    if not np.isfinite(M).all():
        raise InputError(f"{name}: {key!r} holds a non-finite or out-of-range number")
    return M


def _has_text(value) -> bool:
    """Whether nested lists hold a string or a bool (``np.array`` would read ``"1"`` and ``true`` as numbers)."""
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, (list, tuple)):
            stack.extend(v)
        elif isinstance(v, (str, bool, np.str_, np.bool_)):
            return True
    return False


def read_system(path: PathLike) -> LinearSystem:
    """Read a system file: JSON ``{"A": [[...]], "B": [[...]]}`` (plus ``"dt"``) or NPZ with ``A``, ``B`` (``dt``).

    Parameters
    ----------
    path : str or Path
        ``dt`` in seconds > 0 makes it a discrete-time system; absent, ``null`` or 0: continuous time.

    Returns
    -------
    LinearSystem

    Raises
    ------
    InputError
        An unreadable file, a missing or non-numeric matrix, a bad ``dt`` or mismatched shapes.

    See Also
    --------
    write_system : Writes one (JSON).
    ioc.read_csv : The data, which ``system=`` attaches it to.
    numpy.savez : An NPZ with ``A`` and ``B`` is a system file too.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import ioc
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = Path(folder) / "system.json"
    ...     _ = path.write_text('{"A": [[0, 1], [-2, -0.5]], "B": [[0], [1]], "dt": 0.01}')
    ...     system = ioc.read_system(path)
    >>> system.A.shape, system.B.shape, system.dt
    ((2, 2), (2, 1), 0.01)
    """
    name = str(path)
    p = Path(path)
    head = _read_bytes(p)[:4]
    if head.startswith(b"PK"):
        try:
            with np.load(p, allow_pickle=False) as z:
                obj = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile / numpy raise many types on corrupt files
            raise InputError(f"{name}: not a readable NPZ file ({type(exc).__name__})") from None
    else:
        obj = _json_object(p, "the system file must be a JSON object with keys 'A' and 'B'")
    A, B = _matrix(obj, "A", name), _matrix(obj, "B", name)
    dt = obj.get("dt")
    if dt is not None:  # docs/design.md §7: seconds > 0 is a discrete-time system; absent, null or 0 is continuous
        try:
            dt = float(np.asarray(dt, dtype=float).reshape(()))
        except (TypeError, ValueError):
            raise InputError(f"{name}: 'dt' must be a number of seconds, got {obj.get('dt')!r}") from None
        if not np.isfinite(dt) or dt < 0:
            raise InputError(f"{name}: 'dt' must be a finite number of seconds ≥ 0 (0: continuous time), got {dt!r}")
        dt = dt or None
    try:
        return LinearSystem(A, B, dt)
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None


def write_system(system: LinearSystem, path) -> None:
    """Write a system file (JSON with ``A``, ``B`` and, in discrete time, ``dt``)."""
    obj = {"A": system.A, "B": system.B}
    if system.dt is not None:
        obj["dt"] = float(system.dt)
    write_json(obj, path)


def read_truth(path: PathLike) -> dict[str, Any]:
    """Read a truth JSON (``S``, ``R`` and optionally ``K``, ``P``).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict
        ``{"S": ndarray, "R": ndarray}``, with ``"K"`` and ``"P"`` when the file has them.

    Raises
    ------
    InputError
        An unreadable file, or ``S`` or ``R`` missing or not a numeric matrix.

    See Also
    --------
    write_json : Writes one (``Scenario.truth()`` is such a dict).
    ioc.compare : Scores methods against a truth (``truth=``).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> import ioc
    >>> from ioc.io import write_json
    >>> scenario = ioc.get_scenario("f16-nondiagonal")
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     write_json(scenario.truth(), Path(folder) / "truth.json")
    ...     truth = ioc.read_truth(Path(folder) / "truth.json")
    >>> sorted(truth), bool(np.array_equal(truth["R"], scenario.cost.R))
    (['K', 'P', 'R', 'S'], True)
    """
    name = str(path)
    obj = _json_object(path, "the truth file must be a JSON object with keys 'S' and 'R'")
    out = {k: _matrix(obj, k, name) for k in ("S", "R")}
    for k in ("K", "P"):
        if obj.get(k) is not None:
            out[k] = _matrix(obj, k, name)
    return out


def write_json(obj, path) -> None:
    """Write a dict (numpy arrays become nested lists) as JSON, atomically (a unique temporary, then a rename)."""

    write_json_atomic(obj, path)
