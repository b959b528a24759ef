"""Run every benchmark (comparisons/bench_*.py) in turn: ``make bench``.

    python comparisons/bench.py [--quick] [--out results/bench]

Speed and memory goals are checked here, never in unit tests: each script measures the
quantities it compares side by side in one run and reports ratios.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    here = Path(__file__).parent
    scripts = sorted(here.glob("bench_*.py"))
    failed = []
    for script in scripts:
        print(f"\n=== {script.name}", flush=True)
        start = time.perf_counter()
        cmd = [sys.executable, str(script), "--out", args.out] + (["--quick"] if args.quick else [])
        code = subprocess.call(cmd)
        print(f"=== {script.name}: exit {code} in {time.perf_counter() - start:.1f} s", flush=True)
        if code:
            failed.append(script.name)
    if failed:
        print(f"failed: {', '.join(failed)}")
        return 1
    print(f"\nall {len(scripts)} benchmarks ran; results in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
