"""mle's cost: its CPU beside sdp's on the same data, and its growth with the samples (issue 29 items 3 and 4).

    python comparisons/bench_mle.py [--quick] [--out results/bench]

1. **Beside sdp.** On f16-nondiagonal, two-mass-mimo, two-mass-100hz (digital) and a random
   6-state, 2-input plant (``random_scenario(6, 2, seed=2)``), utility on every sample, 1 % noise:
   the CPU time of ``ioc.fit(data, "mle", system, certify=False)`` and of the same with ``"sdp"``,
   alternating which runs first, the median of the per-pair ratios (goal: at most 10).
2. **Growth.** The random plant with its trajectories 1, 4 and 16 times longer (6·10³ to 10⁵
   samples): mle's CPU time, its iterations and the exponent of CPU against samples (goal: 10⁵
   samples at n = 6 in under a minute).
3. **Per block.** The longest of those again with ``jacobian_budget`` a quarter of its Jacobian, so that
   it is fitted per block (docs/design.md §3.8): CPU, the blocks, and the answer's distance from the
   whole fit in its own standard deviations.

CPU time (``time.process_time``) is what is compared: the machine is shared, and wall time moves with
its load. OpenBLAS runs on one thread, as inside every fit.

Writes ``bench_mle.md`` and ``bench_mle.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import fit_slope, markdown_table, out_dir, write_json  # noqa: E402
from efficiency import scenario  # noqa: E402

import ioc  # noqa: E402

PLANTS = ("f16-nondiagonal", "two-mass-mimo", "two-mass-100hz", "random-n6")


def cpu(method, data, system, **options):
    """``(CPU seconds, result)`` of one fit without certificate."""
    start = time.process_time()
    r = ioc.fit(data, method, system, certify=False, **options)
    return time.process_time() - start, r


def beside_sdp(plants, reps):
    rows = []
    for plant in plants:
        sc = scenario(plant, "all")
        data = sc.dataset(seed=5, noise=0.01)
        cpu("sdp", data, sc.system), cpu("mle", data, sc.system)  # imports and caches out of the timing
        ratios, t_mle, t_sdp = [], [], []
        for rep in range(reps):
            order = ("mle", "sdp") if rep % 2 == 0 else ("sdp", "mle")
            t = {m: cpu(m, data, sc.system)[0] for m in order}
            ratios.append(t["mle"] / t["sdp"])
            t_mle.append(t["mle"])
            t_sdp.append(t["sdp"])
        rows.append({"plant": plant, "samples": int(sum(tr.X.shape[0] for tr in data)),
                     "n": int(sc.system.A.shape[0]), "mle_cpu": float(np.median(t_mle)),
                     "sdp_cpu": float(np.median(t_sdp)), "ratio": float(np.median(ratios))})
        print(f"{plant}: mle {rows[-1]['mle_cpu']:.3f} s, sdp {rows[-1]['sdp_cpu']:.3f} s, ratio "
              f"{rows[-1]['ratio']:.2f}", flush=True)
    return rows


def growth(factors):
    sc0 = scenario("random-n6", "all")
    rows = []
    for factor in factors:
        specs = tuple(dataclasses.replace(s, duration=s.duration * factor) for s in sc0.specs)
        sc = dataclasses.replace(sc0, specs=specs)
        data = sc.dataset(seed=5, noise=0.01)
        secs, r = cpu("mle", data, sc.system)
        err = float(np.linalg.norm(r.S - sc.cost.S) / np.linalg.norm(sc.cost.S))
        rows.append({"samples": int(sum(tr.X.shape[0] for tr in data)), "mle_cpu": secs,
                     "iterations": int(r.iterations), "converged": bool(r.converged), "S_error": err})
        print(f"{rows[-1]['samples']} samples: mle {secs:.1f} s CPU, {r.iterations} iterations", flush=True)
    # the longest per block: a quarter of its Jacobian's entries
    n, m, T = sc.system.A.shape[0], sc.system.B.shape[1], len(data)
    rows_ = sum(tr.X.shape[0] * (n + m + 1) for tr in data)  # states, inputs and the utility on every sample
    entries = rows_ * (n * (n + 1) // 2 + m * (m + 1) // 2 + n * T)
    secs_b, b = cpu("mle", data, sc.system, jacobian_budget=entries // 4)
    sd = np.concatenate([np.ravel(b.extras["fisher"]["S"]), np.ravel(b.extras["fisher"]["R"])])
    diff = np.concatenate([np.ravel(b.S - r.S), np.ravel(b.R - r.R)])
    blocked = {"samples": rows[-1]["samples"], "mle_cpu": secs_b, "whole_cpu": secs,
               "blocks": int(b.diagnostics.get("blocks", {}).get("count", 1)), "iterations": int(b.iterations),
               "max_diff_in_std": float(np.max(np.abs(diff) / sd))}
    print(f"per block: {blocked['blocks']} blocks, {secs_b:.1f} s CPU, at {blocked['max_diff_in_std']:.2g} std of "
          "the whole fit", flush=True)
    return rows, blocked


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer repetitions, growth to 2.4·10⁴ samples")
    p.add_argument("--out", default="results/bench")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore")
    out = out_dir(args.out)
    side = beside_sdp(PLANTS, 2 if args.quick else 4)
    grow, blocked = growth((1, 4) if args.quick else (1, 4, 16))
    slope = fit_slope([r["samples"] for r in grow], [r["mle_cpu"] for r in grow])
    md = ["# mle's cost", "", "CPU seconds per fit (`certify=False`), 1 % noise, utility on every sample; median of "
          "paired runs.", "", markdown_table(["plant", "n", "samples", "mle", "sdp", "mle / sdp"], [
              (r["plant"], r["n"], r["samples"], f"{r['mle_cpu']:.3f}", f"{r['sdp_cpu']:.3f}", f"{r['ratio']:.2f}")
              for r in side]), "", "Growth on the random plant (n = 6, m = 2):", "",
          markdown_table(["samples", "mle CPU (s)", "iterations", "S error"], [
              (r["samples"], f"{r['mle_cpu']:.1f}", r["iterations"], f"{r['S_error']:.2g}") for r in grow]),
          "", f"CPU grows as samples^{slope:.2f}.", "",
          f"Per block ({blocked['samples']} samples, `jacobian_budget` a quarter of its Jacobian): "
          f"{blocked['blocks']} blocks, {blocked['mle_cpu']:.1f} s CPU (whole: {blocked['whole_cpu']:.1f} s), "
          f"{blocked['iterations']} iterations, the answer within {blocked['max_diff_in_std']:.2g} standard "
          "deviations of the whole fit's."]
    (out / "bench_mle.md").write_text("\n".join(md) + "\n")
    write_json({"beside_sdp": side, "growth": grow, "slope": slope, "blocked": blocked}, out / "bench_mle.json")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
