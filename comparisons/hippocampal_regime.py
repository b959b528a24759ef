"""The hippocampal method in the paper's own regime (issue 12).

    python comparisons/hippocampal_regime.py [--quick] [--jobs 2] [--out results/hippocampal_regime]

Draws ``random_scenario(n, m, seed, utility="expert")`` — utility measured only on the pure expert
trajectory, as in the paper — for n 2–8, m 1–3, stable and unstable plants (odd seeds have a
singular S), plus the ``cartpole-textbook`` (Q = diag(1, 0, 1, 0), R = 1) and ``aircraft-pitch``
(Q = 2C'C, R = 1) scenarios, all noise-free. Each draw is fitted by ``oneshot`` (the reference),
the robust mode (the default, ``alpha="auto"``) and the paper's fixed step (``alpha=0.5``). Errors are
relative, on ``S / tr R`` and ``R / tr R``.

Table 1 counts, per method: draws, recovered (S and R to 1e-5), refused (an ioc error), and the
episodes and seconds (median, worst) of the recovered fits; the acceptance check is that the
robust mode recovers every draw that oneshot recovers to 1e-6. Table 2 is the median relative
error of S at 1 % noise (``scenario.dataset(seed, noise=0.01)``) for oneshot and the robust mode.

Episode budget 5000 (the default). Writes ``hippocampal_regime.md`` and ``.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import ioc
from ioc.core.linalg import relative_error
from ioc.data.scenarios import random_scenario

METHODS = {"oneshot": ("oneshot", {}), "robust": ("hippocampal", {}), "paper α=0.5": ("hippocampal", {"alpha": 0.5})}
RECOVERED = 1e-5
ONESHOT_EXACT = 1e-6
#: 1 % noise: a draw counts as determined by its data when oneshot's certificate precision of S is at most this.
DETERMINED = 0.1


def draws(count: int):
    """``count`` draws cycling through n = 2..8, m = 1..3 (m < n), stable and unstable."""
    out, k = [], 0
    while len(out) < count:
        n, m = 2 + k % 7, 1 + (k // 7) % 3
        if m < n:
            out.append(("random", n, m, k, bool(k % 4 < 2)))
        k += 1
    return out + [("cartpole-textbook",), ("aircraft-pitch",)]


def scenario(spec):
    if spec[0] == "random":
        _, n, m, seed, unstable = spec
        return random_scenario(n, m, seed, utility="expert", unstable=unstable)
    return ioc.get_scenario(spec[0])


def _errors(res, truth):
    tS, tR = truth["S"] / np.trace(truth["R"]), truth["R"] / np.trace(truth["R"])
    return (relative_error(res.S / np.trace(res.R), tS), relative_error(res.R / np.trace(res.R), tR))


def run_one(args):
    spec, noise = args
    sc = scenario(spec)
    ds, truth = sc.dataset(0, noise=noise), sc.truth()
    row = {"name": sc.name, "n": sc.system.n, "m": sc.system.m, "noise": noise}
    for label, (method, opts) in METHODS.items():
        if noise and label not in ("oneshot", "robust"):
            continue
        t0 = time.perf_counter()
        try:
            res = ioc.fit(ds, method, **opts)
            eS, eR = _errors(res, truth)
            cert = res.certificate
            row[label] = {"ok": bool(res.converged), "error_S": eS, "error_R": eR,
                          "episodes": res.iterations, "seconds": time.perf_counter() - t0,
                          "verified": res.diagnostics.get("verified_start"),
                          "certified": None if cert is None else bool(cert.passed),
                          "precision_S": None if cert is None else float(cert.precision.get("S", np.nan))}
        except ioc.IOCError as exc:
            row[label] = {"ok": False, "refused": type(exc).__name__, "message": str(exc)[:300],
                          "seconds": time.perf_counter() - t0}
    return row


def _stat(values, fmt):
    if not values:
        return "-"
    return f"{format(float(np.median(values)), fmt)} / {format(float(np.max(values)), fmt)}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="12 draws instead of 42")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="results/hippocampal_regime")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = draws(12 if a.quick else 42)
    noisy_specs = specs[::3] if a.quick else specs[::2]
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(ex.map(run_one, [(s, 0.0) for s in specs]))
        noisy = list(ex.map(run_one, [(s, 0.01) for s in noisy_specs]))

    md = ["# Hippocampal method in the paper's regime (utility on the expert trajectory only)", "",
          f"{len(rows)} noise-free draws (random n 2–8, m 1–3, stable and unstable, odd seeds singular S; "
          "cartpole-textbook, aircraft-pitch). Recovered: S and R to "
          f"{RECOVERED:g} relative (normalised by tr R). Episodes and seconds over recovered fits (median / worst).",
          "", "| method | draws | recovered | refused | not recovered | episodes | seconds |",
          "|---|---|---|---|---|---|---|"]
    summary = {}
    for label in METHODS:
        fits = [r[label] for r in rows]
        rec = [f for f in fits if f.get("error_S", np.inf) <= RECOVERED and f.get("error_R", np.inf) <= RECOVERED]
        refused = sum("refused" in f for f in fits)
        eps = [f["episodes"] for f in rec if f.get("episodes") is not None]
        secs = [f["seconds"] for f in rec]
        summary[label] = {"draws": len(fits), "recovered": len(rec), "refused": refused}
        md.append(f"| {label} | {len(fits)} | {len(rec)} | {refused} | {len(fits) - len(rec) - refused} | "
                  f"{_stat(eps, '.0f')} | {_stat(secs, '.2f')} |")
    exact = [r for r in rows if r["oneshot"].get("error_S", np.inf) <= ONESHOT_EXACT
             and r["oneshot"].get("error_R", np.inf) <= ONESHOT_EXACT]
    missed = [r["name"] for r in exact if not (r["robust"].get("error_S", np.inf) <= RECOVERED
                                               and r["robust"].get("error_R", np.inf) <= RECOVERED)]
    md += ["", f"Acceptance: oneshot recovers {len(exact)} draws to {ONESHOT_EXACT:g}; the robust mode recovers "
           f"{len(exact) - len(missed)} of them to {RECOVERED:g}" + (f" (missed: {', '.join(missed)})" if missed
                                                                      else " (all)") + ".", ""]
    verified = sum(bool(r["robust"].get("verified")) for r in rows)
    failed_cert = [r["name"] for r in rows if r["robust"].get("certified") is False]
    md += [f"Robust mode: {verified} fits returned the verified start (oneshot's least squares, a fixed point of the "
           "episode map to the quadrature's resolution), the others Newton's fixed point. Robust fits returned "
           "with a failed certificate check: "
           f"{len(failed_cert)}" + (f" ({', '.join(failed_cert)})" if failed_cert else "") + ".", ""]
    md += ["## Per draw (noise-free)", "", "| draw | n | m | " + " | ".join(f"{k} err S" for k in METHODS) + " |",
           "|---|---|---|" + "---|" * len(METHODS)]
    for r in rows:
        cells = [r[k].get("refused", "") and "refused" or f"{r[k]['error_S']:.1e}" for k in METHODS]
        md.append(f"| {r['name']} | {r['n']} | {r['m']} | " + " | ".join(cells) + " |")
    # 1 % noise
    eo = [r["oneshot"]["error_S"] for r in noisy if "error_S" in r["oneshot"]]
    er = [r["robust"]["error_S"] for r in noisy if "error_S" in r["robust"]]
    ref_o = sum("refused" in r["oneshot"] for r in noisy)
    ref_r = sum("refused" in r["robust"] for r in noisy)
    both = [(r["oneshot"]["error_S"], r["robust"]["error_S"]) for r in noisy
            if "error_S" in r["oneshot"] and "error_S" in r["robust"]]
    ratio = (np.median([b for _, b in both]) / np.median([a_ for a_, _ in both])) if both else None
    # the draws the noisy data determine, by the data alone: oneshot's certificate precision of S (a refit on
    # re-noised data) at most DETERMINED
    det = [r for r in noisy if (r["oneshot"].get("precision_S") or np.inf) <= DETERMINED]
    det_o = [r["oneshot"]["error_S"] for r in det]
    det_r = [r["robust"]["error_S"] for r in det if "error_S" in r["robust"]]
    det_ratio = (np.median(det_r) / np.median(det_o)) if det_o and det_r else None
    md += ["", f"## 1 % noise ({len(noisy)} draws, seed 0)", "",
           "| method | fitted | refused | median rel. error of S |", "|---|---|---|---|",
           f"| oneshot | {len(eo)} | {ref_o} | {np.median(eo) if eo else float('nan'):.2e} |",
           f"| robust | {len(er)} | {ref_r} | {np.median(er) if er else float('nan'):.2e} |", "",
           f"On the {len(both)} draws both fit: median ratio robust / oneshot = "
           + ("-" if ratio is None else f"{ratio:.2f}") + " (goal <= 1.5).", "",
           f"Draws the noisy data determine (oneshot's certificate precision of S <= {DETERMINED:g}): {len(det)}; "
           f"oneshot median S error {np.median(det_o) if det_o else float('nan'):.2e}, robust fitted {len(det_r)} "
           f"with median {np.median(det_r) if det_r else float('nan'):.2e}, refused {len(det) - len(det_r)}; ratio "
           + ("-" if det_ratio is None else f"{det_ratio:.2f}") + ".", "",
           "| draw (1 % noise) | oneshot err S | oneshot precision S | robust err S | robust certified |",
           "|---|---|---|---|---|"]
    for r in noisy:
        o_, b_ = r["oneshot"], r["robust"]
        md.append(f"| {r['name']} | {o_.get('error_S', o_.get('refused'))} | {o_.get('precision_S')} | "
                  f"{b_.get('error_S', b_.get('refused'))} | {b_.get('certified')} |")
    md.append("")
    text = "\n".join(md) + "\n"
    print(text)
    from ioc.io import write_json

    (out / "hippocampal_regime.md").write_text(text)
    write_json({"noise_free": rows, "noisy": noisy, "summary": summary, "missed": missed,
                "noise_ratio": ratio, "noise_ratio_determined": det_ratio}, out / "hippocampal_regime.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
