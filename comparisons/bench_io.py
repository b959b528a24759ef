"""Data-file reading benchmark (issue 14 items 1 and 6, issue 15 item 4, issue 32).

    python comparisons/bench_io.py [--rows N] [--repeats R] [--quick] [--out results/bench]
                                   [--only e2e] [--against TREE] [--phases] [--keep DIR]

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

``--only e2e`` runs only ``numpy.loadtxt`` and ``ioc fit`` on the CSV (the goals' pair), ``--against TREE``
adds ``ioc fit`` from another checkout (``PYTHONPATH=TREE``; e.g. a ``git worktree`` of main) to every
repetition, paired with this checkout's, and ``--phases`` first prints the CPU of each phase of the fit
in one child process with every thread's work on one (:func:`phases`). Each run records the
machine's load (the 1-minute load average before it). ``--keep DIR`` keeps the data files there and
reads them again next time (same ``--rows``).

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


def load_average() -> float:
    """The machine's 1-minute load average (NaN where /proc is not there)."""
    try:
        with open("/proc/loadavg") as f:
            return float(f.read().split()[0])
    except OSError:
        return float("nan")


def measure_child(cmd, env, cwd=None) -> dict:
    """Wall seconds, CPU seconds (user + system, all its threads), peak RSS (MB) and exit code of one child process.

    A small launcher process runs the child and reports its ``RUSAGE_CHILDREN``: measured from
    this (large) process, the child's peak would include this process's memory, which Linux
    counts into a child's high-water mark when it forks and execs. CPU time is the measure to
    trust on a shared machine: wall time depends on whether a second core happened to be free.
    ``cwd``: the child's directory; ``python -m ioc`` imports the ``ioc`` found there before any on
    ``PYTHONPATH``, so a child running another checkout's ``ioc`` must start in that checkout.
    """
    load = load_average()
    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, *map(str, cmd)], env=env, capture_output=True,
                          text=True, check=True, cwd=cwd)
    seconds, rss, code, err, cpu = json.loads(proc.stdout)  # ru_maxrss is in KiB on Linux
    if code:
        print(f"  {' '.join(map(str, cmd))} failed ({code}): {err.strip()}", file=sys.stderr)
    return {"wall": seconds, "cpu": cpu, "rss": rss, "exit": code, "load": load}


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


_PHASES = r"""
import json, sys, time
t00 = time.process_time()
import ioc, ioc.apps.cli, ioc.pipeline, ioc.io, numpy, scipy.linalg, pyarrow.csv  # what a fit imports, first
out = {"imports (ioc's fit, NumPy, SciPy's linalg, pyarrow.csv)": time.process_time() - t00}
import ioc.statistics.blocks as blocks, ioc.statistics.noise as noise, ioc.methods.problem as problem
import ioc.pipeline as pipeline
from ioc.core.parallel import one_blas_thread
blocks.THREADED_SAMPLES = 1 << 62  # every thread's work on this one

def timed(mod, name, label):
    f = getattr(mod, name)
    def g(*a, **k):
        t = time.process_time()
        try:
            return f(*a, **k)
        finally:
            out[label] = out.get(label, 0.0) + time.process_time() - t
    setattr(mod, name, g)

for mod, name, label in ((noise, "differences", "noise estimate: divided differences"),
                         (noise, "model_bounds", "noise estimate: model bounds"),
                         (blocks, "dataset_hold", "hold detection"),
                         (problem, "compute_statistics", "statistics"),
                         (pipeline, "make_certificate", "certificate")):
    timed(mod, name, label)
t = time.process_time()
data = ioc.read_csv(sys.argv[1])
out["read (pyarrow imported)"] = time.process_time() - t
t = time.process_time()
with one_blas_thread():
    ioc.fit(data, "oneshot")
out["fit (with its certificate)"] = time.process_time() - t
out["statistics' rows (the statistics less the noise estimate and the hold)"] = out.pop("statistics") - sum(
    v for k, v in out.items() if k.startswith(("noise", "hold")))
out["total"] = time.process_time() - t00
print(json.dumps(out))
"""


def phases(csv_path, env) -> dict:
    """CPU seconds by phase of ``ioc.fit(read_csv(csv), "oneshot")`` in a fresh process, on one thread.

    The statistics' second thread is off and BLAS runs on one thread, so that every phase's work
    is counted once, where it is done: the imports, the read, the noise estimate (its divided
    differences and its model bounds), the hold detection, the statistics' rows, the certificate.
    """
    env = dict(env, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-c", _PHASES, str(csv_path)], env=env, capture_output=True, text=True,
                          check=True, cwd=ROOT)
    return json.loads(proc.stdout.strip().splitlines()[-1])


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
    p.add_argument("--keep", metavar="DIR", help="write the data files here instead of a temporary directory "
                   "(and read them again when they are there, of the same --rows)")
    p.add_argument("--only", choices=("all", "e2e"), default="all", help="e2e: only numpy.loadtxt and ioc fit on "
                   "the CSV (and --against's)")
    p.add_argument("--against", metavar="TREE", help="also run ioc fit from this checkout, paired with this one's")
    p.add_argument("--phases", action="store_true", help="print the fit's CPU by phase first (one process)")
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
        stamp = work / "rows.txt"
        if not (stamp.exists() and stamp.read_text().strip() == str(rows) and csv_path.exists()
                and pq_path.exists() and small_path.exists()):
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
            print(f"{ds.n_samples} rows (n={ds.n}, m={ds.m}; {len(ds)} trajectories): simulated in {t_sim:.1f} s, "
                  f"CSV written in {t_write:.1f} s, Parquet {pq_path.stat().st_size / 2**20:.0f} MB", flush=True)
            del ds
            stamp.write_text(f"{rows}\n")
        size_mb = csv_path.stat().st_size / 2**20
        print(f"CSV of {rows} rows, {size_mb:.0f} MB (load {load_average():.1f})", flush=True)
        ph = None
        if args.phases:
            ph = phases(csv_path, env)
            print("\n| phase (one process, every thread's work on one) | CPU (s) |\n|---|---:|")
            print("\n".join(f"| {k} | {v:.2f} |" for k, v in ph.items()), flush=True)

        def fit_cmd(path, *extra):
            return [sys.executable, "-m", "ioc", "fit", str(path), "--method", "oneshot", "--json",
                    str(work / "out.json"), "--quiet", *extra]

        against = None
        if args.against:
            compile_package(args.against)
            against = dict(env, PYTHONPATH=str(Path(args.against).resolve()) + os.pathsep
                           + os.environ.get("PYTHONPATH", ""))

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
        envs = {k: env for k in children}
        cwds = {k: ROOT for k in children}
        if args.only == "e2e":
            children = {k: v for k, v in children.items() if k.startswith(("numpy", "ioc fit --method oneshot (CSV)"))}
        if against is not None:
            key = f"ioc fit --method oneshot (CSV), {args.against}"
            children[key], envs[key], cwds[key] = fit_cmd(csv_path), against, Path(args.against).resolve()
        runs = {k: [] for k in children}
        best = {}

        def keep(key, seconds):
            if key not in best or seconds < best[key]:
                best[key] = seconds

        for rep in range(repeats):  # interleaved, the order reversed every other time: a slow spell hits all alike
            for key in (list(children) if rep % 2 == 0 else list(reversed(children))):
                runs[key].append(measure_child(children[key], envs[key], cwds[key]))
                r = runs[key][-1]
                print(f"  rep {rep} {key}: wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s, {r['rss']:.0f} MB, "
                      f"exit {r['exit']} (load {r['load']:.1f})", flush=True)
            if args.only == "e2e":
                continue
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
    if best:
        lines += ["", "| in this process | best seconds |", "|---|---:|"]
        lines += [f"| {k} | {v:.2f} |" for k, v in best.items()]
    loads = [r["load"] for rs in runs.values() for r in rs]
    lines += ["", f"machine load (1-minute average before each run): {min(loads):.1f}-{max(loads):.1f}"]
    cpu_e2e, cpu_pairs = _paired(e2e, base, "cpu")
    wall_e2e, wall_pairs = _paired(e2e, base, "wall")
    rss_e2e = max(r["rss"] for r in e2e)
    goals = {
        "end to end CPU <= 1.0 x loadtxt": cpu_e2e <= 1.0,
        "end to end wall <= 0.8 x loadtxt": wall_e2e <= 0.8,
        "end to end peak RSS <= 250 MB": rss_e2e <= GOAL_RSS_MB,
    }
    lines += [f"end to end (CSV): CPU {cpu_e2e:.2f} x loadtxt (runs {', '.join(f'{r:.2f}' for r in cpu_pairs)}), "
              f"wall {wall_e2e:.2f} x (runs {', '.join(f'{r:.2f}' for r in wall_pairs)}), peak RSS {rss_e2e:.0f} MB"]
    if against is not None:
        other = runs[f"ioc fit --method oneshot (CSV), {args.against}"]
        for key in ("cpu", "wall"):
            r, pairs = _paired(e2e, other, key)
            lines.append(f"this checkout / {args.against}: {key} {r:.3f} (runs {', '.join(f'{x:.2f}' for x in pairs)})")
        lines.append(f"{args.against}: CPU {_paired(other, base, 'cpu')[0]:.2f} x loadtxt, wall "
                     f"{_paired(other, base, 'wall')[0]:.2f} x, peak RSS {max(r['rss'] for r in other):.0f} MB")
    stream = runs.get("ioc fit --method oneshot --backend stream (CSV)")
    if stream:
        cpu_stream, _ = _paired(stream, e2e, "cpu")
        rss_small = max(r["rss"] for r in runs["ioc fit --method oneshot --backend stream (CSV, a fifth of the rows)"])
        rss_stream = max(r["rss"] for r in stream)
        goals["streamed CPU <= 1.2 x the in-memory fit"] = cpu_stream <= 1.2
        goals["streamed peak RSS constant in the rows (within 10 %)"] = rss_stream <= 1.1 * rss_small
        lines += [f"streamed (CSV): CPU {cpu_stream:.2f} x the in-memory fit; peak RSS {rss_stream:.0f} MB at {rows} "
                  f"rows against {rss_small:.0f} MB at a fifth of them", f"oneshot converged: {res.converged}"]
    lines.append("")
    lines += [f"- {'met' if ok else 'NOT met'}: {goal}" for goal, ok in goals.items()]
    text = "\n".join(lines)
    print(text)
    (out / "bench_io.md").write_text(text + "\n")
    (out / "bench_io.json").write_text(json.dumps(
        {"rows": rows, "repeats": repeats, "csv_mb": size_mb, "children": runs, "in_process_best_seconds": best,
         "goals": goals, "goal_rss_mb": GOAL_RSS_MB, "phases": ph}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
