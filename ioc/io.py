"""Files (docs/design.md §5): the data files, the system file, the truth and result JSON.

Data: a CSV (plain or gzip-compressed, see :mod:`ioc.data.formats.csv` for the format), a
Parquet file with the same columns (:mod:`ioc.data.formats.parquet`), or a directory or glob
pattern of such files read as one dataset. Every problem is an :class:`~ioc.errors.InputError`
naming the file, the line (or row) and the column.

pyarrow is imported only when a data file is read, so ``import ioc`` stays fast.
"""

from __future__ import annotations

from .data.dataset import read_csv
from .data.formats.csv import write_csv
from .data.formats.system import read_system, read_truth, write_json, write_system

__all__ = ["read_csv", "write_csv", "read_system", "write_system", "read_truth", "write_json"]
