"""At 1 % noise: the error of a fit with ``offset=True`` / ``cross=True`` on an expert that needs it, beside the
same method's error on the same expert without the operating point or the cross term (issue 33).

Same plant, cost, trajectories, noise draw (seed) and method; only the operating point (or ``N``) differs.
The ratio of the medians over seeds is what the issue's "within 1.5x" asks about.

Usage: ``python comparisons/offset_cross_noise.py [--seeds N] [--noise SIGMA] [--methods LIST] [--digital DT]
[--without-system] [--patterns LIST] [--on-plain] [--bound]``. The simulated data carry their system, which an
offset fit uses for the operating point (docs/design.md §3.7); ``--without-system`` strips it from the data of the
model-free methods. ``--on-plain`` fits with the option on the plain expert's own data (the option's model, no
pattern in the data): what the larger model alone costs, apart from the pattern.

``--bound`` adds the Cramér–Rao bound's ratio on the same data (the cross or offset model's bound on the pattern's
data, ``ioc.assess.crlb.crlb_covariance`` with ``cross=`` / ``offset=``, against the plain model's on the plain
data; known system for model-based methods and for mle on data that carry it, A and B unknown for the others). The
bound's error is the same median of ``max(‖δS‖/‖S‖, ‖δR‖/‖R‖)`` as the methods', over draws of ``δ`` from the
bound's Gaussian (200 per seed, pooled over the seeds): what an efficient unbiased estimate would score. Each
method's ratio is divided by the bound's: near 1, the method loses what the larger model must lose; well above 1,
it wastes information.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

import ioc
from ioc.data.scenarios import get_scenario
from ioc.data.simulate import TrajectorySpec, simulate_dataset, zero_order_hold

_N = np.array([[0.5], [-0.3], [0.4]])
PATTERNS = {
    "set-point": lambda sc: {"u_ref": np.array([0.5]), "x_ref": -np.linalg.solve(sc.system.A, sc.system.B @ [0.5])},
    "sensor-bias": lambda sc: {"x_ref": np.array([0.3, -0.2, 0.1])},
    "input-bias": lambda sc: {"u_ref": np.array([0.7])},
    "cross-term": lambda sc: {"N": _N},
}


def bound_errors(data, system, cost, draws=200, seed=0, **model):
    """The error metric of ``draws`` draws from the bound's Gaussian (an efficient unbiased estimate's errors)."""
    from ioc.assess.crlb import crlb_covariance
    from ioc.core.linalg import unvech

    C = crlb_covariance(data, system, cost, noise=data.meta.get("noise"), **model)
    n, m = np.shape(cost["S"])[0], np.shape(cost["R"])[0]
    ns, nr = n * (n + 1) // 2, m * (m + 1) // 2
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    d = np.random.default_rng(seed).standard_normal((draws, lam.size)) * np.sqrt(np.clip(lam, 0, None)) @ V.T
    dS = unvech(d[:, :ns], n)
    dR = unvech(d[:, ns:ns + nr], m)
    return np.maximum(np.linalg.norm(dS, axis=(1, 2)) / np.linalg.norm(cost["S"]),
                      np.linalg.norm(dR, axis=(1, 2)) / np.linalg.norm(cost["R"]))


def error(r, cost):
    return max(np.linalg.norm(r.S - cost.S) / np.linalg.norm(cost.S), np.linalg.norm(r.R - cost.R) / np.linalg.norm(
        cost.R))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--methods", default="oneshot,utility-ls,sdp")
    ap.add_argument("--scenario", default="f16-nondiagonal")
    ap.add_argument("--digital", type=float, default=None, help="sample the plant with a ZOH of this period")
    ap.add_argument("--without-system", action="store_true", help="the model-free methods' data carry no system")
    ap.add_argument("--patterns", default=",".join(PATTERNS))
    ap.add_argument("--on-plain", action="store_true", help="fit with the option on the plain expert's data")
    ap.add_argument("--bound", action="store_true", help="the Cramér–Rao bound's ratio beside each method's")
    args = ap.parse_args(argv)
    sc = get_scenario(args.scenario)
    plant, specs = sc.system, sc.specs
    if args.digital:
        plant = zero_order_hold(sc.system, args.digital)
        specs = tuple(TrajectorySpec(s.x0, s.duration, args.digital, s.probe, s.name) for s in sc.specs)

    def simulate(method, **kw):
        ds = simulate_dataset(plant, sc.cost, specs, noise=args.noise, **kw)
        if args.without_system and not ioc.get_method(method).model_based:
            ds = ioc.Dataset(ds.trajectories, None, dict(ds.meta), ds.dt)
        return ds

    methods = [m for m in args.methods.split(",") if m]
    if args.bound:
        print("| pattern | method | median error, plain expert | median error, with option | ratio | bound, plain | "
              "bound, with option | bound ratio | ratio / bound ratio |")
        print("|---|---|---|---|---|---|---|---|---|")
    else:
        print("| pattern | method | median error, plain expert | median error, with option | ratio |")
        print("|---|---|---|---|---|")
    for pattern, make in PATTERNS.items():
        if pattern not in args.patterns.split(","):
            continue
        extra = make(sc)
        if args.digital and "x_ref" in extra and "u_ref" in extra:  # a digital set-point: x* = A x* + B u*
            extra["x_ref"] = np.linalg.solve(np.eye(plant.n) - plant.A, plant.B @ extra["u_ref"])
        option = {"cross": True} if "N" in extra else {"offset": True}
        for method in methods:
            if "cross" in option and not any(o.name == "cross" for o in ioc.get_method(method).options):
                continue
            system = plant if ioc.get_method(method).model_based else None
            # mle is model-based on data that carry their system: its bound is the one with the system known
            known = system if method != "mle" or args.without_system else plant
            truth = {"S": sc.cost.S, "R": sc.cost.R}
            if not args.on_plain:
                truth.update({k: v for k, v in extra.items() if k == "N"})
                if "N" not in extra:
                    truth.update(x_ref=extra.get("x_ref", np.zeros(plant.n)),
                                 u_ref=extra.get("u_ref", np.zeros(plant.m)))
            base, mine, bound_plain, bound_mine = [], [], [], []
            for seed in range(args.seeds):
                plain = simulate(method, seed=seed)
                data = plain if args.on_plain else simulate(method, seed=seed, **extra)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        base.append(error(ioc.fit(plain, method, system), sc.cost))
                        mine.append(error(ioc.fit(data, method, system, **option), sc.cost))
                        if args.bound:
                            bound_mine.append(bound_errors(data, known, truth, seed=seed, **option))
                            bound_plain.append(bound_errors(plain, known, {"S": sc.cost.S, "R": sc.cost.R},
                                                            seed=seed))
                    except ioc.IOCError as exc:
                        print(f"  {pattern} {method} seed {seed}: {type(exc).__name__}: {exc}"[:160], file=sys.stderr)
            if base and mine:
                b, o = float(np.median(base)), float(np.median(mine))
                if args.bound and bound_mine:
                    bp, bo = float(np.median(np.concatenate(bound_plain))), float(np.median(np.concatenate(bound_mine)))
                    r = bo / bp
                    print(f"| {pattern} | {method} | {b:.3g} | {o:.3g} | {o / b:.2f} | {bp:.3g} | {bo:.3g} | {r:.2f} "
                          f"| {o / b / r:.2f} |")
                else:
                    print(f"| {pattern} | {method} | {b:.3g} | {o:.3g} | {o / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
