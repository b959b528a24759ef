"""At 1 % noise: the error of a fit with ``offset=True`` / ``cross=True`` on an expert that needs it, beside the
same method's error on the same expert without the operating point or the cross term (issue 33).

Same plant, cost, trajectories, noise draw (seed) and method; only the operating point (or ``N``) differs.
The ratio of the medians over seeds is what the issue's "within 1.5x" asks about.

Usage: ``python comparisons/offset_cross_noise.py [--seeds N] [--noise SIGMA] [--methods LIST]``.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

import ioc
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import simulate_dataset

_N = np.array([[0.5], [-0.3], [0.4]])
PATTERNS = {
    "set-point": lambda sc: {"u_ref": np.array([0.5]), "x_ref": -np.linalg.solve(sc.system.A, sc.system.B @ [0.5])},
    "sensor-bias": lambda sc: {"x_ref": np.array([0.3, -0.2, 0.1])},
    "input-bias": lambda sc: {"u_ref": np.array([0.7])},
    "cross-term": lambda sc: {"N": _N},
}


def error(r, cost):
    return max(np.linalg.norm(r.S - cost.S) / np.linalg.norm(cost.S), np.linalg.norm(r.R - cost.R) / np.linalg.norm(
        cost.R))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--methods", default="oneshot,utility-ls,sdp")
    ap.add_argument("--scenario", default="f16-nondiagonal")
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario)
    methods = [m for m in args.methods.split(",") if m]
    print("| pattern | method | median error, plain expert | median error, with option | ratio |")
    print("|---|---|---|---|---|")
    for pattern, make in PATTERNS.items():
        extra = make(sc)
        option = {"cross": True} if "N" in extra else {"offset": True}
        for method in methods:
            if "cross" in option and not any(o.name == "cross" for o in ioc.get_method(method).options):
                continue
            system = sc.system if ioc.get_method(method).model_based else None
            base, mine = [], []
            for seed in range(args.seeds):
                plain = simulate_dataset(sc.system, sc.cost, sc.specs, noise=args.noise, seed=seed)
                data = simulate_dataset(sc.system, sc.cost, sc.specs, noise=args.noise, seed=seed, **extra)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        base.append(error(ioc.fit(plain, method, system), sc.cost))
                        mine.append(error(ioc.fit(data, method, system, **option), sc.cost))
                    except ioc.IOCError as exc:
                        print(f"  {pattern} {method} seed {seed}: {type(exc).__name__}: {exc}"[:160], file=sys.stderr)
            if base and mine:
                b, o = float(np.median(base)), float(np.median(mine))
                print(f"| {pattern} | {method} | {b:.3g} | {o:.3g} | {o / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
