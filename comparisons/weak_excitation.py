"""Refusals on weakly excited plants: are they right? (issue "Calibrated trust", items 1 and 5).

On the random plant of data seed 2 (``random-n5-m1-s2``) at 1 % noise most of the false alarms of
``comparisons/false_alarms.py`` are refusals ("not identifiable": a few of the 31 directions of the
one-shot system are below the noise along them). A refusal is right when the data do not determine
the cost to a useful precision, and a false alarm when the method could have answered with an
honest, stated precision. This script measures which, over many noise draws per design:

- for every plant, design (``own``, ``three-short``, ``long``) and noise level, ``--draws`` datasets
  whose noise is redrawn on a fixed design (the generator rotates over ``comparisons/generators.py``'s
  seven, the noise kind over ``--kinds``); every method of ``--methods`` fits each one
  (the model-based ``sdp`` with the true system, the others without);
- how often each method refuses, and why (the exception's type, its ``dimension``);
- the Cramér–Rao bound of S (``ioc.crlb`` at the true cost and the noise level, white Gaussian
  noise; model-free for the model-free methods, given the system for ``sdp``), as a relative
  Frobenius standard deviation ``‖std S‖ / ‖S‖``;
- for every refused fit the **forced answer**: the same fit with every direction kept
  (``ioc.core.linalg.NOISE_MULTIPLE = 0``, so a direction counts above rounding alone) and no
  precision limit (``ioc.pipeline.UNDETERMINED = inf``): its S error, its stated precision
  (``certificate.precision["S"]``, a relative standard error) and their ratio. A calibrated
  standard error gives ``|error| / precision`` with a median near 0.67 and rarely beyond 2–3.

The answered fits' ratios are tabulated as well (the same ratio, with the rule as it is), so that
the forced ones can be read against them.

Usage::

    python comparisons/weak_excitation.py --quick
    python comparisons/weak_excitation.py [--draws 30] [--other-draws 10] [--levels 0.01,0.001]
        [--methods oneshot,hippocampal,utility-ls,sdp] [--plants random:2,f16:0,...] [--out DIR] [--jobs J]

writes ``OUT/weak_excitation.md`` and ``OUT/weak_excitation.json`` (the tables and every record) and
``OUT/results.json`` (the sweep's incremental records; ``--resume`` continues from it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections import defaultdict
from functools import cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

import ioc  # noqa: E402
import ioc.core.linalg as linalg  # noqa: E402
import ioc.pipeline as pipeline  # noqa: E402
from ioc.apps.sweep import run_cases  # noqa: E402

METHODS = ("oneshot", "hippocampal", "utility-ls", "sdp")
MODEL_BASED = ("sdp", "trajectory", "mle")
#: The weakly excited plant (the random plant of data seed 2) first, then the others.
PLANTS = ("random:2", "random:0", "random:1", "f16:0", "two-mass:0")
KINDS = ("white", "student-t")
LEVELS = (1e-2, 1e-3)


@cache
def _plant(name, seed):
    return gen.plant(name, seed)


@cache
def _clean(generator, name, seed, design):
    return gen.clean_data(generator, _plant(name, seed), design, seed)


def dataset(case):
    """The case's noisy dataset (its design fixed by the plant's seed, its noise by the draw) and the true system."""
    p = _plant(case["plant"], case["pseed"])
    trajs, dt = _clean(case["gen"], case["plant"], case["pseed"], case["design"])
    rng = gen.rng_for("weak-excitation", case["gen"], p.name, case["design"], case["kind"], case["level"],
                      case["draw"])
    trajs = gen.add_noise(trajs, case["kind"], case["level"], rng)
    if dt is None:
        system = p.system
    else:
        Ad, Bd, _ = gen.discrete_plant(p)
        system = ioc.LinearSystem(Ad, Bd, dt)
    return gen.to_dataset(trajs, dt), system, p


def _rel(a, b):
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), np.finfo(float).tiny))


def _fit(ds, method, system, seed):
    """``(record, None)`` of a returned fit or ``(None, exception)`` of a refusal."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return ioc.fit(ds, method, system=system, seed=seed), None
    except ioc.IOCError as exc:
        return None, exc


def _answer(r, p):
    cert = r.certificate
    prec = {} if cert is None else {k: float(v) for k, v in cert.precision.items()}
    return {"eS": _rel(r.S, p.S), "eR": _rel(r.R, p.R), "pS": prec.get("S"), "pR": prec.get("R"),
            "passed": None if cert is None else bool(cert.passed), "converged": bool(r.converged),
            "success": getattr(r, "success", None),
            "weak": any("weakly" in str(w) or "only roughly" in str(w) for w in r.warnings)}


def forced_fit(ds, method, system, seed):
    """The fit with every direction kept and no precision limit: what the method would say if it answered."""
    keep, limit = linalg.NOISE_MULTIPLE, pipeline.UNDETERMINED
    linalg.NOISE_MULTIPLE, pipeline.UNDETERMINED = 0.0, np.inf
    try:
        return _fit(ds, method, system, seed)
    finally:
        linalg.NOISE_MULTIPLE, pipeline.UNDETERMINED = keep, limit


def run_one(case: dict) -> dict:
    """One case: a fit (``block == "fit"``) or the Cramér–Rao bound of a design (``block == "crb"``)."""
    ds, system, p = dataset(case)
    start = time.perf_counter()
    if case["block"] == "crb":
        rec = {}
        for key, given in (("free", None), ("given", system)):
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    c = ioc.crlb(ds, system=given, cost=(p.S, p.R), noise=case["level"],
                                 hold=gen.HOLD[case["gen"]] if ds.dt is None else "auto")
                rec[f"crb_S_{key}"] = float(np.linalg.norm(c["S_std"]) / np.linalg.norm(p.S))
                rec[f"crb_R_{key}"] = float(np.linalg.norm(c["R_std"]) / np.linalg.norm(p.R))
            except ioc.IOCError as exc:
                rec[f"crb_S_{key}"] = None
                rec[f"crb_why_{key}"] = str(exc)[:160]
        rec.update(plant_name=p.name, seconds=time.perf_counter() - start)
        return rec
    method = case["method"]
    given = system if method in MODEL_BASED else None
    r, exc = _fit(ds, method, given, case["draw"])
    rec = {"plant_name": p.name, "n": p.n, "m": p.m}
    if exc is None:
        rec.update(outcome="ok", **_answer(r, p))
    else:
        rec.update(outcome="refused", error_type=type(exc).__name__, why=" ".join(str(exc).split())[:200],
                   dimension=getattr(exc, "dimension", None))
        fr, fexc = forced_fit(ds, method, given, case["draw"])
        if fexc is None:
            rec["forced"] = _answer(fr, p)
        else:
            rec["forced"] = {"refused": type(fexc).__name__, "why": " ".join(str(fexc).split())[:200]}
    rec["seconds"] = time.perf_counter() - start
    return rec


def cases_for(plants, designs, levels, methods, draws, other_draws, kinds, generators):
    out = []
    for i, spec in enumerate(plants):
        name, _, s = spec.partition(":")
        k_draws = draws if i == 0 else other_draws
        for design in designs:
            for level in levels:
                base = {"plant": name, "pseed": int(s or 0), "design": design, "level": level}
                out.append(dict(base, block="crb", gen="ioc-sim", kind="white", draw=0))
                for k in range(k_draws):
                    g, kind = generators[k % len(generators)], kinds[(k // len(generators)) % len(kinds)]
                    out += [dict(base, block="fit", gen=g, kind=kind, draw=k, method=m) for m in methods]
    return out


# --------------------------------------------------------------------------------------------
# summaries
# --------------------------------------------------------------------------------------------

def _q(values):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if v.size == 0:
        return "–"
    return f"{np.median(v):.2f} / {np.percentile(v, 90):.2f} / {v.max():.2f}"


def _ratio(a):
    return a["eS"] / a["pS"] if a.get("pS") else np.inf


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def summarize(records, methods):
    fits = [r for r in records if r["case"]["block"] == "fit" and r.get("outcome")]
    crb = {(r["case"]["plant"], r["case"]["pseed"], r["case"]["design"], r["case"]["level"]): r
           for r in records if r["case"]["block"] == "crb"}
    cells = defaultdict(list)
    for r in fits:
        c = r["case"]
        cells[(r["plant_name"], c["plant"], c["pseed"], c["design"], c["level"], c["method"])].append(r)
    rows, js = [], []
    for key in sorted(cells, key=lambda k: (k[0], k[3], -k[4], methods.index(k[5]))):
        mine = cells[key]
        name, plant, pseed, design, level, method = key
        b = crb.get((plant, pseed, design, level), {})
        bound = b.get("crb_S_given" if method in MODEL_BASED else "crb_S_free")
        ok = [r for r in mine if r["outcome"] == "ok"]
        ref = [r for r in mine if r["outcome"] == "refused"]
        forced = [r["forced"] for r in ref if "eS" in r.get("forced", {})]
        over = sum(f["pS"] is not None and f["pS"] >= 1 for f in forced)
        e_ok = [r["eS"] for r in ok]
        rows.append([name, design, level, method, len(mine), len(ref),
                     "–" if bound is None else f"{100 * bound:.1f}",
                     f"{100 * np.median(e_ok):.1f}" if e_ok else "–",
                     f"{100 * np.median([r['pS'] for r in ok if r['pS']]):.1f}" if e_ok else "–",
                     _q([_ratio(r) for r in ok]),
                     sum(bool(r["passed"]) for r in ok),
                     f"{100 * np.median([f['eS'] for f in forced]):.1f}" if forced else "–",
                     f"{100 * np.median([f['pS'] for f in forced if f['pS']]):.1f}" if forced else "–",
                     _q([_ratio(f) for f in forced]), over,
                     sum(bool(f["passed"]) for f in forced),
                     len(ref) - len(forced)])
        js.append({"plant": name, "design": design, "level": level, "method": method, "fits": len(mine),
                   "refused": len(ref), "crb_S": bound, "answered_eS": e_ok,
                   "answered_ratio": [_ratio(r) for r in ok],
                   "forced_eS": [f["eS"] for f in forced], "forced_pS": [f["pS"] for f in forced],
                   "forced_ratio": [_ratio(f) for f in forced], "forced_still_refused": len(ref) - len(forced)})
    md = ["## Per plant × design × level × method", "",
          "refused: of the fits; CRB: the Cramér–Rao bound of S, relative Frobenius standard deviation in % "
          "(model-free for the model-free methods, given the system for sdp; white Gaussian noise at the level); "
          "answered: median S error and stated precision (%), |error|/precision median / 90 % / max, certified; "
          "forced (the refused fits with every direction kept and no precision limit): the same, how many state "
          "a precision of 100 % or more, how many pass their certificate, and how many still raise.", "",
          table(["plant", "design", "level", "method", "fits", "refused", "CRB S %", "answered err %",
                 "answered prec %", "answered |e|/p", "certified", "forced err %", "forced prec %",
                 "forced |e|/p (med / 90 % / max)", "forced prec ≥ 100 %", "forced certified", "forced raise"],
                rows), ""]
    # pooled over designs and levels, per plant and method
    rows = []
    for (name, method), mine in sorted(_pool(fits, ("plant_name",), ("method",)).items()):
        ref = [r for r in mine if r["outcome"] == "refused"]
        forced = [r["forced"] for r in ref if "eS" in r.get("forced", {})]
        ok = [r for r in mine if r["outcome"] == "ok"]
        rows.append([name, method, len(mine), len(ref), _q([_ratio(r) for r in ok]),
                     _q([_ratio(f) for f in forced]),
                     sum(_ratio(f) > 3 for f in forced), sum(_ratio(r) > 3 for r in ok)])
    md += ["## Pooled per plant × method", "",
           table(["plant", "method", "fits", "refused", "answered |e|/p (med / 90 % / max)",
                  "forced |e|/p (med / 90 % / max)", "forced > 3×", "answered > 3×"], rows), ""]
    return "\n".join(md), js


def _pool(rows, *keys):
    g = defaultdict(list)
    for r in rows:
        g[tuple(r[k] if k in r else r["case"][k] for group in keys for k in group)].append(r)
    return g


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the weak plant, one level, 7 draws (a few minutes)")
    ap.add_argument("--draws", type=int, default=30, help="noise draws per design and level on the first plant")
    ap.add_argument("--other-draws", type=int, default=10, help="the same on the other plants")
    ap.add_argument("--plants", default=",".join(PLANTS), help="NAME:SEED, the weak one first")
    ap.add_argument("--designs", default=",".join(gen.DESIGNS))
    ap.add_argument("--levels", default=",".join(str(v) for v in LEVELS))
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--generators", default=",".join(gen.GENERATORS))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--table-only", action="store_true", help="rebuild the tables from OUT/results.json")
    ap.add_argument("--out", default="results/weak_excitation")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    plants = [p for p in args.plants.split(",") if p]
    levels = [float(v) for v in args.levels.split(",") if v]
    draws, other = args.draws, args.other_draws
    if args.quick:
        plants, levels, draws = plants[:1], levels[:1], 7
    cases = cases_for(plants, [d for d in args.designs.split(",") if d], levels, methods, draws, other,
                      [k for k in args.kinds.split(",") if k], [g for g in args.generators.split(",") if g])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{len(cases)} cases -> {out}", file=sys.stderr)
    start = time.perf_counter()
    if args.table_only:
        records = json.loads((out / "results.json").read_text())["cases"]
    else:
        import weak_excitation  # the case function by module: its cached helpers unpickle in the workers
        records = run_cases(weak_excitation.run_one, cases, backend="serial" if args.jobs <= 1 else "processes",
                            n_jobs=args.jobs, results_path=out / "results.json", resume=args.resume,
                            meta={"argv": sys.argv[1:] if argv is None else list(argv)})
    text, js = summarize(records, methods)
    header = (f"# Refusals on weakly excited plants\n\n`python comparisons/weak_excitation.py "
              f"{' '.join(sys.argv[1:] if argv is None else argv)}` — {len(records)} cases, "
              f"{time.perf_counter() - start:.0f} s wall.\n\n")
    (out / "weak_excitation.md").write_text(header + text)
    (out / "weak_excitation.json").write_text(json.dumps({"cells": js, "records": records}, indent=1,
                                                         default=float))
    print(header + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
