"""Does a fit's verdict move with its internal seed? (issue 28: the same over 8 seeds for 98 % of noisy fits).

Each well-specified dataset (``comparisons/generators.py``: several generators, plants, designs and noise kinds at
``--level``) is fitted by each method with ``seed = 0 … --fit-seeds − 1``, the data fixed. The verdict of one fit is
what a user reads: refused (and the exception), or answered with ``success`` and ``converged``. A dataset's verdict is
stable when all its fits agree. The seed enters the statistics' re-noised draws (the certificate's errors-in-variables
allowance and gate, and the decision which directions the data determine against their noise) and the uncertainty's
resamples.

Usage::

    python comparisons/seed_verdicts.py [--fit-seeds 8] [--datasets 10] [--level 0.01] [--methods LIST] [--out DIR]

writes ``OUT/seed_verdicts.md`` and ``OUT/seed_verdicts.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import generators as gen  # noqa: E402

import ioc  # noqa: E402

METHODS = ("oneshot", "sdp", "utility-ls", "hippocampal", "trajectory")
MODEL_BASED = ("sdp", "trajectory", "mle")
KINDS = ("white", "ar1", "proportional", "student-t")
GENERATORS = ("ioc-sim", "pc-foh-sample", "scipy-zoh", "digital")


def datasets(count: int, level: float):
    """``count`` dataset specifications, rotating generator, plant, design and noise kind."""
    out = []
    for i in range(count):
        out.append(dict(generator=GENERATORS[i % len(GENERATORS)], plant=gen.PLANTS[(i // 2) % len(gen.PLANTS)],
                        design=gen.DESIGNS[(i // 3) % len(gen.DESIGNS)], kind=KINDS[(i // 4 + i) % len(KINDS)],
                        level=level, seed=i))
    return out


def verdict(ds, system, method: str, seed: int) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            r = ioc.fit(ds, method, system=system if method in MODEL_BASED else None, seed=seed)
        except ioc.IOCError as exc:
            return {"verdict": f"refused:{type(exc).__name__}"}
    return {"verdict": f"success={bool(r.success)},converged={bool(r.converged)}"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fit-seeds", type=int, default=8)
    ap.add_argument("--datasets", type=int, default=10)
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default="seed_verdicts_out")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    methods = [m for m in args.methods.split(",") if m]
    start = time.perf_counter()
    rows = []
    with open(out / "seed_verdicts.jsonl", "w") as fh:
        for spec in datasets(args.datasets, args.level):
            ds, system, _ = gen.well_specified(spec["generator"], spec["plant"], spec["design"], spec["kind"],
                                               spec["level"], spec["seed"])
            for method in methods:
                seen = [verdict(ds, system, method, s)["verdict"] for s in range(args.fit_seeds)]
                row = dict(spec, method=method, verdicts=seen, stable=len(set(seen)) == 1)
                rows.append(row)
                fh.write(json.dumps(row) + "\n")
                fh.flush()
                print(f"{spec['generator']:14s} {spec['plant']:9s} {spec['design']:12s} {spec['kind']:12s} "
                      f"{method:12s} {'stable' if row['stable'] else 'MOVES'} {sorted(set(seen))}", flush=True)
    lines = [f"# Verdicts over {args.fit_seeds} fit seeds", "",
             f"`python comparisons/seed_verdicts.py --fit-seeds {args.fit_seeds} --datasets {args.datasets} "
             f"--level {args.level}` — {time.perf_counter() - start:.0f} s.", "",
             "| method | datasets | verdict identical over the seeds | moved |", "|---|---|---|---|"]
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        moved = [f"{r['generator']}/{r['plant']}/{r['design']}/{r['kind']}" for r in mine if not r["stable"]]
        lines.append(f"| {method} | {len(mine)} | {sum(r['stable'] for r in mine)} | {', '.join(moved) or '–'} |")
    (out / "seed_verdicts.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
