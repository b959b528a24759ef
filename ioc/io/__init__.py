"""File formats (docs/design.md §5): the data files, the system file, the truth and result JSON.

Data: a CSV (plain or gzip-compressed, see :mod:`ioc.io.csv` for the format), a Parquet
file with the same columns (:mod:`ioc.io.parquet`), or a directory or glob pattern of
such files read as one dataset. Every problem is an :class:`~ioc.errors.InputError`
naming the file, the line (or row) and the column.

pyarrow is imported only when a data file is read, so ``import ioc`` stays fast.
"""

from __future__ import annotations

import glob
from pathlib import Path

from ..errors import InputError
from ..model import Dataset
from .csv import write_csv
from .system import read_system, read_truth, write_json, write_system

__all__ = ["read_csv", "write_csv", "read_system", "write_system", "read_truth", "write_json"]

_DATA_SUFFIXES = (".csv", ".csv.gz", ".parquet", ".pq")


def _stem(path: Path) -> str:
    name = path.name
    for suffix in _DATA_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _expand(path) -> tuple[list, bool]:
    """The files behind ``path`` and whether it named several (a directory or a glob pattern)."""
    text = str(path)
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")
                       and f.name.lower().endswith(_DATA_SUFFIXES))
        if not files:
            raise InputError(f"{text}: the directory holds no data files (*.csv, *.csv.gz, *.parquet)")
        return files, True
    if not p.exists() and any(ch in text for ch in "*?["):
        files = sorted(Path(f) for f in glob.glob(text) if Path(f).is_file())
        if not files:
            raise InputError(f"{text}: no file matches this pattern")
        return files, True
    return [p], False


def _read_one(path: Path, name: str, columns=None):
    from .csv import read_csv_file
    from .parquet import PARQUET_MAGIC, read_parquet_file

    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError:
        magic = b""  # the reader names the problem
    if magic == PARQUET_MAGIC or path.name.lower().endswith((".parquet", ".pq")):
        return read_parquet_file(path, name, columns)
    return read_csv_file(path, name, columns)


def read_csv(path, system=None, columns=None) -> Dataset:
    """Read a data file, or several as one dataset, into a :class:`~ioc.model.Dataset`.

    Parameters
    ----------
    path : str or Path
        A data CSV (``.csv``, or gzip-compressed ``.csv.gz``), a Parquet file, a directory
        (its ``*.csv``, ``*.csv.gz`` and ``*.parquet`` files) or a glob pattern such as
        ``"runs/*.csv"``.
    system : LinearSystem, optional
        Attached to the dataset.
    columns : str or dict, optional
        Renames the file's columns to ours: ``{ours: theirs}`` or ``"t=time,x1=theta"``
        (:func:`ioc.columns.parse_columns`); python-control's names are recognised without it.

    Returns
    -------
    Dataset
        One trajectory per id of the ``trajectory`` column, in order of first appearance.
        A file without that column is one trajectory, named ``"0"`` when it is read alone
        and after its file name (without suffixes) when it is one of several files.

    Raises
    ------
    InputError
        For any problem, naming the file, the line (Parquet: the row) and the column.
    """
    from ._dataset import trajectories

    files, several = _expand(path)
    trajs, owner, shape = [], {}, None
    for f in files:
        name = str(f) if several else str(path)
        cols = _read_one(f, name, columns)
        lay = cols.layout
        if shape is None:
            shape = (lay.n, lay.m, name)
        elif (lay.n, lay.m) != shape[:2]:
            raise InputError(f"{name}: n={lay.n}, m={lay.m}, but {shape[2]} has n={shape[0]}, m={shape[1]} "
                             "(the files of one dataset need the same columns x1..xn, u1..um)")
        for tr in trajectories(cols, _stem(f) if several else "0"):
            if tr.name in owner:
                raise InputError(f"{name}: trajectory {tr.name!r} is also in {owner[tr.name]} (trajectory ids "
                                 "must be distinct across the files of one dataset)")
            owner[tr.name] = name
            trajs.append(tr)
    meta = {"source": str(path)}
    if several:
        meta["files"] = [str(f) for f in files]
    return Dataset(tuple(trajs), system, meta)
