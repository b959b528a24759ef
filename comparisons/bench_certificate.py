"""What the certificate (with its precision) costs beside the bare fit, per method (issue 32).

    python comparisons/bench_certificate.py [--quick] [--methods LIST] [--sizes 3,6,12]
        [--noise none,white,proportional] [--out results/bench]

For every method, ``ioc.fit(data, method, system, certify=False)`` (the bare fit) and
``ioc.fit(data, method, system)`` (the fit, its certificate and the precision the certificate
states) are run in turn, alternating their order from round to round, in one process and on one
BLAS thread (as ``ioc.fit`` runs itself), and timed in CPU (``time.process_time``). The figure is
the paired ratio ``(certified - bare) / bare`` of each round, reported as the median and range
over the rounds: what the certificate adds, in units of the fit it certifies. Goal (issue 32): at
most 0.5 for every method.

Data: ``f16-nondiagonal`` (n = 3, m = 1: an expert and a probed trajectory of 10 s, utility on
every sample); with ``--sizes`` also ``bench_trajectory.random_problem`` at n = 6 (m = 2) and
n = 12 (m = 3, seed 12) for the model-based methods. The model-based methods (sdp, trajectory,
mle) get the true system; the others fit without one. ``--noise``: the F-16's data noise-free
(``none``, the default) or at 1 % (``white``: the scenario's own noise; ``proportional``: each
sample's noise proportional to the sample, ``generators.add_noise``, where the certificate's
fresh noise follows the signal and draws its further antithetic pairs).

Writes ``bench_certificate.md`` and ``bench_certificate.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ioc  # noqa: E402

METHODS = ("oneshot", "utility-ls", "sdp", "trajectory", "hippocampal", "mle")
MODEL_BASED = ("sdp", "trajectory", "mle")
GOAL = 0.5


#: The noise level of ``--noise white`` and ``proportional`` (relative, per channel).
NOISE_LEVEL = 0.01


def case(n, noise="none"):
    """``(label, system, dataset)`` of size ``n``: the F-16 at n = 3 (with ``noise``, see the module notes), else
    a random plant of bench_trajectory (noise-free)."""
    if n == 3:
        sc = ioc.get_scenario("f16-nondiagonal")
        if noise == "none":
            return "n=3 m=1 (F-16)", sc.system, sc.dataset()
        from generators import well_specified

        ds, system, _ = well_specified("ioc-sim", "f16", "own", noise, NOISE_LEVEL, 0)
        return f"n=3 m=1 (F-16, {noise} 1 %)", system, ds
    if noise != "none":
        raise ValueError("the random plants are benchmarked noise-free (--noise none)")
    from bench_trajectory import random_problem

    m, seed = {6: (2, 6), 12: (3, 12)}[n]
    system, _, ds = random_problem(n, m, seed=seed)
    return f"n={n} m={m} (random, seed {seed})", system, ds


def measure(method, system, ds, rounds):
    """Paired, alternating CPU seconds of the bare and the certified fit, and the certified result."""
    from ioc.core.parallel import one_blas_thread

    given = system if method in MODEL_BASED else None

    def run(certify):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ioc.fit(ds, method, given, certify=certify)

    cpu = {False: [], True: []}
    with one_blas_thread():
        result = run(True)  # warm-up: imports, CasADi plugins, scipy.stats
        run(False)
        for i in range(rounds):
            for certify in ((False, True) if i % 2 == 0 else (True, False)):
                t0 = time.process_time()
                run(certify)
                cpu[certify].append(time.process_time() - t0)
    bare, full = np.array(cpu[False]), np.array(cpu[True])
    extra = (full - bare) / bare
    return {"bare_seconds": float(np.median(bare)), "certified_seconds": float(np.median(full)),
            "ratio": {"median": float(np.median(extra)), "min": float(extra.min()), "max": float(extra.max())},
            "rounds": rounds, "passed": bool(result.certificate is not None and result.certificate.passed)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="results/bench")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--sizes", default="3", help="state dimensions: 3 (F-16), 6 and 12 (random plants)")
    p.add_argument("--noise", default="none", help="the F-16's noise: none, white, proportional (comma-separated)")
    p.add_argument("--rounds", type=int, default=None)
    args = p.parse_args(argv)
    from common import markdown_table, out_dir, write_json

    methods = [m for m in args.methods.split(",") if m]
    rows = []
    cases = [(int(v), k) for v in args.sizes.split(",") for k in args.noise.split(",") if k and (k == "none"
                                                                                               or int(v) == 3)]
    for n, noise in cases:
        label, system, ds = case(n, noise)
        for method in methods:
            if n != 3 and method not in MODEL_BASED:
                continue  # the random plants' data are for the model-based fits
            rounds = args.rounds or (1 if method == "mle" else 3) if args.quick else args.rounds or (
                3 if method == "mle" else 7)
            row = {"case": label, "n": n, "noise": noise, "method": method, **measure(method, system, ds, rounds)}
            rows.append(row)
            r = row["ratio"]
            print(f"{label} {method:12s} bare {row['bare_seconds']:.3f} s, certified {row['certified_seconds']:.3f} s: "
                  f"certificate / bare {r['median']:.2f} ({r['min']:.2f}-{r['max']:.2f})", flush=True)
    md = ["# What the certificate costs beside the bare fit", "", __doc__.split("\n\n")[1], "",
          markdown_table(["case", "method", "rounds", "bare fit s", "certified s",
                          f"(certified - bare) / bare (goal <= {GOAL})", "met", "certificate passed"],
                         [[r["case"], r["method"], r["rounds"], f"{r['bare_seconds']:.3f}",
                           f"{r['certified_seconds']:.3f}",
                           f"{r['ratio']['median']:.2f} ({r['ratio']['min']:.2f}-{r['ratio']['max']:.2f})",
                           "yes" if r["ratio"]["median"] <= GOAL else "no", r["passed"]] for r in rows]), ""]
    out = out_dir(args.out)
    (out / "bench_certificate.md").write_text("\n".join(md))
    write_json({"rows": rows, "goal": GOAL, "quick": args.quick}, out / "bench_certificate.json")
    print("\n".join(md))


if __name__ == "__main__":
    main()
