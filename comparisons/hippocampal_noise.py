"""The hippocampal method on noisy data, against oneshot (issue 28, item 4).

    python comparisons/hippocampal_noise.py [--seeds 20] [--jobs 2] [--quick] [--out results/hippocampal_noise]

Cells of well-specified data (``comparisons/generators.py``, ``well_specified(generator, plant, "own", kind,
level, seed)``: the plant's own design, one pure expert and one or two probed trajectories, utility on every
sample): generators ``ioc-sim``, ``scipy-ivp`` and ``digital``; plants ``f16``, ``two-mass`` and ``random``
(n 3–5, m 1–2, drawn from the seed); noise kinds ``white``, ``ar1`` and ``proportional`` at levels 1e-3 and
1e-2, and noise-free. Beside them the paper's F-16 scenarios (``ioc.get_scenario(name).dataset(seed,
noise=level)``): ``f16-diagonal`` (utility on all samples) and ``f16-diagonal-expert-utility``,
``f16-nondiagonal-expert-utility`` (the paper's regime, utility on the expert trajectory only).

Every case is fitted by ``oneshot`` and by ``hippocampal`` (its default, robust mode), each with the true
system (the certificate's implied gain is then the Riccati gain). Per cell: the refusals of each (an
:class:`ioc.IOCError`), the certified answers (``success``: converged, certificate passed), the cases oneshot
answers and the hippocampal method refuses, and over the cases both answer the ratio of the relative S errors
hippocampal / oneshot (scale fixed by tr R), median and 90th percentile (noise-free, both are at rounding or
quadrature level and the ratio says nothing). The goal: at 1 % noise the hippocampal method answers wherever
oneshot does, with an S error within 1.5 times oneshot's. Misspecified experts (``generators.misspecified_data``)
are counted apart: there a certified answer is a confident wrong one. The JSON keeps every case, with the
hippocampal ``S / tr R`` (noise-free results are compared across versions with it).

Writes ``hippocampal_noise.md`` and ``.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from generators import PATTERNS, misspecified_data, well_specified

import ioc
from ioc.core.linalg import relative_error

GENERATORS = ("ioc-sim", "scipy-ivp", "digital")
PLANTS = ("f16", "two-mass", "random")
KINDS = ("white", "ar1", "proportional")
LEVELS = (1e-3, 1e-2)
SCENARIOS = ("f16-diagonal", "f16-diagonal-expert-utility", "f16-nondiagonal-expert-utility")
METHODS = ("oneshot", "hippocampal")
#: The goal's bound on the ratio of S errors hippocampal / oneshot.
RATIO_GOAL = 1.5


def cells(quick=False):
    """``(source, plant or scenario, kind, level)`` of every cell."""
    gens, plants = (GENERATORS, PLANTS)
    out = [("gen", g, p, "white", 0.0) for g in gens for p in plants]
    out += [("gen", g, p, k, lv) for g in gens for p in plants for k in (KINDS[:1] if quick else KINDS)
            for lv in LEVELS]
    out += [("scenario", "ioc-sim", s, "white", lv) for s in SCENARIOS for lv in (0.0,) + LEVELS]
    return out


def misspecified_cells():
    """``("misspecified", pattern, plant, "white", level)``: the experts of ``comparisons/silent_wrong.py``."""
    return [("misspecified", pat, p, "white", lv) for pat in PATTERNS for p in PLANTS for lv in LEVELS]


def case_data(cell, seed):
    """``(dataset, system, S, R)`` of one case (for a misspecified expert, the system given to the methods)."""
    source, gen, name, kind, level = cell
    if source == "misspecified":
        ds, system, p = misspecified_data(gen, name, level, seed)
        return ds, system, p.S, p.R
    if source == "scenario":
        sc = ioc.get_scenario(name)
        return sc.dataset(seed, noise=level), sc.system, sc.cost.S, sc.cost.R
    ds, system, p = well_specified(gen, name, "own", kind, level, seed)
    return ds, system, p.S, p.R


def _error_S(res, S, R):
    return float(relative_error(res.S / np.trace(res.R), S / np.trace(R)))


def run_case(args):
    cell, seed = args
    warnings.simplefilter("ignore")
    ds, system, S, R = case_data(cell, seed)
    row = {"cell": list(cell), "seed": seed}
    for method in METHODS:
        t0 = time.perf_counter()
        try:
            res = ioc.fit(ds, method, system)
            row[method] = {"error_S": _error_S(res, S, R), "certified": bool(res.success),
                           "converged": bool(res.converged), "seconds": time.perf_counter() - t0,
                           "verified": res.diagnostics.get("verified_start"),
                           "S": (res.S / np.trace(res.R)).tolist()}
        except ioc.IOCError as exc:
            row[method] = {"refused": type(exc).__name__, "message": str(exc)[:400],
                           "seconds": time.perf_counter() - t0}
    return row


def cell_label(cell):
    source, gen, name, kind, level = cell
    if source == "scenario":
        return f"{name} | {'-' if not level else kind} | {level:g}"
    if source == "misspecified":
        return f"{gen} expert, {name} | {kind} | {level:g}"
    return f"{gen} {name} | {'-' if not level else kind} | {level:g}"


def summarise(rows):
    """Per cell: counts, refusal rates and the S-error ratio (median, 90th percentile) where both answer."""
    by = {}
    for r in rows:
        by.setdefault(tuple(r["cell"]), []).append(r)
    out = []
    for cell, rs in by.items():
        o = [r["oneshot"] for r in rs]
        h = [r["hippocampal"] for r in rs]
        both = [(a["error_S"], b["error_S"]) for a, b in zip(o, h) if "error_S" in a and "error_S" in b]
        ratio = [b / max(a, 1e-300) for a, b in both]
        # where oneshot answers certified: does the hippocampal method answer (certified) too?
        oc = [(a, b) for a, b in zip(o, h) if a.get("certified")]
        out.append({
            "cell": list(cell), "cases": len(rs),
            "oneshot_refused": sum("refused" in a for a in o), "hippocampal_refused": sum("refused" in b for b in h),
            "oneshot_certified": sum(bool(a.get("certified")) for a in o),
            "hippocampal_certified": sum(bool(b.get("certified")) for b in h),
            "missed": sum("error_S" not in b for a, b in zip(o, h) if "error_S" in a),
            "missed_certified": sum(not b.get("certified") for a, b in oc),
            "both": len(both),
            "oneshot_median_S": float(np.median([a for a, _ in both])) if both else None,
            "ratio_median": float(np.median(ratio)) if ratio else None,
            "ratio_p90": float(np.percentile(ratio, 90)) if ratio else None,
            "diff_max": float(max(abs(b - a) for a, b in both)) if both else None,
        })
    return out


def _fmt(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def table(summary):
    md = ["| cell | kind | level | cases | refused oneshot / hippocampal | certified oneshot / hippocampal | "
          "oneshot answers, hippocampal refuses (of them certified) | oneshot median S err | ratio median | "
          "ratio p90 |", "|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        md.append(f"| {cell_label(tuple(s['cell']))} | {s['cases']} | {s['oneshot_refused']} / "
                  f"{s['hippocampal_refused']} | {s['oneshot_certified']} / {s['hippocampal_certified']} | "
                  f"{s['missed']} ({s['missed_certified']}) | {_fmt(s['oneshot_median_S'], '.1e')} | "
                  f"{_fmt(s['ratio_median'])} | {_fmt(s['ratio_p90'])} |")
    return md


def wrong_table(summary):
    """Misspecified experts: a certified answer is a confident wrong one."""
    md = ["| expert | level | cases | refused oneshot / hippocampal | certified (confident wrong) oneshot / "
          "hippocampal |", "|---|---|---|---|---|"]
    for s in summary:
        md.append(f"| {cell_label(tuple(s['cell'])).rsplit(' | ', 2)[0]} | {s['cell'][4]:g} | {s['cases']} | "
                  f"{s['oneshot_refused']} / {s['hippocampal_refused']} | {s['oneshot_certified']} / "
                  f"{s['hippocampal_certified']} |")
    return md


def totals(summary, level):
    sel = [s for s in summary if s["cell"][4] == level]
    keys = ("cases", "oneshot_refused", "hippocampal_refused", "oneshot_certified", "hippocampal_certified",
            "missed", "missed_certified")
    return {k: sum(s[k] for s in sel) for k in keys}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--quick", action="store_true", help="white noise only")
    p.add_argument("--misspecified-seeds", type=int, default=10, help="seeds per misspecified-expert cell "
                   "(0: none)")
    p.add_argument("--misspecified-only", action="store_true", help="misspecified cells only")
    p.add_argument("--out", default="results/hippocampal_noise")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [] if a.misspecified_only else [(c, s) for c in cells(a.quick) for s in range(a.seeds)]
    wrong_jobs = [(c, s) for c in misspecified_cells() for s in range(a.misspecified_seeds)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_case, jobs, chunksize=4))
        wrong_rows = list(ex.map(run_case, wrong_jobs, chunksize=4))
    summary = summarise(rows)
    wrong = summarise(wrong_rows)
    md = ["# The hippocampal method on noisy data, against oneshot", "",
          f"{a.seeds} seeds per cell, {len(rows)} cases, {time.perf_counter() - t0:.0f} s. Ratio: relative S error "
          f"(scale fixed by tr R) hippocampal / oneshot over the cases both answer (goal <= {RATIO_GOAL:g}).", ""]
    md += table(summary)
    md += ["", "| level | cases | refused oneshot / hippocampal | certified oneshot / hippocampal | oneshot answers, "
           "hippocampal refuses (of them certified) |", "|---|---|---|---|---|"]
    for level in (0.0,) + LEVELS:
        t = totals(summary, level)
        md.append(f"| {level:g} | {t['cases']} | {t['oneshot_refused']} / {t['hippocampal_refused']} | "
                  f"{t['oneshot_certified']} / {t['hippocampal_certified']} | {t['missed']} "
                  f"({t['missed_certified']}) |")
    md += ["", f"## Misspecified experts ({a.misspecified_seeds} seeds per cell; a certified answer is a confident "
           "wrong one)", ""] + wrong_table(wrong)
    text = "\n".join(md) + "\n"
    print(text)
    from ioc.io import write_json

    (out / "hippocampal_noise.md").write_text(text)
    write_json({"rows": rows, "summary": summary, "misspecified": wrong_rows, "misspecified_summary": wrong},
               out / "hippocampal_noise.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
