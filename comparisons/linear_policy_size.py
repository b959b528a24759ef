"""Size and power of the certificate's linear-policy check, measured on the data alone (issue 28).

The check (:mod:`ioc.assess.certificate`, docs/design.md §4.5) regresses the expert's input ``u - v`` on
``[x, v, x∘x∘x]`` and tests the coefficients of ``v`` and ``x∘x∘x`` with the groups' sandwich, at its share
of the certificate's level. It reads nothing of the fit, so it is measured here without one: on the
well-specified datasets of ``comparisons/false_alarms.py`` (its dataset builder and its fractional grid over
``comparisons/generators.py``'s generators, noise kinds, plants and designs, noise 0.1 % and 1 %), and on
``comparisons/silent_wrong.py``'s misspecified experts (saturated, non-optimal, delay; the plants' own designs,
white noise at 0.1 % and 1 %).

For each dataset the check is computed as the certificate computes it: the figure, its deleted-group
replicates, its errors-in-variables allowance (the antithetic pair, ``EIV_MARGIN``) and its gate
(``GROSS`` times the pair's random part), both **as now** (the sandwich corrected by the design's working
model, :func:`ioc.assess.jackknife.sandwich_working_model`) and **plain** (the sandwich as it was before
that correction), side by side. Reported per noise kind, design, plant, generator and level: the count
failing at the share (``--share``, default 0.0025: the level 0.01 over the four figures of a fit without a
given system) against the binomial 99 % bound of that count, and the counts of p below 0.01 and 0.05
(the shape of the null distribution); on the misspecified experts, the detection rate. ``--verify K``
checks the first ``K`` datasets' p-values against ``ioc.fit(..., "oneshot")``'s certificate.

Usage::

    python comparisons/linear_policy_size.py --quick
    python comparisons/linear_policy_size.py [--seeds 15] [--detect-seeds 8] [--verify 3] [--out DIR]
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

import false_alarms as fa  # noqa: E402
import generators as gen  # noqa: E402

import ioc  # noqa: E402
from ioc.assess.certificate import EIV_MARGIN, GROSS, _specification  # noqa: E402
from ioc.assess.jackknife import (  # noqa: E402
    STEP,
    Deletions,
    group_blocks,
    influence_covariance,
    metric_size,
    quadratic_test,
    sandwich_working_model,
)
from ioc.methods import get_method, validate_options  # noqa: E402
from ioc.methods.problem import prepare  # noqa: E402
from ioc.statistics.blocks import BlockFactors  # noqa: E402

LEVELS = (1e-3, 1e-2)
PATTERNS = ("saturated", "nonoptimal", "delay")


def check(ds, share: float, seed: int = 0) -> dict | None:
    """The linear-policy check of ``ds``, as the certificate computes it, plain and corrected (None: no test)."""
    spec = get_method("oneshot")
    problem, _ = prepare(ds, spec, validate_options(spec, {}), None, seed=seed)
    st = problem.statistics()
    n, m = st.n, st.m
    if st.policy is None or st.policy_renoised is None:
        return None
    made = _specification(st.policy, n, n + m, m)
    if made is None:
        return None
    beta, metric = made[0], made[1]
    index, stratum = group_blocks(st)
    runs = Deletions(st, ("policy",), groups=index).every(index, 1.0 - STEP)
    reps = np.array([(_specification(r.policy, n, n + m, m)[0] - beta) / STEP for r in runs])
    pair = [_specification(BlockFactors(st.policy.blocks, getattr(st, f"policy_{sign}"), st.policy.rows),
                           n, n + m, m)[0] for sign in ("renoised", "antithetic")]
    bias = EIV_MARGIN * (0.5 * (pair[0] + pair[1]) - beta)
    cov, df = influence_covariance(reps, stratum)
    design = sandwich_working_model(st.policy, index, stratum, n, n + m)
    plain = quadratic_test(beta, cov, df, share, metric, bias)
    now = plain if design is None else quadratic_test(beta, cov / design[0], df, share, metric, bias, 0.0, design[1])
    gate = GROSS * metric_size(0.5 * (pair[0] - pair[1]), metric) + plain.bias
    return {"p_plain": plain.p_value, "p": now.p_value,
            "fail_plain": bool(plain.value > min(plain.tolerance, gate)),
            "fail": bool(now.value > min(now.tolerance, gate)), "gated": bool(plain.value > gate),
            "kappa": None if design is None else design[0], "nu": None if design is None else design[1],
            "nu_groups": float(df * plain.dof)}


def _bound(count: int, share: float) -> int:
    from scipy.stats import binom

    return int(binom.ppf(0.99, count, share))


def _table(rows, keys, share, detect=False):
    cells = defaultdict(list)
    for r in rows:
        cells[tuple(r["case"][k] for k in keys)].append(r)
    head = ["/".join(keys), "datasets"]
    if detect:
        head += ["detected (plain)", "detected (now)"]
    else:
        head += ["fail plain", "fail now", "99 % bound", "p<0.01 plain → now", "p<0.05 plain → now"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k, v in sorted(cells.items(), key=lambda kv: str(kv[0])):
        n = len(v)
        cols = ["/".join(map(str, k)), str(n)]
        fp, fn = sum(r["fail_plain"] for r in v), sum(r["fail"] for r in v)
        if detect:
            cols += [f"{fp}/{n}", f"{fn}/{n}"]
        else:
            cols += [str(fp), str(fn), str(_bound(n, share)),
                     f"{sum(r['p_plain'] < 0.01 for r in v)} → {sum(r['p'] < 0.01 for r in v)}",
                     f"{sum(r['p_plain'] < 0.05 for r in v)} → {sum(r['p'] < 0.05 for r in v)}"]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, two generators, one detection seed")
    ap.add_argument("--seeds", type=int, default=15, help="seeds of false_alarms.py's grid (default 15: 1050 "
                                                           "datasets, 210 per noise kind)")
    ap.add_argument("--detect-seeds", type=int, default=8)
    ap.add_argument("--share", type=float, default=0.0025)
    ap.add_argument("--verify", type=int, default=0, help="check the first K p-values against ioc.fit's")
    ap.add_argument("--out", default="results/linear_policy_size")
    args = ap.parse_args(argv)
    generators = gen.GENERATORS
    seeds, dseeds = range(args.seeds), range(args.detect_seeds)
    if args.quick:
        seeds, dseeds, generators = range(1), range(1), ("ioc-sim", "scipy-ivp")
    clean = fa.clean_cases(seeds, ["oneshot"], generators, gen.NOISE_KINDS, LEVELS)
    detect = [{"block": "detect", "gen": "rk4/ioc-sim", "plant": p, "design": "own", "kind": pat, "level": lv,
               "seed": s} for s in dseeds for pat in PATTERNS for lv in LEVELS for p in gen.PLANTS]
    records, start = [], time.perf_counter()
    for i, case in enumerate(clean + detect):
        ds, _, p = fa._data(case["block"], case["gen"], case["plant"], case["design"], case["kind"], case["level"],
                            case["seed"])
        rec = check(ds, args.share, case["seed"])
        if rec is None:
            continue
        rec.update(case=case, plant_name=p.name)
        if i < args.verify:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cert = ioc.fit(ds, "oneshot", seed=case["seed"]).certificate
            rec["p_fit"] = cert.p_values.get("linear-policy")
            assert rec["p_fit"] is not None and np.isclose(rec["p_fit"], rec["p"], rtol=1e-6, atol=1e-12), rec
        records.append(rec)
        if i % 50 == 0:
            print(f"{i}/{len(clean) + len(detect)} {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
    ok = [r for r in records if r["case"]["block"] == "clean"]
    bad = [r for r in records if r["case"]["block"] == "detect"]
    md = [f"# The linear-policy check: size at share {args.share} and detection", "",
          f"{len(ok)} well-specified datasets ({len(seeds)} seeds of false_alarms.py's grid), {len(bad)} "
          f"misspecified ({len(dseeds)} seeds); 'plain': the sandwich without the design's correction; 'now': "
          f"as the certificate computes it. {time.perf_counter() - start:.0f} s.", ""]
    for keys in (("kind",), ("design",), ("plant",), ("gen",), ("level",), ("kind", "design")):
        md += [f"## Well-specified, by {' × '.join(keys)}", "", _table(ok, keys, args.share), ""]
    md += ["## Well-specified, all", "", _table([dict(r, case=dict(r["case"], all="all")) for r in ok], ("all",),
                                                 args.share), ""]
    md += ["## Misspecified: detection (refused by the check or its gate)", "",
           _table(bad, ("kind", "plant", "level"), args.share, detect=True), ""]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "linear_policy_size.md").write_text("\n".join(md))
    (out / "linear_policy_size.json").write_text(json.dumps({"argv": sys.argv[1:] if argv is None else argv,
                                                             "records": records}, indent=1, default=float))
    print("\n".join(md))


if __name__ == "__main__":
    main()
