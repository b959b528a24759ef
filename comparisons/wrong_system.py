"""A system file slightly off the data: caught, or silently wrong? (issue "A system file that does not match").

Well-specified experts (optimal LQR, probe, utility on every sample) simulated on the true plant,
then fitted by the model-based methods given a system whose ``A`` (or ``B``) is off by a relative
``delta``: every entry scaled by ``1 + delta·N(0, 1)`` (``comparisons/generators.py`` plants:
F-16, two-mass, random stable plants; ``ioc-sim`` in continuous time and ``digital`` in discrete
time, white noise at each ``--levels``). A run is

- **caught** when it is refused or its certificate fails (the system check or any other figure),
- **silent wrong** when it returns ``success`` and S or R is more than 5 % off (relative Frobenius)
  and more than three times the precision the result states for itself (``comparisons/silent_wrong.py``'s
  rule: an answer within its own stated precision is not a confident wrong answer),
- **harmless** otherwise (a passed certificate and an answer within 5 %, or within three times its
  stated precision: the file was close enough, or the result said how far to trust it); the tables
  also count the harmless ones beyond 5 % (**stated**).

Also recorded: on the true system (the clean sets, noise-free included), the false alarms (a clean
set refused or flagged) and the gain and residual tolerances of each method relative to sdp's on the
same data (the trajectory certificate must be no looser than sdp's); and the **detection curve**:
the rate at which wrong files are caught against the file's distance over the noise,
``‖[A B]_file - [A B]‖ / ‖[A B]‖`` divided by the noise level (log-spaced bins; noise-free wrong files
are the curve's last point, at an infinite ratio), per method, as a table and a plot.

Usage::

    python comparisons/wrong_system.py [--seeds N] [--deltas 0.015,0.05,0.2] [--levels 0,0.002,0.01]
        [--methods sdp,trajectory,oneshot] [--jobs J] [--out DIR]

writes ``OUT/wrong_system.md``, ``OUT/wrong_system.json`` and ``OUT/detection_curve.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

import ioc  # noqa: E402
from ioc.apps.sweep import run_cases  # noqa: E402

WRONG = 0.05


def _error(X, X0):
    return float(np.linalg.norm(np.asarray(X) - X0) / np.linalg.norm(X0))


def run_case(case: dict) -> dict:
    """One fit: ``case`` names the plant, time base, which matrix is off and by how much."""
    generator = "digital" if case["discrete"] else "ioc-sim"
    ds, system, p = gen.well_specified(generator, case["plant"], "own", "white", case["level"], case["seed"])
    A, B = np.asarray(system.A, float), np.asarray(system.B, float)
    if case["delta"] > 0:
        rng = gen.rng_for("wrong-system", case["plant"], case["discrete"], case["which"], case["delta"], case["seed"])
        if case["which"] == "A":
            if case["discrete"]:  # off in continuous terms: A_d - I carries the dynamics
                A = np.eye(A.shape[0]) + (A - np.eye(A.shape[0])) * (1 + case["delta"] * rng.standard_normal(A.shape))
            else:
                A = A * (1 + case["delta"] * rng.standard_normal(A.shape))
        else:
            B = B * (1 + case["delta"] * rng.standard_normal(B.shape))
    given = ioc.LinearSystem(A, B, system.dt)
    off = float(np.linalg.norm(np.hstack([A, B]) - np.hstack([system.A, system.B]))
                / np.linalg.norm(np.hstack([system.A, system.B])))
    rec = {"off": off}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            r = ioc.fit(ds, case["method"], system=given, seed=case["seed"])
        except ioc.IOCError as exc:
            rec.update(outcome="refused", error_type=type(exc).__name__)
            return rec
    c = r.certificate
    eS, eR = _error(r.S, p.cost.S), _error(r.R, p.cost.R)
    system_check = c.checks.get("system", {})
    rec.update(outcome="ok", success=bool(r.success), passed=bool(c.passed), eS=eS, eR=eR,
               gain_tolerance=c.gain_tolerance, gain_error=c.gain_error, residual_tolerance=c.residual_tolerance,
               system_ratio=(system_check["value"] / system_check["tolerance"]) if system_check else None,
               system_passed=system_check.get("passed"), precision=max(c.precision.values(), default=None))
    return rec


def _verdict(rec):
    if rec["outcome"] != "ok" or not rec["success"]:
        return "caught"
    error = max(rec["eS"], rec["eR"])
    return "silent wrong" if error > max(WRONG, 3 * (rec.get("precision") or 0.0)) else "harmless"


def _stated(rec) -> bool:
    """A harmless run beyond 5 %: within three times the precision it states."""
    return _verdict(rec) == "harmless" and max(rec["eS"], rec["eR"]) > WRONG


def detection_curve(rows, per_decade: int = 2) -> dict:
    """``{method: [(lo, hi, fits, caught), ...]}``: wrong files caught, binned by distance over the noise.

    The distance over the noise is ``off / level`` (log-spaced bins, ``per_decade`` a decade);
    noise-free wrong files form the last bin, ``(inf, inf, ...)``.
    """
    out = {}
    for method in sorted({r["method"] for r in rows}):
        mine = [r for r in rows if r["method"] == method and r["delta"] > 0]
        ratio = np.array([r["off"] / r["level"] if r["level"] > 0 else np.inf for r in mine])
        caught = np.array([_verdict(r) == "caught" for r in mine])
        bins = []
        finite = np.isfinite(ratio)
        if finite.any():
            lo = np.floor(np.log10(ratio[finite].min()) * per_decade) / per_decade
            hi = np.ceil(np.log10(ratio[finite].max()) * per_decade) / per_decade
            edges = 10.0 ** np.arange(lo, hi + 0.5 / per_decade, 1.0 / per_decade)
            if edges.size < 2:
                edges = np.array([10.0 ** lo, 10.0 ** (lo + 1.0 / per_decade)])
            idx = np.clip(np.searchsorted(edges, ratio[finite], side="right") - 1, 0, edges.size - 2)
            for b in range(edges.size - 1):
                sel = idx == b
                if sel.any():
                    bins.append((float(edges[b]), float(edges[b + 1]), int(sel.sum()), int(caught[finite][sel].sum())))
        if (~finite).any():
            bins.append((np.inf, np.inf, int((~finite).sum()), int(caught[~finite].sum())))
        out[method] = bins
    return out


def false_alarms(rows) -> dict:
    """``{(method, time base, level): (fits, false alarms)}`` on the true system (the clean sets)."""
    out = defaultdict(lambda: [0, 0])
    for r in rows:
        if r["delta"] == 0:
            key = (r["method"], "discrete" if r["discrete"] else "continuous", r["level"])
            out[key][0] += 1
            out[key][1] += _verdict(r) == "caught"
    return {k: tuple(v) for k, v in sorted(out.items())}


def plot_detection(curve: dict, path) -> None:
    """The detection curve as a PNG (rate against distance over the noise; the noise-free point at the right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    finite_hi = [hi for bins in curve.values() for _, hi, _, _ in bins if np.isfinite(hi)]
    right = 10 * max(finite_hi) if finite_hi else 10.0
    for method, bins in curve.items():
        x = [np.sqrt(lo * hi) if np.isfinite(hi) else right for lo, hi, _, _ in bins]
        y = [c / f for _, _, f, c in bins]
        ax.semilogx(x, y, "o-", label=method)
    if any(not np.isfinite(hi) for bins in curve.values() for _, hi, _, _ in bins):
        ax.axvline(right / 3, color="0.7", lw=0.8, ls=":")
        ax.annotate("noise-free", (right, 0.02), ha="center", fontsize=7)
    ax.set_xlabel("file's distance from the plant / noise level")
    ax.set_ylabel("detection rate (refused or flagged)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--deltas", default="0.015,0.05,0.2")
    ap.add_argument("--levels", default="0,0.002,0.01")
    ap.add_argument("--methods", default="sdp,trajectory")
    ap.add_argument("--plants", default=",".join(gen.PLANTS))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="results/wrong_system")
    args = ap.parse_args(argv)
    deltas = [0.0] + [float(d) for d in args.deltas.split(",")]
    cases = [{"plant": pl, "discrete": disc, "which": which, "delta": d, "level": float(lv), "seed": s, "method": m}
             for pl in args.plants.split(",") for disc in (False, True) for which in ("A", "B")
             for d in deltas for lv in args.levels.split(",") for s in range(args.seeds)
             for m in args.methods.split(",") if not (d == 0 and which == "B")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    print(f"{len(cases)} fits -> {out}", flush=True)
    import wrong_system  # the case function by module, not by __main__, so that workers can import it
    records = run_cases(wrong_system.run_case, cases, backend="serial" if args.jobs <= 1 else "processes",
                        n_jobs=args.jobs, results_path=out / "results.json")
    rows = [dict(r["case"], **{k: v for k, v in r.items() if k != "case"}) for r in records if "outcome" in r]
    md = [f"# A system file off the data\n\n`python comparisons/wrong_system.py {' '.join(argv or sys.argv[1:])}` — "
          f"{len(rows)} fits, {time.time() - t0:.0f} s wall.\n"]
    md += ["## Wrong files: caught / harmless / silent wrong (success, S or R > 5 % and > 3× the stated precision "
           "off)\n",
           "| method | time | matrix | delta | noise | fits | caught | harmless | of which stated | silent wrong |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    groups = defaultdict(list)
    for r in rows:
        if r["delta"] > 0:
            time_base = "discrete" if r["discrete"] else "continuous"
            groups[(r["method"], time_base, r["which"], r["delta"], r["level"])].append(r)
    total = defaultdict(int)
    for key in sorted(groups):
        v = [_verdict(r) for r in groups[key]]
        stated = sum(_stated(r) for r in groups[key])
        for k in ("caught", "harmless", "silent wrong"):
            total[k] += v.count(k)
        total["stated"] += stated
        md.append("| " + " | ".join(str(k) for k in key) + f" | {len(v)} | {v.count('caught')} | "
                  f"{v.count('harmless')} | {stated} | {v.count('silent wrong')} |")
    md.append(f"\nAll wrong files: caught {total['caught']}, harmless {total['harmless']} (of which {total['stated']} "
              f"beyond 5 % within 3× their stated precision), **silent wrong {total['silent wrong']}**.\n")
    md += ["## The true system (clean sets): false alarms\n",
           "| method | time | noise | fits | false alarms |", "|---|---|---|---|---|"]
    for (m, time_base, lv), (fits, fa) in false_alarms(rows).items():
        md.append(f"| {m} | {time_base} | {lv:g} | {fits} | {fa} |")
    md += ["\n## The true system: tolerances against sdp's on the same data (ratio; <= 1: no looser)\n",
           "| method | fits | gain: median | gain: max | residual: median | residual: max |",
           "|---|---|---|---|---|---|"]
    true = [r for r in rows if r["delta"] == 0]
    sdp = {(r["plant"], r["discrete"], r["level"], r["seed"]): r for r in true
           if r["method"] == "sdp" and r["outcome"] == "ok"}
    for m in args.methods.split(","):
        mine = [r for r in true if r["method"] == m and r["outcome"] == "ok"]
        cells = []
        for key in ("gain_tolerance", "residual_tolerance"):
            ratio = [r[key] / ref[key] for r in mine if r.get(key) and (
                ref := sdp.get((r["plant"], r["discrete"], r["level"], r["seed"]))) and ref.get(key)]
            cells += [f"{np.median(ratio):.2f}" if ratio else "—", f"{max(ratio):.2f}" if ratio else "—"]
        md.append(f"| {m} | {len(mine)} | " + " | ".join(cells) + " |")
    curve = detection_curve(rows)
    md += ["\n## Detection curve: wrong files caught against the file's distance over the noise\n",
           "| method | distance / noise | fits | caught | rate |", "|---|---|---|---|---|"]
    for m, bins in curve.items():
        for lo, hi, fits, caught in bins:
            where = "noise-free" if not np.isfinite(hi) else f"{lo:.3g}–{hi:.3g}"
            md.append(f"| {m} | {where} | {fits} | {caught} | {caught / fits:.2f} |")
    try:
        plot_detection(curve, out / "detection_curve.png")
        md.append("\n![detection curve](detection_curve.png)")
    except Exception as exc:  # the tables are the result; a missing plot is not a failure
        print(f"(no plot: {exc})", file=sys.stderr)
    (out / "wrong_system.md").write_text("\n".join(md) + "\n")
    (out / "wrong_system.json").write_text(json.dumps({"records": rows}, default=float, indent=1))
    print("\n".join(md))


if __name__ == "__main__":
    main()
