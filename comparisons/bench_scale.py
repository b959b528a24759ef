"""Long logs in bounded memory: the streamed backend at 10^6 .. 10^7 samples (issue 14 item 2).

    python comparisons/bench_scale.py [--quick] [--files 1,3,10] [--rows-per-file N] [--out results/bench]

A random stable plant with n = 6, m = 2 (``bench_convex._random_plant``, seed 6) and its LQR
expert, probed by eight sinusoids, with the utility measured everywhere. Each data file is one
trajectory of ``--rows-per-file`` samples (default 10^6; different start and probe phases), written
as Parquet (row groups of 2^17 rows). For 1, 3 and 10 files (10^6, 3·10^6, 10^7 samples) it runs,
side by side in one run, as subprocesses with their peak RSS (``ru_maxrss`` through a launcher):

* ``ioc fit DIR --method oneshot --backend stream --json out.json`` and the same with
  ``--method hippocampal`` (the hippocampal method works from the statistics too);
* for the smallest size only, the in-memory backend (``--backend memory``) for comparison (not with
  ``--no-memory``: ``--files 10 --no-memory`` measures 10^7 samples streamed alone).

Goals: both methods answer at every size (exit 0), peak RSS at most 1 GB at 10^7 samples for oneshot
and hippocampal, and time linear in the samples: the slope (seconds per 10^6 samples) and intercept
of a least-squares line through the streamed runs that answered (a refusal is reported, never
fitted), with the largest relative deviation from it. Writes ``bench_scale.md`` and
``bench_scale.json`` into ``--out``. ``--quick``: 10^5 rows per file, 1 and 3 files.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "comparisons"))

from bench_convex import _random_plant  # noqa: E402
from bench_io import compile_package, measure_child  # noqa: E402

from ioc.data.simulate import SinusoidProbe, TrajectorySpec, simulate_dataset  # noqa: E402

GOAL_RSS_MB = 1024.0
N, M, DT = 6, 2, 0.01


def write_files(folder: Path, files: int, rows: int, seed: int = 6) -> None:
    """``files`` Parquet files of one ``rows``-sample trajectory each (simulated one at a time)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    system, cost = _random_plant(np.random.default_rng(seed), N, M)
    probe_freqs = np.geomspace(0.3, 12.0, 8)
    for f in range(files):
        rng = np.random.default_rng([seed, f])
        spec = TrajectorySpec(tuple(rng.standard_normal(N)), (rows - 1) * DT, DT,
                              SinusoidProbe(probe_freqs, 0.5, seed=f), name=f"run{f:02d}")
        tr = simulate_dataset(system, cost, (spec,), "all", seed=f).trajectories[0]
        cols = {"trajectory": pa.array([tr.name] * tr.k), "t": tr.t}
        cols.update({f"x{i + 1}": tr.X[:, i] for i in range(N)})
        cols.update({f"u{i + 1}": tr.U[:, i] for i in range(M)})
        cols.update({f"v{i + 1}": tr.V[:, i] for i in range(M)})
        cols["xi"] = tr.xi
        pq.write_table(pa.table(cols), folder / f"run{f:02d}.parquet", row_group_size=1 << 17)
        del tr, cols


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="10^5 rows per file, 1 and 3 files")
    p.add_argument("--files", default="1,3,10", help="file counts (default 1,3,10)")
    p.add_argument("--rows-per-file", type=int, default=1_000_000)
    p.add_argument("--out", default="results/bench")
    p.add_argument("--keep", metavar="DIR", help="write the data files here instead of a temporary directory")
    p.add_argument("--no-memory", action="store_true", help="skip the in-memory backend (the smallest size's)")
    args = p.parse_args(argv)
    counts = [1, 3] if args.quick else [int(c) for c in args.files.split(",")]
    rows = 100_000 if args.quick else args.rows_per_file
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    compile_package()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        t0 = time.perf_counter()
        folders = {}
        for c in counts:
            folders[c] = base / f"files{c}"
            folders[c].mkdir(parents=True, exist_ok=True)
            if not any(folders[c].glob("*.parquet")):
                write_files(folders[c], c, rows)
        print(f"data written in {time.perf_counter() - t0:.0f} s ({rows} rows per file; n={N}, m={M})", flush=True)
        for c in counts:
            for method in ("oneshot", "hippocampal"):
                backends = ("stream", "memory") if c == counts[0] and not args.no_memory else ("stream",)
                for backend in backends:
                    cmd = [sys.executable, "-m", "ioc", "fit", str(folders[c]), "--method", method, "--backend",
                           backend, "--json", str(base / "out.json"), "--quiet"]
                    got = measure_child(cmd, env)
                    sec, rss, code = got["wall"], got["rss"], got["exit"]
                    converged = None
                    if code == 0:
                        converged = json.loads((base / "out.json").read_text()).get("converged")
                    results.append({"samples": c * rows, "method": method, "backend": backend, "seconds": sec,
                                    "cpu_seconds": got["cpu"], "peak_rss_mb": rss, "exit": code,
                                    "converged": converged})
                    print(f"  {c * rows:>9} samples {method:12s} {backend:7s} {sec:7.2f} s (CPU {got['cpu']:.2f} s) "
                          f"{rss:7.0f} MB exit {code}", flush=True)
    lines = [f"# bench_scale: n = {N}, m = {M}, {rows} samples per Parquet file, {os.cpu_count()} cores", "",
             "| samples | method | backend | seconds | CPU seconds | peak RSS (MB) | exit | converged |",
             "|---:|---|---|---:|---:|---:|---:|---|"]
    for r in results:
        lines.append(f"| {r['samples']} | {r['method']} | {r['backend']} | {r['seconds']:.2f} | "
                     f"{r['cpu_seconds']:.2f} | {r['peak_rss_mb']:.0f} | {r['exit']} | {r['converged']} |")
    lines.append("")
    fits = {}
    for method in ("oneshot", "hippocampal"):
        # the line goes through the runs that answered only: a refusal stops early, and says nothing of the time
        streamed = [r for r in results if r["method"] == method and r["backend"] == "stream"]
        failed = [r["samples"] for r in streamed if r["exit"] != 0]
        if failed:
            lines.append(f"{method} (stream) did not answer at {', '.join(map(str, failed))} samples (exit "
                         f"{', '.join(str(r['exit']) for r in streamed if r['exit'] != 0)}): left out of the line")
        pts = [(r["samples"], r["seconds"]) for r in streamed if r["exit"] == 0]
        if len(pts) >= 2:
            x, y = np.array(pts, float).T
            slope, icpt = np.polyfit(x / 1e6, y, 1)
            dev = float(np.max(np.abs(y - (slope * x / 1e6 + icpt)) / y))
            fits[method] = {"seconds_per_1e6": float(slope), "intercept_s": float(icpt), "max_rel_deviation": dev}
            lines.append(f"{method} (stream): {slope:.2f} s per 10^6 samples + {icpt:.2f} s; largest deviation from "
                         f"the line {dev:.0%}")
        big = max((r for r in streamed if r["exit"] == 0), key=lambda r: r["samples"], default=None)
        if big is not None:
            lines.append(f"{method} (stream) at {big['samples']} samples: peak RSS {big['peak_rss_mb']:.0f} MB "
                         f"(goal <= {GOAL_RSS_MB:.0f} at 10^7)")
    answered = {(r["method"], r["samples"]) for r in results if r["exit"] == 0}
    every = all((m, r["samples"]) in answered for r in results for m in ("oneshot", "hippocampal"))
    lines.append(f"every method answered at every size: {every}")
    text = "\n".join(lines)
    print(text)
    (out / "bench_scale.md").write_text(text + "\n")
    (out / "bench_scale.json").write_text(json.dumps({"rows_per_file": rows, "cores": os.cpu_count(),
                                                      "results": results, "linear_fits": fits,
                                                      "every_method_answered": every,
                                                      "goal_rss_mb": GOAL_RSS_MB}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
