"""Every method at 1 % noise on three published systems, beside the Cramér–Rao bound (issue 30, "Under noise").

The cases and their data come from ``tests/published_cases_test.py`` (the plants and costs from their
sources; the expert simulated by python-control's ``lqr``/``dlqr`` and ``forced_response``, independent
of ``ioc.simulate``; one pure expert and two probed trajectories, utility on every sample):

- CAREX #1 (Benner, Laub & Mehrmann 1995; continuous, n = 2, m = 1);
- the Altair Compose ``lqr`` example 1 (continuous, n = 2, m = 1, a singular ``Q`` and a zero gain entry);
- DAREX #5 (the same benchmark collection as CAREX; discrete, n = 2, m = 1, 60 steps);
- Jiang & Jiang 2012's diesel engine (continuous, n = 6, m = 2; ``--cases diesel``: not in the default
  set, since at 1 % noise its design leaves the cost undetermined — the bound is many times the cost —
  and mle takes minutes a fit there).

White noise of ``--level`` times each channel's RMS is added to the states, the inputs and the
utility (the probe ``v`` exact), seeded per case, level and seed (``comparisons/generators.py``'s
``rng_for``). Each method is fitted with the known system (the model-free ones ignore it but for
their certificate); its error is ``max(‖Ŝ - S‖/‖S‖, ‖R̂ - R‖/‖R‖)`` against the published cost.
Per case and method the table gives the median error over the seeds and what came back (certified,
flagged: a failed certificate, or refused). Beside it, :func:`ioc.crlb` at the truth with the noise
level given: ``‖S_std‖/‖S‖`` with the system known (the bound for sdp, trajectory and mle) and with
``A, B`` unknown (for the model-free methods, which do not use the system).

Usage::

    python comparisons/published_noise.py [--seeds 5] [--level 0.01] [--methods LIST] [--cases LIST] [--out DIR]

writes ``OUT/published_noise.md`` and ``OUT/published_noise.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import generators as gen  # noqa: E402
import published_cases_test as published  # noqa: E402

import ioc  # noqa: E402

CASES = {"carex1": published.CAREX1, "altair1": published.ALTAIR1, "darex5": published.DAREX5,
         "diesel": published.DIESEL}
DEFAULT_CASES = ("carex1", "altair1", "darex5")
METHODS = ("oneshot", "sdp", "utility-ls", "trajectory", "hippocampal", "mle")
MODEL_FREE = ("oneshot", "utility-ls", "hippocampal")


def noisy(case: str, level: float, seed: int) -> ioc.Dataset:
    """The case's data (utility everywhere) with white noise at ``level`` of each channel's RMS."""
    ds = published.data(CASES[case], "all")
    trajs = [(tr.t, tr.X, tr.U, tr.V, tr.xi) for tr in ds]
    trajs = gen.add_noise(trajs, "white", level, gen.rng_for("published-noise", case, level, seed))
    return ioc.Dataset(tuple(ioc.Trajectory(t, X, U, V, xi, name=f"t{i}") for i, (t, X, U, V, xi) in enumerate(trajs)),
                       dt=ds.dt)


def truth(case: str):
    A, B, Q, R, dt = published.arrays(CASES[case])
    return ioc.LinearSystem(A, B, dt), Q, R


def run(case: str, method: str, level: float, seed: int) -> dict:
    system, Q, R = truth(case)
    ds = noisy(case, level, seed)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            r = ioc.fit(ds, method, system=system, seed=seed)
        except ioc.IOCError as exc:
            return {"outcome": "refused", "why": " ".join(str(exc).split())[:160], "exit": exc.exit_code,
                    "seconds": time.perf_counter() - start}
    err = max(np.linalg.norm(r.S - Q) / np.linalg.norm(Q), np.linalg.norm(r.R - R) / np.linalg.norm(R))
    return {"outcome": "certified" if r.success else "flagged", "error": float(err),
            "precision": max(r.certificate.precision.values(), default=None) if r.certificate else None,
            "seconds": time.perf_counter() - start}


def bound(case: str, level: float, known: bool) -> float | None:
    """``‖S_std‖/‖S‖`` of the Cramér–Rao bound at the truth (seed 0's design; the noise level given)."""
    system, Q, R = truth(case)
    try:
        b = ioc.crlb(noisy(case, level, 0), system if known else None, (Q, R), noise=level)
    except ioc.IOCError as exc:
        print(f"(no bound for {case}, system {'known' if known else 'unknown'}: {exc})", file=sys.stderr)
        return None
    return float(np.linalg.norm(b["S_std"]) / np.linalg.norm(Q))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES))
    ap.add_argument("--out", default="results/published_noise")
    args = ap.parse_args(argv)
    methods, cases = args.methods.split(","), args.cases.split(",")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    rows, bounds = [], {}
    for case in cases:
        bounds[case] = {"known": bound(case, args.level, True), "unknown": bound(case, args.level, False)}
        for method in methods:
            for seed in range(args.seeds):
                rec = dict(case=case, method=method, seed=seed, **run(case, method, args.level, seed))
                rows.append(rec)
                print(json.dumps(rec), flush=True)
    md = [f"# Every method at {100 * args.level:g} % noise on published systems\n",
          f"`python comparisons/published_noise.py {' '.join(argv if argv is not None else sys.argv[1:])}` — "
          f"{len(rows)} fits, {time.time() - t0:.0f} s wall. Error: `max(‖Ŝ − S‖/‖S‖, ‖R̂ − R‖/‖R‖)`, the "
          "median over the seeds of the answered fits (certified or flagged); CRLB: `‖S_std‖/‖S‖` of "
          "`ioc.crlb` at the truth, with the system known (sdp, trajectory, mle) and unknown (oneshot, "
          "utility-ls, hippocampal).\n",
          "| case | method | median error | CRLB (its column) | error / CRLB | certified | flagged | refused | "
          "median s |", "|---|---|---|---|---|---|---|---|---|"]
    for case in cases:
        for method in methods:
            mine = [r for r in rows if r["case"] == case and r["method"] == method]
            errs = [r["error"] for r in mine if "error" in r]
            b = bounds[case]["unknown" if method in MODEL_FREE else "known"]
            med = float(np.median(errs)) if errs else None
            count = {k: sum(r["outcome"] == k for r in mine) for k in ("certified", "flagged", "refused")}
            md.append(f"| {case} | {method} | {f'{med:.2g}' if med is not None else '—'} | "
                      f"{f'{b:.2g}' if b else '—'} | {f'{med / b:.2g}' if med is not None and b else '—'} | "
                      f"{count['certified']} | {count['flagged']} | {count['refused']} | "
                      f"{np.median([r['seconds'] for r in mine]):.2g} |")
    refusals = sorted({(r["case"], r["method"], r["why"]) for r in rows if r["outcome"] == "refused"})
    if refusals:
        md += ["\nRefusals:\n"] + [f"- {c} / {m}: {why}" for c, m, why in refusals]
    (out / "published_noise.md").write_text("\n".join(md) + "\n")
    (out / "published_noise.json").write_text(json.dumps({"records": rows, "bounds": bounds}, indent=1))
    print("\n".join(md))


if __name__ == "__main__":
    main()
