"""How close the noise estimate is to the true level, per channel and noise kind (issue "Calibrated trust").

Noise-free data of ``comparisons/generators.py`` (``--generators``; by default ioc's simulator in
continuous time, a zero-order-held digital controller recorded in continuous time and the digital
``dlqr`` expert in discrete time), on the three plants and the designs ``--designs`` (the plant's
own, three short trajectories, two long ones), ``--seeds`` seeds each; noise of each kind added here
at ``--level`` of each channel's RMS, on the states, the inputs and the utility:

- ``white``: Gaussian;
- ``ar1-0.5``, ``ar1-0.9``: coloured, AR(1) per sample at φ = 0.5 and 0.9 (stationary variance at the level);
- ``proportional``: each sample's noise proportional to the sample;
- ``t3``: Student t with 3 degrees of freedom, scaled to the level's variance;
- ``per-channel``: white, each channel at the level times a factor from 1/√10 to √10 (levels 10x apart);
- ``ar1-mixed``: AR(1), each channel's φ its own, from 0.3 to 0.95 (sensors of different noise processes; not
  in the default kinds).

The estimate (:func:`ioc.statistics.noise.estimate_noise`, the model bounds included) is compared
with the standard deviation of the noise actually added, per trajectory and channel (states, the
expert's input, the utility). Prints, per kind (and per kind × channel, × generator, × design), the
median ratio estimate / true, its 10 % and 90 % quantiles and the share within ±30 %; the rows
"kind channel, differences" are the divided-difference estimate alone, before the model bounds cap
it. ``--json FILE`` writes every ratio; ``--cache DIR`` keeps the noise-free data between runs.

These designs are below ``noise.MAX_SAMPLES``, where the estimate reads every sample. ``--subset ROWS``
checks instead the fixed subset a longer record is estimated on (:func:`ioc.statistics.noise.noise_segments`):
on the F-16 data of ``comparisons/bench_io.py`` (``ROWS`` samples, its long probed trajectory's channels), each
kind at ``--level``, ``--seeds`` draws, the estimate from the subset against the estimate from all samples
(``MAX_SAMPLES`` raised past the record) and both against the noise added: the median and largest departure
of subset / all per kind, each one's standard error over the draws (of estimate / true), and their CPU.

Usage::

    python comparisons/noise_accuracy.py [--generators ioc-sim,scipy-zoh,digital] [--kinds ar1-0.9,white]
                                         [--designs own,three-short,long] [--level 0.01] [--seeds 2]
    python comparisons/noise_accuracy.py --subset 1000000 [--kinds white,t3] [--seeds 4]
"""

import argparse
import json
import pickle
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

import ioc.statistics.noise as noise_module  # noqa: E402
from ioc.statistics.noise import capped, differences, model_bounds  # noqa: E402

KINDS = ("white", "ar1-0.5", "ar1-0.9", "proportional", "t3", "per-channel")
#: The per-channel kind's factors span this ratio (geometric mean 1).
SPREAD = 10.0


#: The ``ar1-mixed`` kind's coefficients per channel span this range (a permutation over the channels).
MIXED_PHI = (0.3, 0.95)


def unit_noise(kind, shape, rng, phi=None):
    """Zero-mean, unit-variance noise of the kind, per column (``phi`` per column for ``ar1-mixed``)."""
    if kind == "ar1-mixed":
        return np.column_stack([gen.ar1_noise(shape[:1], p, rng) for p in phi])
    if kind.startswith("ar1"):
        return gen.ar1_noise(shape, float(kind.split("-")[1]), rng)
    if kind == "t3":
        return rng.standard_t(3, shape) / np.sqrt(3.0)
    return rng.standard_normal(shape)


def noisy(trajs, kind, level, rng):
    """``[(t, X, U, V, xi)]`` with noise of the kind added, and the noise itself ``[(EX, EU, Exi)]``."""
    n, m = trajs[0][1].shape[1], trajs[0][2].shape[1]
    fac = np.ones(n + m + 1)
    if kind == "per-channel":
        fac = rng.permutation(np.geomspace(SPREAD ** -0.5, SPREAD ** 0.5, n + m + 1))
    phi = rng.permutation(np.linspace(*MIXED_PHI, n + m + 1)) if kind == "ar1-mixed" else np.zeros(n + m + 1)
    out, noise = [], []
    for t, X, U, V, xi in trajs:
        parts = []
        for Y, f, p in ((X, fac[:n], phi[:n]), (U, fac[n:n + m], phi[n:n + m]),
                        (None if xi is None else xi[:, None], fac[n + m:], phi[n + m:])):
            if Y is None:
                parts.append(None)
                continue
            e = unit_noise(kind, Y.shape, rng, p)
            E = level * f * (Y * e if kind == "proportional" else np.sqrt(np.mean(Y ** 2, axis=0)) * e)
            parts.append(E)
        EX, EU, Exi = parts
        out.append((t, X + EX, U + EU, V, None if xi is None else xi + Exi[:, 0]))
        noise.append((EX, EU, None if Exi is None else Exi[:, 0]))
    return out, noise


def clean(generator, plant_name, design, seed, cache):
    """Noise-free trajectories and the sampling period (None: continuous time), cached under ``cache``."""
    path = None if cache is None else Path(cache) / f"{generator}-{plant_name}-{design}-{seed}.pkl"
    if path is not None and path.exists():
        return pickle.loads(path.read_bytes())
    p = gen.plant(plant_name, seed)
    out = gen.clean_data(generator, p, design, seed)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps(out))
    return out


def ratios(trajs, dt, kind, level, rng):
    """``{channel: [estimate / true]}`` of one dataset, and the seconds the estimate took."""
    data, noise = noisy(trajs, kind, level, rng)
    ds = gen.to_dataset(data, dt)
    t0 = time.perf_counter()
    parts = differences(ds)
    est = capped(parts, model_bounds(ds))  # what estimate_noise returns
    seconds = time.perf_counter() - t0
    out = defaultdict(list)
    for i, (EX, EU, Exi) in enumerate(noise):
        sx, su = np.std(EX, axis=0), np.std(EU, axis=0)
        out["x"] += list(est.x[i] / sx)
        out["u"] += list(est.u[i] / su)
        out["x, differences"] += list(parts[i][0] / sx)
        out["u, differences"] += list(parts[i][1] / su)
        if Exi is not None:
            sxi = np.std(Exi)
            out["xi"].append(est.xi[i] / sxi)
            out["xi, differences"].append(parts[i][2] / sxi)
    return out, seconds


def row(key, r):
    r = np.asarray(r)
    return (f"| {key} | {r.size} | {np.median(r):.2f} | {np.quantile(r, 0.1):.2f} | {np.quantile(r, 0.9):.2f} | "
            f"{np.mean(np.abs(r - 1) <= 0.3):.0%} |")


def subset_check(rows, kinds, level, seeds):
    """The estimate from the subset of a ``rows``-sample record against the estimate from all its samples.

    Returns ``{kind: {"subset/all": [...], "subset/true": [[...] per draw], "all/true": ..., "seconds": ...}}``
    over the long trajectory's channels (states, input, utility) and ``seeds`` draws.
    """
    from bench_io import dataset

    ds, _ = dataset(rows)
    trajs = [(tr.t, tr.X, tr.U, tr.V, tr.xi) for tr in ds]
    long = int(np.argmax([tr.k for tr in ds]))
    out = {}
    saved = noise_module.MAX_SAMPLES
    for kind in kinds:
        got = out.setdefault(kind, defaultdict(list))
        for seed in range(seeds):
            data, added = noisy(trajs, kind, level, gen.rng_for("noise-subset", kind, rows, level, seed))
            EX, EU, Exi = added[long]
            true = np.r_[np.std(EX, axis=0), np.std(EU, axis=0), np.std(Exi)]
            noisy_ds = gen.to_dataset(data)
            est = {}
            for name, limit in (("subset", saved), ("all", rows + 1)):
                noise_module.MAX_SAMPLES = limit
                try:
                    t0 = time.process_time()
                    p = differences(noisy_ds)[long]
                    got[f"{name} seconds"].append(time.process_time() - t0)
                finally:
                    noise_module.MAX_SAMPLES = saved
                est[name] = np.r_[p[0], p[1], p[2]]
                got[f"{name}/true"].append(list(est[name] / true))
            got["subset/all"] += list(est["subset"] / est["all"])
    return out


def _subset_report(rows, results, level):
    print(f"Noise estimate of a {rows}-sample record (F-16 of bench_io.py, noise at {level:g} of each channel's "
          f"RMS): the subset of noise_segments ({noise_module.SEGMENTS} segments of "
          f"{noise_module.MAX_SAMPLES // 10} samples) against all samples\n")
    print("| kind | channels | subset / all: median | largest departure | standard error of subset / true "
          "| of all / true | CPU subset (s) | CPU all (s) |\n|---|---|---|---|---|---|---|---|")
    for kind, r in results.items():
        ratio = np.asarray(r["subset/all"])

        def se(key, r=r):  # over the draws, per channel, pooled
            a = np.asarray(r[key])
            return float(np.sqrt(np.mean(np.var(a, axis=0, ddof=1)))) if a.shape[0] > 1 else float("nan")

        print(f"| {kind} | {ratio.size} | {np.median(ratio):.4f} | {np.max(np.abs(ratio - 1)):.2%} | "
              f"{se('subset/true'):.2%} | {se('all/true'):.2%} | {np.median(r['subset seconds']):.2f} | "
              f"{np.median(r['all seconds']):.2f} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--generators", default="ioc-sim,scipy-zoh,digital")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--designs", default="own,three-short,long")
    ap.add_argument("--plants", default=",".join(gen.PLANTS))
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--cache", default=None, help="directory keeping the noise-free data between runs")
    ap.add_argument("--json", default=None, help="write every ratio here")
    ap.add_argument("--subset", type=int, metavar="ROWS", default=None,
                    help="check the subset a record of ROWS samples is estimated on against all its samples")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    if args.subset:
        results = subset_check(args.subset, args.kinds.split(","), args.level, args.seeds)
        _subset_report(args.subset, results, args.level)
        if args.json:
            Path(args.json).write_text(json.dumps(results))
        return
    table = defaultdict(list)
    seconds = defaultdict(float)
    records = []
    for generator in args.generators.split(","):
        for plant_name in args.plants.split(","):
            for design in args.designs.split(","):
                for seed in range(args.seeds):
                    trajs, dt = clean(generator, plant_name, design, seed, args.cache)
                    for kind in args.kinds.split(","):
                        rng = gen.rng_for("noise-accuracy", generator, plant_name, design, kind, args.level, seed)
                        out, s = ratios(trajs, dt, kind, args.level, rng)
                        seconds[kind] += s
                        records.append({"generator": generator, "plant": plant_name, "design": design,
                                        "seed": seed, "kind": kind, "ratios": {c: list(map(float, r))
                                                                               for c, r in out.items()}})
                        for channel, r in out.items():
                            if channel.endswith("differences"):
                                table[(kind, f"{kind} {channel}")] += r
                                continue
                            for key in (kind, f"{kind} {channel}", f"{kind} {generator}", f"{kind} {design}"):
                                table[(kind, key)] += r
    print("| data | channels | median | 10 % | 90 % | within ±30 % |\n|---|---|---|---|---|---|")
    for kind in args.kinds.split(","):
        for (k, key), r in table.items():
            if k == kind:
                print(row(key, r))
    print("\n| kind | estimate's seconds |\n|---|---|")
    for kind, s in seconds.items():
        print(f"| {kind} | {s:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(records))


if __name__ == "__main__":
    main()
