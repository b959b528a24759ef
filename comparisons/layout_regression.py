"""Every built-in scenario × every method through ``ioc.fit``: S, R, K and the certificate's figures.

Run on two checkouts and compare, to show that a change of layout leaves the numbers alone::

    PYTHONPATH=/path/to/old python comparisons/layout_regression.py --out old.json
    python comparisons/layout_regression.py --out new.json
    python comparisons/layout_regression.py --compare old.json new.json

Each scenario is fitted on its noise-free data (seed 0) and on one dataset with 1 % noise (seed 1).
A fit that raises is recorded by its exception's type and message.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings

import numpy as np

FIGURES = ("gain_error", "gain_tolerance", "residual", "residual_tolerance")


def run(out: str, scenarios=None, methods=None) -> None:
    import ioc

    results = {"ioc": ioc.__file__}
    for name in scenarios or ioc.scenario_names():
        sc = ioc.get_scenario(name)
        for label, noise, seed in (("clean", 0.0, 0), ("noise1", 0.01, 1)):
            data = sc.dataset(seed=seed, noise=noise)
            for method in methods or ioc.method_names():
                key = f"{name}|{label}|{method}"
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        r = ioc.fit(data, method)
                    except Exception as e:  # noqa: BLE001 — a refusal is a result too
                        results[key] = {"error": f"{type(e).__name__}: {e}"}
                        print(f"{key}: {type(e).__name__}", file=sys.stderr, flush=True)
                        continue
                c = r.certificate
                entry = {"S": np.asarray(r.S).tolist(), "R": np.asarray(r.R).tolist(),
                         "K": None if r.K is None else np.asarray(r.K).tolist(),
                         "converged": bool(r.converged)}
                if c is not None:
                    entry.update({f: getattr(c, f) for f in FIGURES})
                    entry["passed"] = bool(c.passed)
                results[key] = entry
                print(f"{key}: ok", file=sys.stderr, flush=True)
    with open(out, "w") as f:
        json.dump(results, f, indent=1, default=float)


def _rel(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        return math.inf
    scale = max(np.max(np.abs(a), initial=0.0), np.max(np.abs(b), initial=0.0))
    if scale == 0.0:
        return 0.0
    return float(np.max(np.abs(a - b)) / scale)


def compare(old_path: str, new_path: str) -> float:
    old, new = json.load(open(old_path)), json.load(open(new_path))
    worst, worst_key = 0.0, None
    keys = sorted(k for k in old if k != "ioc")
    if set(keys) != {k for k in new if k != "ioc"}:
        print("the two runs have different cases")
    for k in keys:
        a, b = old[k], new.get(k)
        if b is None:
            print(f"{k}: missing")
            continue
        if "error" in a or "error" in b:
            if a.get("error") != b.get("error"):
                print(f"{k}: {a.get('error')!r} -> {b.get('error')!r}")
                worst = math.inf
            continue
        for field in ("S", "R", "K", *FIGURES):
            if a.get(field) is None and b.get(field) is None:
                continue
            if (a.get(field) is None) != (b.get(field) is None):
                change = math.inf
            else:
                change = _rel(a[field], b[field])
            if change > 1e-12:
                print(f"{k} {field}: relative change {change:.3g}")
            if change > worst:
                worst, worst_key = change, f"{k} {field}"
        for flag in ("converged", "passed"):
            if a.get(flag) != b.get(flag):
                print(f"{k} {flag}: {a.get(flag)} -> {b.get(flag)}")
                worst = math.inf
    n_err = sum(1 for k in keys if "error" in old[k])
    print(f"{len(keys)} cases ({n_err} refused in both); largest relative change {worst:.3g}"
          + (f" ({worst_key})" if worst_key else ""))
    return worst


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write this run's figures here")
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    ap.add_argument("--scenario", action="append")
    ap.add_argument("--method", action="append")
    args = ap.parse_args(argv)
    if args.compare:
        return 0 if compare(*args.compare) <= 1e-12 else 1
    run(args.out or "layout_regression.json", args.scenario, args.method)
    return 0


if __name__ == "__main__":
    sys.exit(main())
