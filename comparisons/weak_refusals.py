"""The false alarms of ``false_alarms.py`` on its weakly excited plant, one by one (issue "Calibrated trust", item 5).

``comparisons/false_alarms.py --seeds 6`` puts most of its false alarms on one plant at 1 % noise. This
script rebuilds that sweep's case list (:func:`false_alarms.clean_cases`, the same rotation), keeps the cases
of the named plant at the level, fits each as the sweep does (:func:`false_alarms.run_one`) and adds, per case:

- the **Cramér–Rao bound** of S (relative Frobenius standard deviation, model-free for the model-free methods,
  the system given for sdp and trajectory), at the true cost and system, under the dataset's **own noise model**: each
  channel at its own level (``per-channel``) and AR(1) noise whitened exactly (Prais–Winsten along each
  channel), besides the white-noise bound at the level (``ioc.crlb``'s model);
- for every false alarm the **forced answer** (``weak_excitation.forced_fit``: every direction kept, no
  precision limit): its S error, stated precision and certificate.

A refusal is right where the bound is of the order of S (the data cannot determine it), and cries wolf where
the bound is small and the forced answer is certified with a precision under 100 % that covers its error.

Usage::

    python comparisons/weak_refusals.py [--seeds 6] [--plant random-n4-m1-s4] [--level 0.01] [--out DIR]

writes ``OUT/weak_refusals.md`` and ``OUT/weak_refusals.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import false_alarms as fa  # noqa: E402
import generators as gen  # noqa: E402
import weak_excitation as wx  # noqa: E402
from common import write_report  # noqa: E402

noise_bound = fa.noise_bound  # where it lived first: tests and notes name it here



def cases_of(plant_name, level, seeds):
    cases = fa.clean_cases(range(seeds), list(fa.METHODS), list(gen.GENERATORS), list(gen.NOISE_KINDS),
                           list(fa.LEVELS))
    return [c for c in cases if c["level"] == level and gen.plant(c["plant"], c["seed"]).name == plant_name]


def run(cases):
    bounds, records = {}, []
    for c in cases:
        start = time.process_time()
        rec = fa.run_one(c)
        rec["cpu"] = time.process_time() - start
        given = c["method"] in fa.MODEL_BASED
        key = (c["gen"], c["design"], c["kind"], c["seed"], given)
        if key not in bounds:
            bounds[key] = {model: fa.noise_bound(c, given, model) for model in ("own", "white")}
        rec["crb"] = bounds[key]
        if fa._is_alarm(rec):
            ds, system, p = fa._data("clean", c["gen"], c["plant"], c["design"], c["kind"], c["level"], c["seed"])
            fr, exc = wx.forced_fit(ds, c["method"], system if given else None, c["seed"])
            rec["forced"] = wx._answer(fr, p) if exc is None else {"refused": type(exc).__name__}
        rec["case"] = c
        records.append(rec)
        print(c["method"], c["gen"], c["design"], c["kind"], rec["outcome"], file=sys.stderr, flush=True)
    return records


def _pc(x):
    return "–" if x is None else f"{100 * x:.0f}"


def summarize(records, limit):
    rows = []
    for r in records:
        c, alarm = r["case"], fa._is_alarm(r)
        if r["outcome"] == "refused":
            what = f"refused ({r['error_type']})"
        else:
            what = "answered" if not alarm else "failed: " + ", ".join(
                f"{f} ×{r['ratios'].get(f, float('nan')):.2g}" for f in r["failed"]) if r["failed"] else "failed"
        stated = r.get("precision", {}).get("S")
        f = r.get("forced") or {}
        forced = "–" if not f else ("raises" if "refused" in f else
                                    f"{_pc(f['eS'])} / {_pc(f['pS'])} / {'yes' if f['passed'] else 'no'}")
        verdict = ""
        if alarm:
            verdict = "right: the data cannot" if r["crb"]["own"] >= limit else (
                "cries wolf" if f.get("passed") and (f.get("pS") or np.inf) < 1 and f["eS"] <= 3 * f["pS"]
                else "the method cannot (its own answer ≥ 100 % or off its precision)")
        rows.append([c["method"], c["gen"], c["design"], c["kind"], f"**{what}**" if alarm else what,
                     _pc(stated), _pc(r.get("eS")), _pc(r["crb"]["white"]), _pc(r["crb"]["own"]), forced, verdict])
    alarms = [r for r in records if fa._is_alarm(r)]
    md = [f"{len(alarms)} false alarms in {len(records)} fits. Percentages of S (relative Frobenius). CRB: the "
          "Cramér–Rao bound of S (model-free, or given the system for sdp and trajectory) under white noise at "
          "the level and under the data's own noise model; forced: error / stated precision / certified of the "
          f"fit with every direction kept and no precision limit. Verdict (false alarms): right where the own-noise "
          f"bound is ≥ {100 * limit:.0f} %; cries wolf where it is below and the forced answer is certified with a "
          "precision under 100 % within 3× of its error; else the method's own answer is no answer.", "",
          fa.table(["method", "generator", "design", "noise", "outcome", "stated %", "error %", "CRB white %",
                    "CRB own noise %", "forced err / prec / certified", "verdict"], rows), ""]
    return "\n".join(md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=6, help="the false-alarm sweep's seeds (default 6)")
    ap.add_argument("--plant", default="random-n4-m1-s4")
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--limit", type=float, default=0.3, help="a bound at or beyond this: the data cannot determine S")
    ap.add_argument("--out", default="results/weak_refusals")
    args = ap.parse_args(argv)
    cases = cases_of(args.plant, args.level, args.seeds)
    print(f"{len(cases)} fits of {args.plant} at {args.level}", file=sys.stderr)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        records = run(cases)
    text = (f"# False alarms on {args.plant} at {100 * args.level:g} % noise\n\n`python comparisons/weak_refusals.py "
            f"{' '.join(sys.argv[1:] if argv is None else argv)}`\n\n" + summarize(records, args.limit))
    write_report(args.out, "weak_refusals", text, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
