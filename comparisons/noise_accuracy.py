"""How close the noise estimate is to the true level, per channel and noise kind (issue "Calibrated trust").

Every well-specified generator of ``comparisons/generators.py`` (``--generators``), on each plant's
own design, two seeds, noise at ``--level`` of each channel's RMS; the estimate
(:func:`ioc.statistics.noise.estimate_noise`, the model bounds included) against the standard
deviation of the noise actually added, per trajectory and channel (states, the expert's input,
the utility). Prints, per noise kind (and per kind × channel, kind × generator), the median ratio,
its 10 % and 90 % quantiles and the share within ±30 %; the rows "kind channel, differences" are
the divided-difference estimate alone, before the model bounds cap it (where the two differ, the
bound decided).

Usage::

    python comparisons/noise_accuracy.py [--generators ioc-sim,scipy-foh,digital] [--kinds ar1,white]
                                         [--level 0.01] [--seeds 2]
"""

import argparse
import sys
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

from ioc.statistics.noise import capped, differences, model_bounds  # noqa: E402


def ratios(generator, plant, kind, level, seed):
    """``{channel: [estimate / true]}`` of one dataset."""
    ds, _, _ = gen.well_specified(generator, plant, "own", kind, level, seed)
    clean, _, _ = gen.well_specified(generator, plant, "own", kind, 0.0, seed)
    parts = differences(ds)
    est = capped(parts, model_bounds(ds))  # what estimate_noise returns
    out = defaultdict(list)
    for i, (a, b) in enumerate(zip(ds, clean)):
        sx, su = np.std(a.X - b.X, axis=0), np.std(a.U - b.U, axis=0)
        out["x"] += list(est.x[i] / sx)
        out["u"] += list(est.u[i] / su)
        out["x, differences"] += list(parts[i][0] / sx)
        out["u, differences"] += list(parts[i][1] / su)
        if a.xi is not None:
            sxi = np.std(a.xi - b.xi)
            out["xi"].append(est.xi[i] / sxi)
            out["xi, differences"].append(parts[i][2] / sxi)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generators", default="ioc-sim,scipy-foh,digital")
    ap.add_argument("--kinds", default=",".join(gen.NOISE_KINDS))
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    table = defaultdict(list)
    for kind in args.kinds.split(","):
        for generator in args.generators.split(","):
            for plant in gen.PLANTS:
                for seed in range(args.seeds):
                    for channel, r in ratios(generator, plant, kind, args.level, seed).items():
                        keys = ((f"{kind} {channel}",) if channel.endswith("differences")
                                else (kind, f"{kind} {channel}", f"{kind} {generator}"))
                        for key in keys:
                            table[key] += r
    print("| data | channels | median | 10 % | 90 % | within ±30 % |\n|---|---|---|---|---|---|")
    for key, r in table.items():
        r = np.asarray(r)
        print(f"| {key} | {r.size} | {np.median(r):.2f} | {np.quantile(r, 0.1):.2f} | {np.quantile(r, 0.9):.2f} | "
              f"{np.mean(np.abs(r - 1) <= 0.3):.0%} |")


if __name__ == "__main__":
    main()
