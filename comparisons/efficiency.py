"""How much each method takes from the data: RMS error over seeds divided by the Cramér–Rao bound (issue 29).

For every cell — plant × noise level × utility regime — the bound of the design
(:func:`ioc.crlb` at the true cost and the noise level added) and, over ``--seeds`` noisy
draws, each method's RMS error of S and of R (Frobenius) divided by the bound's (the Frobenius
norm of its standard deviations): 1 is efficient, ``r`` means about ``r²`` times more data for the
same accuracy. Model-based methods (``sdp``, ``trajectory``, ``mle``) are rated against the
model-based bound, model-free ones (``oneshot``, ``utility-ls``, ``hippocampal``, ``mle-free``:
``mle`` with ``estimate_system=True``) against the bound with ``A`` and ``B`` unknown. The 95 %
bands are percentile bootstraps over the seeds. For ``mle`` and ``mle-free`` the share of
entries of S and R inside their 95 % Fisher intervals (coverage; goal 0.93–0.97) is reported, and
for every method its refusals and failures and its median time per fit (certificate off, so that
the fit alone is timed) beside sdp's.

Plants: ``f16-nondiagonal``, ``two-mass-mimo``, ``two-mass-100hz`` (a digital controller) and a
random n = 6, m = 2 plant; regimes ``all`` (utility on every sample) and ``expert`` (the paper's:
utility on the pure expert trajectory only); noise 0.1 % and 1 % of each channel's RMS, drawn
independently for each level (the seeds differ). Seeded: the same arguments give the same table.

Usage::

    python comparisons/efficiency.py [--seeds 3] [--plants f16-nondiagonal,two-mass-mimo,two-mass-100hz,random-n6]
        [--noise 0.001,0.01] [--regimes all,expert] [--methods mle,mle-free,sdp,oneshot] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import warnings

import numpy as np

import ioc
from ioc.data.scenarios import random_scenario

PLANTS = ("f16-nondiagonal", "two-mass-mimo", "two-mass-100hz", "random-n6")
MODEL_FREE = ("oneshot", "utility-ls", "hippocampal", "mle-free")


def scenario(plant: str, regime: str):
    sc = random_scenario(6, 2, seed=2) if plant == "random-n6" else ioc.get_scenario(plant)
    return dataclasses.replace(sc, utility=regime)


def run(method, data, system):
    """``(result or None, seconds, error text)`` of one fit."""
    name, opts = ("mle", {"estimate_system": True}) if method == "mle-free" else (method, {})
    if name == "mle":
        opts["uncertainty"] = "fisher"
    start = time.perf_counter()
    try:
        r = ioc.fit(data, name, system, certify=False, **opts)
    except ioc.IOCError as exc:
        return None, time.perf_counter() - start, f"{type(exc).__name__}: {' '.join(str(exc).split())[:160]}"
    return r, r.seconds, ""


def band(values, stat, rng, draws=2000):
    """The 95 % percentile bootstrap band of ``stat`` over the seeds."""
    values = np.asarray(values)
    if values.shape[0] < 2:
        return (float("nan"), float("nan"))
    idx = rng.integers(0, values.shape[0], (draws, values.shape[0]))
    boot = np.array([stat(values[i]) for i in idx])
    return tuple(float(q) for q in np.percentile(boot, [2.5, 97.5]))


def cell(plant, regime, noise, methods, seeds, base_seed):
    sc = scenario(plant, regime)
    S0, R0 = sc.cost.S, sc.cost.R
    clean = sc.dataset(seed=base_seed)
    bounds = {}
    for kind, system in (("model-based", sc.system), ("model-free", None)):
        try:
            b = ioc.crlb(clean, system, sc.cost, noise=noise)
            bounds[kind] = (float(np.linalg.norm(b["S_std"])), float(np.linalg.norm(b["R_std"])))
        except ioc.IOCError as exc:
            bounds[kind] = exc
    out = {"plant": plant, "regime": regime, "noise": noise, "seeds": seeds, "bounds": {
        k: (None if isinstance(v, Exception) else {"S": v[0] / np.linalg.norm(S0), "R": v[1] / np.linalg.norm(R0)})
        for k, v in bounds.items()}, "methods": {}}
    # each level its own draws: the seeds of 0.1 % and 1 % noise differ
    level_offset = int(round(noise * 1e6))
    per = {m: {"eS": [], "eR": [], "cover": [], "seconds": [], "errors": []} for m in methods}
    for s in range(seeds):
        data = sc.dataset(seed=base_seed + 1 + s + 7919 * level_offset, noise=noise)
        for m in methods:
            system = None if m in MODEL_FREE else sc.system
            if m in MODEL_FREE and m != "mle-free":
                data_m = ioc.Dataset(data.trajectories, dt=data.dt)  # no system attached: model-free
            else:
                data_m = data
            r, secs, err = run(m, data_m, sc.system if m == "mle-free" else system)
            rec = per[m]
            rec["seconds"].append(secs)
            if r is None:
                rec["errors"].append(err)
                continue
            rec["eS"].append(float(np.linalg.norm(r.S - S0) ** 2))
            rec["eR"].append(float(np.linalg.norm(r.R - R0) ** 2))
            if r.uncertainty is not None and m.startswith("mle"):
                inside = [np.abs(np.asarray(r.S) - S0) <= 1.96 * np.asarray(r.uncertainty["S_std"]),
                          np.abs(np.asarray(r.R) - R0) <= 1.96 * np.asarray(r.uncertainty["R_std"])]
                iu, ju = np.triu_indices(S0.shape[0])
                ir, jr = np.triu_indices(R0.shape[0])
                rec["cover"].append(float(np.mean(np.r_[inside[0][iu, ju], inside[1][ir, jr]])))
    rng = np.random.default_rng(0)
    for m in methods:
        rec = per[m]
        kind = "model-free" if m in MODEL_FREE else "model-based"
        bnd = bounds[kind]
        row = {"bound": kind, "fits": len(rec["eS"]), "refused_or_failed": len(rec["errors"]),
               "errors": sorted(set(rec["errors"]))[:3], "seconds": float(np.median(rec["seconds"]))}
        if rec["eS"] and not isinstance(bnd, Exception):
            for key, e, b in (("S", rec["eS"], bnd[0]), ("R", rec["eR"], bnd[1])):
                def stat(v, b=b):
                    return float(np.sqrt(np.mean(v)) / b)
                row[f"{key}_ratio"] = stat(np.array(e))
                row[f"{key}_band"] = band(e, stat, rng)
        if rec["cover"]:
            row["coverage"] = float(np.mean(rec["cover"]))
        out["methods"][m] = row
    return out


def table(cells, methods):
    head = ["plant", "regime", "noise", "bound S, R (rel.)"] + [f"{m} S / R" for m in methods] + [
        "mle coverage", "s/fit mle (sdp)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        b = c["bounds"]["model-based"]
        row = [c["plant"], c["regime"], f"{100 * c['noise']:g} %",
               "—" if b is None else f"{100 * b['S']:.2g} %, {100 * b['R']:.2g} %"]
        for m in methods:
            r = c["methods"][m]
            if "S_ratio" not in r:
                row.append(f"refused {r['refused_or_failed']}/{c['seeds']}")
                continue
            txt = (f"{r['S_ratio']:.2f} [{r['S_band'][0]:.2f}–{r['S_band'][1]:.2f}] / "
                   f"{r['R_ratio']:.2f} [{r['R_band'][0]:.2f}–{r['R_band'][1]:.2f}]")
            if r["refused_or_failed"]:
                txt += f" ({r['refused_or_failed']} refused)"
            row.append(txt)
        cov = [f"{c['methods'][m]['coverage']:.2f}" for m in methods if "coverage" in c["methods"][m]]
        row.append(", ".join(cov) or "—")
        sd = c["methods"].get("sdp", {}).get("seconds")
        mle = c["methods"].get("mle", {}).get("seconds")
        row.append("—" if mle is None else f"{mle:.2f} ({'—' if sd is None else f'{sd:.2f}'})")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="noisy draws per cell (default 3; the issue's goal: 100)")
    ap.add_argument("--plants", default=",".join(PLANTS))
    ap.add_argument("--noise", default="0.001,0.01")
    ap.add_argument("--regimes", default="all,expert")
    ap.add_argument("--methods", default="mle,mle-free,sdp,oneshot",
                    help="comma-separated: mle, mle-free, sdp, trajectory, oneshot, utility-ls, hippocampal")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--json", help="write the cells here")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    methods = args.methods.split(",")
    cells = []
    for plant in args.plants.split(","):
        for regime in args.regimes.split(","):
            for noise in (float(v) for v in args.noise.split(",")):
                t = time.perf_counter()
                c = cell(plant, regime, noise, methods, args.seeds, args.seed)
                cells.append(c)
                print(f"# {plant} {regime} {noise:g}: {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
                if args.json:
                    with open(args.json, "w") as fh:
                        json.dump(cells, fh, indent=1)
    print(f"RMS error / Cramér–Rao bound over {args.seeds} seeds per cell (95 % bootstrap bands); model-based "
          "methods against the model-based bound, model-free ones (oneshot, utility-ls, hippocampal, mle-free) "
          "against the bound with A, B unknown.\n")
    print(table(cells, methods))


if __name__ == "__main__":
    main()
