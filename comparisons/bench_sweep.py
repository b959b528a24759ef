"""Sweep engine benchmark: the quick 16-case noise sweep on 1, 2 and 4 workers, before and after batching.

    python comparisons/bench_sweep.py [--out results/bench] [--reps 2] [--workers 1 2 4] [--backends processes dask]
                                      [--baseline DIR] [--dispatch one-by-one auto] [--busy N] [--quick]

Cases: ``f16-nondiagonal``, noise 0 and 0.001, seeds 0 and 1, methods oneshot, sdp, hippocampal and
utility-ls (16 short cases, 0.1–1 s each once imported); ``--size long``: noise 0, 0.001 and 0.01,
seeds 0–3 (48 cases), long enough for workers to pay; ``--size short``: oneshot alone, noise 0 and
0.001, seeds 0–15 (32 cases of a few tens of milliseconds), too short for workers to pay. Each
configuration runs in a fresh subprocess, so that every one pays the imports a user's sweep pays:

- ``serial``: the reference;
- ``one-by-one``: every case sent to the workers on its own (``batch_size=1, pilot=False``, the
  previous behaviour, with the workers capped at the cores);
- ``baseline``: with ``--baseline DIR`` (a folder holding an older ``ioc`` package, e.g.
  ``git archive <commit> ioc | tar -x -C DIR``), that version's default dispatch;
- ``auto``: the default (``batch_size="auto", pilot=True``): the cases run here, and workers
  join from the same queue once the measured cases say they pay.

Reports wall-clock seconds (median over ``--reps``), the speed-up against serial (each run is
paired with a serial run next to it; the median of the paired ratios), and whether every
record's numbers equal the serial run's. The machine's cores and load average are printed with
the table: on 2 cores, 4 workers cannot beat 2, and other load makes every number noisier.
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
t0 = time.perf_counter()
from cases import noise_case
try:  # a baseline from before the layered layout first (the editable install would serve ioc.apps to it)
    from ioc.sweep import run_cases
except ImportError:
    from ioc.apps.sweep import run_cases
cfg = json.loads(sys.argv[2])
noises, seeds, methods = {"quick": ((0.0, 0.001), 2, ("oneshot", "sdp", "hippocampal", "utility-ls")),
                          "long": ((0.0, 0.001, 0.01), 4, ("oneshot", "sdp", "hippocampal", "utility-ls")),
                          "short": ((0.0, 0.001), 16, ("oneshot",))}[sys.argv[3]]
cases = [{"scenario": "f16-nondiagonal", "noise": nz, "seed": s, "method": m}
         for nz in noises for s in range(seeds) for m in methods]
import tempfile, pathlib
path = pathlib.Path(tempfile.mkdtemp()) / "results.json"
recs = run_cases(noise_case, cases, progress=False, results_path=path, **cfg)
sec = time.perf_counter() - t0
meta = json.loads(path.read_text()).get("meta", {})
keys = ("S_error", "R_error", "gain_error", "gain_error_true")
print(json.dumps({"seconds": sec, "numbers": {r["id"]: [r.get(k) for k in keys] for r in recs},
                  "status": [r["status"] for r in recs], "dispatch": meta.get("dispatch", "?")}))
"""


def run(cfg, pythonpath=None, size="quick"):
    # The package from PYTHONPATH only: the child runs in a temporary folder, not in the checkout.
    env = dict(os.environ, PYTHONPATH=str(pythonpath or HERE.parent))
    # The package's bytecode, as installed (bench_io.compile_package): else every worker compiles ioc again.
    compileall.compile_dir(Path(pythonpath or HERE.parent) / "ioc", quiet=1)
    # a baseline's own case functions (they import its modules)
    here = Path(pythonpath) / "comparisons" if pythonpath and (Path(pythonpath) / "comparisons").is_dir() else HERE
    out = subprocess.run([sys.executable, "-c", CHILD, str(here), json.dumps(cfg), size], capture_output=True,
                         text=True, env=env, cwd=tempfile.gettempdir())
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def same(a, b):
    if a.keys() != b.keys():
        return False
    return all(np.allclose(np.array(a[k], float), np.array(b[k], float), rtol=1e-12, atol=0, equal_nan=True)
               for k in a)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/bench")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--backends", nargs="+", default=["processes"], choices=("processes", "dask"))
    p.add_argument("--baseline", help="folder with an older ioc package to measure as 'baseline'")
    p.add_argument("--size", choices=("quick", "long", "short"), default="quick",
                   help="quick: the 16 cases; long: 48 (noise 0, 0.001, 0.01; seeds 0-3); short: 32 oneshot "
                        "cases (noise 0, 0.001; seeds 0-15)")
    p.add_argument("--dispatch", nargs="+", default=["one-by-one", "auto"], choices=("one-by-one", "auto"))
    p.add_argument("--quick", action="store_true", help="one repetition at 1 and 2 workers (make bench --quick)")
    p.add_argument("--busy", type=int, default=0, metavar="N",
                   help="keep N cores busy with spinning processes during every run (a busy machine, issue 32)")
    args = p.parse_args(argv)
    if args.quick:
        args.reps, args.workers = 1, [w for w in args.workers if w <= 2]
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        return _main(args)
    finally:
        for sp in spinners:
            sp.kill()
            sp.wait()


def _main(args):
    configs = [("serial", "serial", None, {"backend": "serial"}, None)]
    for backend in args.backends:
        for w in args.workers:
            if args.baseline:
                configs.append((backend, "baseline", w, {"backend": backend, "n_jobs": w}, args.baseline))
            if "one-by-one" in args.dispatch:
                configs.append((backend, "one-by-one", w, {"backend": backend, "n_jobs": w, "batch_size": 1,
                                                            "pilot": False}, None))
            if "auto" in args.dispatch:
                configs.append((backend, "auto", w, {"backend": backend, "n_jobs": w}, None))
    # Every configuration runs next to a serial run of its own, in alternating order: the speed-up is
    # the median over the repeats of these paired ratios (the machine's speed drifts between runs).
    times = {i: [] for i in range(len(configs))}
    paired = {i: [] for i in range(len(configs))}
    results = {}
    for rep in range(args.reps):
        order = list(range(1, len(configs))) if rep % 2 == 0 else list(reversed(range(1, len(configs))))
        for i in order:
            pair = (0, i) if (rep + i) % 2 == 0 else (i, 0)
            got = {}
            for j in pair:
                res = run(configs[j][3], configs[j][4], args.size)
                got[j] = res["seconds"]
                times[j].append(res["seconds"])
                results.setdefault(j, res)
                print(f"rep {rep} {configs[j][0]} {configs[j][1]} workers={configs[j][2]}: {res['seconds']:.2f} s "
                      f"({res['dispatch']}; load {os.getloadavg()[0]:.1f})", flush=True)
            paired[i].append(got[0] / got[i])
    ref = results[0]
    t_serial = float(np.median(times[0]))
    rows = []
    for i, (backend, mode, w, _, _) in enumerate(configs):
        t = float(np.median(times[i]))
        ratios = paired[i] or [1.0]
        rows.append({"backend": backend, "dispatch": mode, "workers": w, "seconds": t, "all_seconds": times[i],
                     "speedup_vs_serial": float(np.median(ratios)), "paired_speedups": paired[i],
                     "speedup_of_medians": t_serial / t,
                     "same_numbers_as_serial": same(results[i]["numbers"], ref["numbers"]),
                     "all_ok": all(s == "ok" for s in results[i]["status"]), "ran": results[i]["dispatch"]})
    count = {"quick": "quick 16", "long": "long 48", "short": "short 32"}[args.size]
    busy = f" {args.busy} core(s) kept busy by spinning processes during every run;" if args.busy else ""
    lines = [f"# Sweep engine: the {count}-case noise sweep", "",
             f"{os.cpu_count()} cores;{busy} load average {os.getloadavg()[0]:.1f} at the end (other sessions share "
             f"the machine); {args.reps} runs of each configuration, each in a fresh process (imports included) "
             "and each next to a serial run of its own. Speed-up: the median of these paired ratios "
             "(serial seconds / seconds); seconds: the median.", "",
             "| backend | dispatch | workers | seconds | speed-up vs serial (paired) | range | same numbers as serial |"
             " all ok | what ran (first run) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rng = (f"{min(r['paired_speedups']):.2f}–{max(r['paired_speedups']):.2f}" if r["paired_speedups"] else "-")
        lines.append(f"| {r['backend']} | {r['dispatch']} | {r['workers'] or '-'} | {r['seconds']:.2f} | "
                     f"{r['speedup_vs_serial']:.2f} | {rng} | {r['same_numbers_as_serial']} | {r['all_ok']} | "
                     f"{r['ran']} |")
    md = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = f"{args.size}_busy{args.busy}" if args.busy else args.size
    (out / f"bench_sweep_{tag}.json").write_text(json.dumps(rows, indent=2))
    (out / f"bench_sweep_{tag}.md").write_text(md)
    print("\n" + md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
