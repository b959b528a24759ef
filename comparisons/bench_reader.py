"""Two checkouts' CSV readers side by side: the first read in a fresh process and a warm read.

    python comparisons/bench_reader.py --against /tmp/ioc_main [--rows 200000] [--repeats 7]

``--against`` is a directory holding another ``ioc`` package (for instance main's, unpacked by
``git archive main ioc | tar -x -C /tmp/ioc_main``). The data CSV is the one of
``comparisons/bench_io.py`` (the F-16 non-diagonal scenario, ``xi`` in every row). Each
repetition runs one fresh process per checkout, in alternating order, so that a slow spell of a
shared machine hits both alike; each process imports ``ioc`` and then times ``ioc.read_csv``
four times: the first read (pyarrow's import included) and the best of the three warm ones.
Prints the medians and the median of the paired ratios (this checkout over ``--against``).
Both packages' bytecode is written first (:func:`bench_io.compile_package`).

``--variant spaces`` writes one ``xi`` cell of only spaces near the middle of the file (a file
the fast path refuses for one batch); ``--variant comment`` a comment line with as many cells as
the header there; ``--variant bad`` a bad cell there (the time to name it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "comparisons"))

from bench_io import compile_package, dataset  # noqa: E402

from ioc.io import write_csv  # noqa: E402

_CHILD = """
import json, sys, time
t0 = time.perf_counter()
import ioc
t1 = time.perf_counter()
times = []
for _ in range(4):
    s = time.perf_counter()
    try:
        ioc.read_csv(sys.argv[1])
    except ioc.InputError as exc:
        error = str(exc)
    else:
        error = None
    times.append(time.perf_counter() - s)
assert ioc.__file__.startswith(sys.argv[2]), ioc.__file__
print(json.dumps({"import": t1 - t0, "first": times[0], "warm": min(times[1:]), "error": error,
                  "compute": "pyarrow.compute" in sys.modules}))
"""


def run(root: Path, path: Path) -> dict:
    """One fresh process reading ``path`` with the ``ioc`` under ``root``."""
    env = dict(os.environ, PYTHONPATH=str(root))
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(root)], env=env, capture_output=True,
                          text=True, check=True, cwd=tempfile.gettempdir())
    return json.loads(proc.stdout)


def write_variant(path: Path, variant: str) -> None:
    """Put one line pyarrow misreads near the middle of the data CSV at ``path``."""
    lines = path.read_bytes().split(b"\n")
    mid = len(lines) // 2
    if variant == "spaces":
        head, _, _ = lines[mid].rpartition(b",")
        lines[mid] = head + b",   "
    elif variant == "comment":
        cells = lines[0].count(b",") + 1
        lines.insert(mid, b"# " + b",".join(b"c" for _ in range(cells)))
    elif variant == "bad":
        cells = lines[mid].split(b",")
        cells[2] += b"x"
        lines[mid] = b",".join(cells)
    path.write_bytes(b"\n".join(lines))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--against", type=Path, help="a directory holding the other ioc package (without it, nothing "
                   "to compare: the script says so and exits 0, as under 'make bench')")
    p.add_argument("--rows", type=int, default=200_000)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--variant", choices=("plain", "spaces", "comment", "bad"), default="plain")
    p.add_argument("--out", help="accepted for comparisons/bench.py; the table is printed")
    p.add_argument("--quick", action="store_true", help="2*10^4 rows, 3 repeats")
    args = p.parse_args(argv)
    if args.against is None:
        print("bench_reader compares two checkouts' readers: pass --against DIR (e.g. main's package from "
              "'git archive main ioc | tar -x -C DIR'); skipped")
        return 0
    if args.quick:
        args.rows, args.repeats = 20_000, 3
    other = args.against.resolve()
    for root in (ROOT, other):
        compile_package(root)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "data.csv"
        ds, _ = dataset(args.rows)
        write_csv(ds, path)
        del ds
        if args.variant != "plain":
            write_variant(path, args.variant)
        print(f"{args.rows} rows, {path.stat().st_size / 2**20:.0f} MB ({args.variant}); "
              f"this checkout {ROOT} against {other}")
        got = {"this": [], "other": []}
        for rep in range(args.repeats):
            order = [("this", ROOT), ("other", other)]
            for key, root in order if rep % 2 == 0 else order[::-1]:
                got[key].append(run(root, path))
    lines = ["| measurement | this (s) | against (s) | paired ratio (median, range) |", "|---|---:|---:|---:|"]
    for what in ("first", "warm"):
        mine = np.array([r[what] for r in got["this"]])
        theirs = np.array([r[what] for r in got["other"]])
        ratio = mine / theirs
        lines.append(f"| {what} read | {np.median(mine):.3f} | {np.median(theirs):.3f} | "
                     f"{np.median(ratio):.2f} ({ratio.min():.2f}-{ratio.max():.2f}) |")
    lines.append("")
    lines.append(f"pyarrow.compute imported: this {got['this'][0]['compute']}, against {got['other'][0]['compute']}")
    for key in ("this", "other"):
        if got[key][0]["error"]:
            lines.append(f"{key}: {got[key][0]['error']}")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
