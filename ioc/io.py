"""Files (docs/design.md §5): the data files, the system file, the truth and result JSON.

Data: a CSV (plain or gzip-compressed, see :mod:`ioc.data.formats.csv` for the format), a
Parquet file with the same columns (:mod:`ioc.data.formats.parquet`), or a directory or glob
pattern of such files read as one dataset. Every problem is an :class:`~ioc.errors.InputError`
naming the file, the line (or row) and the column.

pyarrow is imported only when a data file is read, so ``import ioc`` stays fast.

See Also
--------
ioc.read_csv : Data files into a :class:`~ioc.data.dataset.Dataset`.
ioc.IOCResult.to_json : The result JSON.
numpy.savez : An NPZ with ``A`` and ``B`` is a system file too.

Examples
--------
A scenario's data, system and truth written and read back:

>>> import tempfile
>>> from pathlib import Path
>>> import numpy as np
>>> import ioc
>>> from ioc.io import write_json, write_system
>>> scenario = ioc.get_scenario("f16-nondiagonal")
>>> with tempfile.TemporaryDirectory() as folder:
...     folder = Path(folder)
...     ioc.write_csv(scenario.dataset(), folder / "data.csv.gz")
...     write_system(scenario.system, folder / "system.json")
...     write_json(scenario.truth(), folder / "truth.json")
...     data = ioc.read_csv(folder / "data.csv.gz", system=ioc.read_system(folder / "system.json"))
...     truth = ioc.read_truth(folder / "truth.json")
>>> data
Dataset(2 trajectories (1 probed), 2002 samples, n=3, m=1, continuous time, 2002 utility samples, with system)
>>> sorted(truth), bool(np.array_equal(truth["S"], scenario.cost.S))
(['K', 'P', 'R', 'S'], True)
>>> ioc.read_system("no-such-system.json")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ioc.errors.InputError: ...no-such-system.json...
"""

from __future__ import annotations

from .data.dataset import read_csv
from .data.formats.csv import write_csv
from .data.formats.system import read_system, read_truth, write_json, write_system

__all__ = ["read_csv", "write_csv", "read_system", "write_system", "read_truth", "write_json"]
