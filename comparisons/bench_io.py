"""Data-file reading benchmark (issue 14 items 1 and 6, issue 15 item 4).

    python comparisons/bench_io.py [--rows N] [--repeats R] [--quick] [--out results/bench]

Writes a data CSV of ``N`` rows (default 10^6; n = 3, m = 1, with probe and utility columns:
the F-16 non-diagonal scenario, its exploratory trajectory lengthened) with ``ioc.io.write_csv``
and the same table as Parquet, then measures side by side in one run, best of ``R``:

* ``numpy.loadtxt`` reading the CSV's numeric columns ``t, x1..x3, u1, v1`` (it cannot read
  the empty ``xi`` cells nor the id column, so it parses less than ioc does);
* ``ioc.io.read_csv`` on the CSV and on the Parquet file (in this process), and on the CSV
  with its progress bar drawn (as on a terminal; it shows for files over 50 MB);
* ``ioc fit FILE --method oneshot --json out.json`` end to end as a subprocess, on the CSV and
  on the Parquet file (row groups of 2^17 rows), with its peak RSS (``ru_maxrss`` of that child),
  and the same with ``--backend stream`` (read in record batches, reduced as read);
* ``numpy.loadtxt`` in a fresh process (``python -c``) just before each end-to-end CSV run: the
  median of those paired ratios follows a slow or fast spell of a shared machine;
* the parts of that end-to-end time: the start-up (``import ioc.apps.cli``), the reading alone (a
  subprocess calling ``ioc.read_csv``, with its peak RSS) and ``ioc.fit`` in this process on the
  dataset already read.

The package's bytecode is written first (:func:`compile_package`).

Goals: the end-to-end oneshot fit no slower than ``numpy.loadtxt`` reading the same file, and
a peak RSS of at most 400 MB. Writes ``bench_io.md`` and ``bench_io.json`` into ``--out``.
The subprocesses run this checkout's ``ioc`` (``python -m ioc`` with ``PYTHONPATH`` set), the
same command as ``.venv/bin/ioc``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import ioc  # noqa: E402
from ioc.data.simulate import TrajectorySpec, simulate_dataset  # noqa: E402
from ioc.io import read_csv, write_csv  # noqa: E402

GOAL_RSS_MB = 400.0


def dataset(rows: int):
    """F-16 non-diagonal data of ``rows`` samples: the 10 s expert run and a long probed run, ξ everywhere."""
    sc = ioc.get_scenario("f16-nondiagonal")
    expert, explore = sc.specs
    dt = explore.dt
    k_expert = int(round(expert.duration / dt)) + 1
    specs = (expert, TrajectorySpec(explore.x0, (rows - k_expert - 1) * dt, dt, explore.probe, name=explore.name))
    return simulate_dataset(sc.system, sc.cost, specs, sc.utility), sc


_LAUNCHER = """
import json, resource, subprocess, sys, time
start = time.perf_counter()
proc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
seconds = time.perf_counter() - start
rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
print(json.dumps([seconds, rss, proc.returncode, proc.stderr.decode()[-500:]]))
"""


def run_child(cmd, env) -> tuple[float, float, int]:
    """Wall seconds, peak RSS (MB) and exit code of one child process.

    A small launcher process runs the child and reports ``RUSAGE_CHILDREN``'s ``ru_maxrss``:
    measured from this (large) process, the child's peak would include this process's memory,
    which Linux counts into a child's high-water mark when it forks and execs.
    """
    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, *map(str, cmd)], env=env, capture_output=True,
                          text=True, check=True)
    seconds, rss, code, err = json.loads(proc.stdout)
    if code:
        print(f"  {' '.join(map(str, cmd))} failed ({code}): {err.strip()}", file=sys.stderr)
    return seconds, rss, code  # ru_maxrss is in KiB on Linux


@contextlib.contextmanager
def progress_bar_shown():
    """Draw the reader's progress bar (into a buffer) as on a terminal, whatever the file's size."""
    import ioc.core.progress as progress
    import ioc.data.formats.csv as iocsv

    class Shown(progress.Progress):
        def __init__(self, total, desc="", enabled=None, stream=None):
            super().__init__(total, desc, True, io.StringIO())

    saved = progress.Progress, iocsv.PROGRESS_BYTES
    progress.Progress, iocsv.PROGRESS_BYTES = Shown, 0
    try:
        yield
    finally:
        progress.Progress, iocsv.PROGRESS_BYTES = saved


def compile_package(root=ROOT):
    """Write the bytecode of the ``ioc`` under ``root``, as an installed package has it (``make`` does the same).

    NumPy and pyarrow start from their cached bytecode. A checkout without it (a fresh copy, with
    ``PYTHONDONTWRITEBYTECODE`` set as on these machines) would compile ioc's sources again in every
    child: about 0.15 s of each end-to-end run, measured on 2 cores, that no installed ``ioc`` pays.
    """
    import compileall

    compileall.compile_dir(Path(root) / "ioc", quiet=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--repeats", type=int, default=2, help="best of this many runs of each measurement")
    p.add_argument("--quick", action="store_true", help="10^5 rows, one run")
    p.add_argument("--out", default="results/bench")
    p.add_argument("--keep", metavar="DIR", help="write the data files here instead of a temporary directory")
    args = p.parse_args(argv)
    rows, repeats = (100_000, 1) if args.quick else (args.rows, args.repeats)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    compile_package()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep) if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        csv_path, pq_path = work / "data.csv", work / "data.parquet"
        t0 = time.perf_counter()
        ds, _ = dataset(rows)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_csv(ds, csv_path)
        t_write = time.perf_counter() - t0
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        pq.write_table(pacsv.read_csv(csv_path, convert_options=pacsv.ConvertOptions(
            column_types={"trajectory": "string"})), pq_path, row_group_size=1 << 17)
        size_mb = csv_path.stat().st_size / 2**20
        print(f"{ds.n_samples} rows (n={ds.n}, m={ds.m}; {len(ds)} trajectories): simulated in {t_sim:.1f} s, "
              f"CSV {size_mb:.0f} MB written in {t_write:.1f} s, Parquet {pq_path.stat().st_size / 2**20:.0f} MB")
        del ds

        fit_cmd = [sys.executable, "-m", "ioc", "fit", None, "--method", "oneshot", "--json",
                   str(work / "out.json"), "--quiet"]
        best = {}
        pairs = []  # each CSV end-to-end run over the loadtxt subprocess run just before it

        def keep(key, seconds, rss=None):
            old = best.get(key)
            if old is None or seconds < old[0]:
                best[key] = (seconds, rss)

        for _ in range(repeats):  # interleaved, so a slow spell of a shared machine hits all alike
            t0 = time.perf_counter()
            np.loadtxt(csv_path, delimiter=",", skiprows=1, usecols=range(1, 2 + 3 + 1 + 1))
            keep("numpy.loadtxt (CSV, 6 of 8 columns)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            data = read_csv(csv_path)
            keep("ioc.io.read_csv (CSV)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            with progress_bar_shown():
                read_csv(csv_path)
            keep("ioc.io.read_csv (CSV, progress bar drawn)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            read_csv(pq_path)
            keep("ioc.io.read_csv (Parquet)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            res = ioc.fit(data, "oneshot")
            keep("ioc.fit(oneshot) in process, data already read", time.perf_counter() - t0)
            del data
            sec, rss, _ = run_child([sys.executable, "-c", "import ioc.apps.cli"], env)
            keep("start-up: python -c 'import ioc.apps.cli'", sec, rss)
            for label, path in (("CSV", csv_path), ("Parquet", pq_path)):
                sec, rss, _ = run_child([sys.executable, "-c", f"import ioc; ioc.read_csv({str(path)!r})"], env)
                keep(f"read only: python -c 'ioc.read_csv' (subprocess, {label})", sec, rss)
                cmd = [str(path) if c is None else c for c in fit_cmd]
                if label == "CSV":
                    loadtxt = (f"import numpy; numpy.loadtxt({str(path)!r}, delimiter=',', skiprows=1, "
                               "usecols=range(1, 7))")
                    sec_l, _, _ = run_child([sys.executable, "-c", loadtxt], env)
                    keep("numpy.loadtxt (subprocess: python -c, CSV)", sec_l)
                sec, rss, code = run_child(cmd, env)
                if code == 0:
                    keep(f"ioc fit --method oneshot (subprocess, {label})", sec, rss)
                    if label == "CSV":
                        pairs.append(sec / sec_l)
                sec, rss, code = run_child(cmd + ["--backend", "stream"], env)
                if code == 0:
                    keep(f"ioc fit --method oneshot --backend stream (subprocess, {label})", sec, rss)
    base = best["numpy.loadtxt (CSV, 6 of 8 columns)"][0]
    lines = [f"# bench_io: {rows} rows, n = 3, m = 1 (CSV {size_mb:.0f} MB), best of {repeats}", "",
             "| measurement | seconds | / numpy.loadtxt | peak RSS (MB) |", "|---|---:|---:|---:|"]
    for key, (sec, rss) in best.items():
        lines.append(f"| {key} | {sec:.2f} | {sec / base:.2f} | {'' if rss is None else f'{rss:.0f}'} |")
    e2e = best.get("ioc fit --method oneshot (subprocess, CSV)")
    lines.append("")
    if e2e:
        fit_s = best["ioc.fit(oneshot) in process, data already read"][0]
        lines.append(f"end to end (CSV) / numpy.loadtxt = {e2e[0] / base:.2f} (goal <= 1); "
                     f"peak RSS {e2e[1]:.0f} MB (goal <= {GOAL_RSS_MB:.0f}); "
                     f"the fit itself is {fit_s / e2e[0]:.0%} of the end-to-end time")
        lines.append(f"paired: each end-to-end run over the loadtxt subprocess just before it: median "
                     f"{np.median(pairs):.2f} (runs {', '.join(f'{r:.2f}' for r in pairs)})")
    for label in ("CSV", "Parquet"):
        got = best.get(f"ioc fit --method oneshot --backend stream (subprocess, {label})")
        if got:
            lines.append(f"streamed end to end ({label}) / numpy.loadtxt = {got[0] / base:.2f}; "
                         f"peak RSS {got[1]:.0f} MB")
    lines.append(f"oneshot converged: {res.converged}")
    text = "\n".join(lines)
    print(text)
    (out / "bench_io.md").write_text(text + "\n")
    (out / "bench_io.json").write_text(json.dumps(
        {"rows": rows, "repeats": repeats, "csv_mb": size_mb, "paired_ratios": pairs,
         "results": {k: {"seconds": s, "ratio_to_loadtxt": s / base, "peak_rss_mb": r} for k, (s, r) in best.items()},
         "goal_rss_mb": GOAL_RSS_MB}, indent=2) + "\n")
    ok = e2e is not None and e2e[0] <= base and e2e[1] <= GOAL_RSS_MB
    print("goals met" if ok else "goals NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())
