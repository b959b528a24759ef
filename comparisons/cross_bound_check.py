"""Monte Carlo check of the Cramér–Rao bound of the cross-term model (issue 33): mle's spread against ``ioc.crlb``.

One design (the F-16's two trajectories with their probe phases of ``--design-seed``, the cross-term expert of
``comparisons/offset_cross_noise.py``), ``--draws`` independent draws of 1 % white noise on it, and ``mle`` fitted
with ``cross=True`` on each (model-based; ``--model-free``: A and B estimated). The RMS error of each block
(``S``, ``R``, ``N``; Frobenius) over the draws is divided by the bound's (the Frobenius norm of its standard
deviations at the true cost): about 1 if the bound is what an efficient estimator reaches (the ratio's own
sampling error is about ``1/sqrt(2 draws)``). The same for the plain expert, plain ``mle`` and the plain
model's bound, and the ratio of the two bounds (what the larger model costs any unbiased estimator).

Usage: ``python comparisons/cross_bound_check.py [--draws 12] [--noise 0.01] [--digital DT] [--model-free]``.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

import ioc
from ioc.data.dataset import Dataset
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import TrajectorySpec, add_noise, simulate_dataset, zero_order_hold

_N = np.array([[0.5], [-0.3], [0.4]])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=12)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--design-seed", type=int, default=0)
    ap.add_argument("--digital", type=float, default=None, help="sample the plant with a ZOH of this period")
    ap.add_argument("--model-free", action="store_true", help="A and B estimated (the bound with them unknown)")
    args = ap.parse_args(argv)
    sc = get_scenario("f16-nondiagonal")
    plant, specs = sc.system, sc.specs
    if args.digital:
        plant = zero_order_hold(sc.system, args.digital)
        specs = tuple(TrajectorySpec(s.x0, s.duration, args.digital, s.probe, s.name) for s in sc.specs)
    system = None if args.model_free else plant
    print("| expert, model | block | bound (rel.) | mle RMS error (rel.) | RMS / bound | fits |")
    print("|---|---|---|---|---|---|")
    bounds = {}
    for label, N in (("plain, plain", None), ("cross-term, cross=True", _N)):
        clean = simulate_dataset(plant, sc.cost, specs, seed=args.design_seed, N=N)
        truth = {"S": sc.cost.S, "R": sc.cost.R, "N": N}
        cross = N is not None
        bound = ioc.crlb(clean, system, truth, noise=args.noise, cross=cross)
        bounds[label] = bound
        errs = {"S": [], "R": [], "N": []}
        for draw in range(args.draws):
            rng = np.random.default_rng(10_000 + draw)
            # model-free: the data carry no system either (mle would use theirs)
            data = Dataset(tuple(add_noise(tr, args.noise, rng) for tr in clean.trajectories), system,
                           dict(clean.meta), clean.dt)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    r = ioc.fit(data, "mle", system, certify=False, **({"cross": True} if cross else {}))
                except ioc.IOCError as exc:
                    print(f"  {label} draw {draw}: {type(exc).__name__}: {exc}"[:160], file=sys.stderr)
                    continue
            errs["S"].append(np.linalg.norm(r.S - sc.cost.S) ** 2)
            errs["R"].append(np.linalg.norm(r.R - sc.cost.R) ** 2)
            if cross:
                errs["N"].append(np.linalg.norm(r.N - N) ** 2)
        for block, ref in (("S", sc.cost.S), ("R", sc.cost.R), ("N", N)):
            if ref is None or not errs[block]:
                continue
            b = float(np.linalg.norm(bound[f"{block}_std"]))
            e = float(np.sqrt(np.mean(errs[block])))
            scale = float(np.linalg.norm(ref))
            print(f"| {label} | {block} | {b / scale:.3g} | {e / scale:.3g} | {e / b:.2f} | {len(errs[block])} |")
    plain, crossed = bounds["plain, plain"], bounds["cross-term, cross=True"]
    for block in ("S", "R"):
        ratio = np.linalg.norm(crossed[f"{block}_std"]) / np.linalg.norm(plain[f"{block}_std"])
        print(f"bound ratio {block}: {ratio:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
