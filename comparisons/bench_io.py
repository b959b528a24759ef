"""Data-file reading benchmark (issue 14 items 1 and 6, issue 15 item 4, issue 32).

    python comparisons/bench_io.py [--rows N] [--repeats R] [--quick] [--out results/bench]

Writes a data CSV of ``N`` rows (default 10^6; n = 3, m = 1, with probe and utility columns:
the F-16 non-diagonal scenario, its exploratory trajectory lengthened) with ``ioc.io.write_csv``,
the same table as Parquet and a CSV of a fifth of the rows, then runs side by side, ``R`` times
interleaved (the order reversed every other time), each as a child process measured through a
launcher (``getrusage(RUSAGE_CHILDREN)``: wall time, CPU time of all its threads, peak RSS):

* ``numpy.loadtxt`` reading the CSV's numeric columns ``t, x1..x3, u1, v1`` (it cannot read
  the empty ``xi`` cells nor the id column, so it parses less than ioc does): the reference;
* the start-up (``import ioc.apps.cli``) and the reading alone (``ioc.read_csv``);
* ``ioc fit FILE --method oneshot --json out.json`` end to end, on the CSV and on the Parquet
  file (row groups of 2^17 rows), and the same with ``--backend stream`` (read in record batches,
  reduced as read), also on the CSV of a fifth of the rows (its memory should not change);

and in this process ``ioc.io.read_csv`` (also with its progress bar drawn, as on a terminal) and
``ioc.fit`` on the dataset already read (CPU, with and without the certificate). Ratios are the
median of the ratios of runs made next to each other; CPU is the one to trust on a shared machine.

Goals (issue 32): end to end CPU at most 1.0x and wall at most 0.8x ``numpy.loadtxt``'s, peak RSS at
most 250 MB; the streamed fit's CPU at most 1.2x the in-memory one's and its peak RSS the same at a
fifth of the rows. Writes ``bench_io.md`` and ``bench_io.json`` into ``--out``. The subprocesses run
this checkout's ``ioc`` (``python -m ioc`` with ``PYTHONPATH`` set), the same command as
``.venv/bin/ioc``. The package's bytecode is written first (:func:`compile_package`).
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

GOAL_RSS_MB = 250.0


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
use = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps([seconds, use.ru_maxrss / 1024.0, proc.returncode, proc.stderr.decode()[-500:],
                  use.ru_utime + use.ru_stime]))
"""


def measure_child(cmd, env) -> dict:
    """Wall seconds, CPU seconds (user + system, all its threads), peak RSS (MB) and exit code of one child process.

    A small launcher process runs the child and reports its ``RUSAGE_CHILDREN``: measured from
    this (large) process, the child's peak would include this process's memory, which Linux
    counts into a child's high-water mark when it forks and execs. CPU time is the measure to
    trust on a shared machine: wall time depends on whether a second core happened to be free.
    """
    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, *map(str, cmd)], env=env, capture_output=True,
                          text=True, check=True)
    seconds, rss, code, err, cpu = json.loads(proc.stdout)  # ru_maxrss is in KiB on Linux
    if code:
        print(f"  {' '.join(map(str, cmd))} failed ({code}): {err.strip()}", file=sys.stderr)
    return {"wall": seconds, "cpu": cpu, "rss": rss, "exit": code}


def run_child(cmd, env) -> tuple[float, float, int]:
    """Wall seconds, peak RSS (MB) and exit code of one child process (:func:`measure_child`)."""
    got = measure_child(cmd, env)
    return got["wall"], got["rss"], got["exit"]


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


def _median(runs, key):
    return float(np.median([r[key] for r in runs])) if runs else float("nan")


def _paired(num, den, key):
    """The paired ratios ``num[i][key] / den[i][key]`` of runs made side by side, and their median."""
    ratios = [a[key] / b[key] for a, b in zip(num, den) if not a["exit"] and not b["exit"]]
    return (float(np.median(ratios)) if ratios else float("nan")), ratios


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=1_000_000)
    p.add_argument("--repeats", type=int, default=3, help="side-by-side repetitions of the child processes "
                   "(the in-process measurements: best of these)")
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
        csv_path, pq_path, small_path = work / "data.csv", work / "data.parquet", work / "small.csv"
        t0 = time.perf_counter()
        ds, _ = dataset(rows)
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        write_csv(ds, csv_path)
        t_write = time.perf_counter() - t0
        small, _ = dataset(max(rows // 5, 20_000))  # the streamed memory at a fifth of the rows
        write_csv(small, small_path)
        del small
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        pq.write_table(pacsv.read_csv(csv_path, convert_options=pacsv.ConvertOptions(
            column_types={"trajectory": "string"})), pq_path, row_group_size=1 << 17)
        size_mb = csv_path.stat().st_size / 2**20
        print(f"{ds.n_samples} rows (n={ds.n}, m={ds.m}; {len(ds)} trajectories): simulated in {t_sim:.1f} s, "
              f"CSV {size_mb:.0f} MB written in {t_write:.1f} s, Parquet {pq_path.stat().st_size / 2**20:.0f} MB",
              flush=True)
        del ds

        def fit_cmd(path, *extra):
            return [sys.executable, "-m", "ioc", "fit", str(path), "--method", "oneshot", "--json",
                    str(work / "out.json"), "--quiet", *extra]

        loadtxt = (f"import numpy; numpy.loadtxt({str(csv_path)!r}, delimiter=',', skiprows=1, "
                   "usecols=range(1, 7))")
        children = {
            "numpy.loadtxt (python -c, 6 of 8 columns)": [sys.executable, "-c", loadtxt],
            "start-up: python -c 'import ioc.apps.cli'": [sys.executable, "-c", "import ioc.apps.cli"],
            "read only: python -c 'ioc.read_csv' (CSV)": [sys.executable, "-c",
                                                          f"import ioc; ioc.read_csv({str(csv_path)!r})"],
            "ioc fit --method oneshot (CSV)": fit_cmd(csv_path),
            "ioc fit --method oneshot --backend stream (CSV)": fit_cmd(csv_path, "--backend", "stream"),
            "ioc fit --method oneshot --backend stream (CSV, a fifth of the rows)": fit_cmd(small_path, "--backend",
                                                                                            "stream"),
            "ioc fit --method oneshot (Parquet)": fit_cmd(pq_path),
            "ioc fit --method oneshot --backend stream (Parquet)": fit_cmd(pq_path, "--backend", "stream"),
        }
        runs = {k: [] for k in children}
        best = {}

        def keep(key, seconds):
            if key not in best or seconds < best[key]:
                best[key] = seconds

        for rep in range(repeats):  # interleaved, the order reversed every other time: a slow spell hits all alike
            for key in (list(children) if rep % 2 == 0 else list(reversed(children))):
                runs[key].append(measure_child(children[key], env))
                r = runs[key][-1]
                print(f"  rep {rep} {key}: wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s, {r['rss']:.0f} MB, "
                      f"exit {r['exit']}", flush=True)
            t0 = time.perf_counter()
            data = read_csv(csv_path)
            keep("ioc.io.read_csv (CSV, in this process)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            with progress_bar_shown():
                read_csv(csv_path)
            keep("ioc.io.read_csv (CSV, progress bar drawn)", time.perf_counter() - t0)
            t0 = time.perf_counter()
            read_csv(pq_path)
            keep("ioc.io.read_csv (Parquet, in this process)", time.perf_counter() - t0)
            t0 = time.process_time()
            res = ioc.fit(data, "oneshot")
            keep("ioc.fit(oneshot) in this process, data already read (CPU)", time.process_time() - t0)
            t0 = time.process_time()
            ioc.fit(data, "oneshot", certify=False)
            keep("ioc.fit(oneshot, certify=False) in this process (CPU)", time.process_time() - t0)
            del data
    base = runs["numpy.loadtxt (python -c, 6 of 8 columns)"]
    e2e = runs["ioc fit --method oneshot (CSV)"]
    stream = runs["ioc fit --method oneshot --backend stream (CSV)"]
    lines = [f"# bench_io: {rows} rows, n = 3, m = 1 (CSV {size_mb:.0f} MB), {repeats} side-by-side repetitions",
             "", "Each child process measured through a launcher (getrusage RUSAGE_CHILDREN: CPU = user + system "
             "of all its threads; peak RSS). Ratios: the median of the ratios of runs made next to each other.", "",
             "| child process | wall (s) | CPU (s) | peak RSS (MB) | CPU / loadtxt (paired) "
             "| wall / loadtxt (paired) |",
             "|---|---:|---:|---:|---:|---:|"]
    for key, rs in runs.items():
        cpu_r, _ = _paired(rs, base, "cpu")
        wall_r, _ = _paired(rs, base, "wall")
        failed = sum(1 for r in rs if r["exit"])
        lines.append(f"| {key}{f' ({failed} failed)' if failed else ''} | {_median(rs, 'wall'):.2f} | "
                     f"{_median(rs, 'cpu'):.2f} | {max(r['rss'] for r in rs):.0f} | {cpu_r:.2f} | {wall_r:.2f} |")
    lines += ["", "| in this process | best seconds |", "|---|---:|"]
    lines += [f"| {k} | {v:.2f} |" for k, v in best.items()]
    cpu_e2e, cpu_pairs = _paired(e2e, base, "cpu")
    wall_e2e, wall_pairs = _paired(e2e, base, "wall")
    rss_e2e = max(r["rss"] for r in e2e)
    cpu_stream, _ = _paired(stream, e2e, "cpu")
    rss_small = max(r["rss"] for r in runs["ioc fit --method oneshot --backend stream (CSV, a fifth of the rows)"])
    rss_stream = max(r["rss"] for r in stream)
    goals = {
        "end to end CPU <= 1.0 x loadtxt": cpu_e2e <= 1.0,
        "end to end wall <= 0.8 x loadtxt": wall_e2e <= 0.8,
        "end to end peak RSS <= 250 MB": rss_e2e <= GOAL_RSS_MB,
        "streamed CPU <= 1.2 x the in-memory fit": cpu_stream <= 1.2,
        "streamed peak RSS constant in the rows (within 10 %)": rss_stream <= 1.1 * rss_small,
    }
    lines += ["", f"end to end (CSV): CPU {cpu_e2e:.2f} x loadtxt (runs {', '.join(f'{r:.2f}' for r in cpu_pairs)}), "
              f"wall {wall_e2e:.2f} x (runs {', '.join(f'{r:.2f}' for r in wall_pairs)}), peak RSS {rss_e2e:.0f} MB",
              f"streamed (CSV): CPU {cpu_stream:.2f} x the in-memory fit; peak RSS {rss_stream:.0f} MB at {rows} rows "
              f"against {rss_small:.0f} MB at a fifth of them",
              f"oneshot converged: {res.converged}", ""]
    lines += [f"- {'met' if ok else 'NOT met'}: {goal}" for goal, ok in goals.items()]
    text = "\n".join(lines)
    print(text)
    (out / "bench_io.md").write_text(text + "\n")
    (out / "bench_io.json").write_text(json.dumps(
        {"rows": rows, "repeats": repeats, "csv_mb": size_mb, "children": runs, "in_process_best_seconds": best,
         "goals": goals, "goal_rss_mb": GOAL_RSS_MB}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
