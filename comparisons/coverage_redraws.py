"""Coverage of the 95 % intervals on fixed designs redrawn: per method × noise kind × entry group.

The sweep of ``comparisons/false_alarms.py --uncertainty`` puts about 21 datasets in a cell, each a
new design with one noise draw, and the misses cluster within a dataset, so a cell's coverage there
is known to about ±0.03. Here each cell (method × noise kind) keeps its designs fixed and redraws
the noise ``--draws`` times at ``--level`` (1 % by default):

- ``--grid sweep`` (default): the cell's own noise-free designs in ``false_alarms.py --seeds
  --seeds`` (generator, plant, design and seed rotate as there: 21 designs at 3 seeds), so that the
  population of designs is the sweep's; 21 × 4 draws = 84 fits, about 700 entries, per cell;
- ``--grid fixed``: the first ``--designs`` of :data:`DESIGNS`, for the spread of one design over
  many draws.

Per cell and entry group (S's diagonal, S's off-diagonal, R) it reports

- ``coverage``: the share of entries whose 95 % interval (``S_lower``, ``S_upper`` as returned) holds
  the truth;
- ``median |z|``: the median of ``|estimate - truth| / std`` (a standard normal gives 0.67);
- ``std / spread``: the stated standard error against the spread of a design's estimates over its
  draws (the sampling error the std estimates): ``1 / sqrt(mean(v / s²))`` over the entries, ``v``
  an entry's variance over the draws of its design and ``s²`` the mean of its stated variances there;
- ``bias / spread``: the mean error over a design's draws ÷ their spread, the median of its absolute
  value over the entries (an unbiased estimate gives the median of ``|t_{D-1}|/√D``: 0.38 at
  ``D = 4`` draws, 0.14 at 24);
- ``coverage, normal``: the coverage the same standard errors give with the normal quantile (the
  intervals take Student's t at each entry's degrees of freedom where the sandwich has them);
- ``dof stated`` (median of the entries' Student's t degrees of freedom) against ``dof seen``: those of
  the variance estimate's own spread over the draws, ``2 mean(V)² / var(V)`` with ``V = std²``.

``std / spread`` near 1 with a low coverage points at the quantile or at a bias, and a low
``std / spread`` at the sandwich itself; its group split says where the width is put.

``--without-bias`` adds the same table with the certificate's bias part taken out of every fit's ``std``
(:func:`without_bias`: ``sqrt(std² - bias²)`` at the same quantile), so that one run measures a method's
intervals with and without the bias term on the same fits.

Usage::

    python comparisons/coverage_redraws.py --quick
    python comparisons/coverage_redraws.py [--methods LIST] [--kinds LIST] [--cells METHOD:KIND,...]
        [--grid sweep|fixed] [--seeds S] [--designs N] [--draws R] [--level L] [--no-certify] [--without-bias]
        [--jobs J] [--out DIR]

writes ``OUT/coverage.md`` (the table) and ``OUT/runs.jsonl`` (one line per fit, appended as it
finishes; a rerun with the same ``--out`` reuses the fits it finds there; each fit's record holds its
certificate's verdict, ``passed``, so that two trees' verdicts on the same redraws can be compared,
and the bias part of its ``std``, ``bias``). Every draw is seeded by
its parameters (``generators.rng_for``), so the records repeat in any order or process.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

import ioc  # noqa: E402

METHODS = ("oneshot", "utility-ls", "hippocampal", "trajectory")
MODEL_BASED = ("sdp", "trajectory")
#: Fixed noise-free designs ``(generator, plant, design, seed)``: continuous and digital, smooth and held
#: inputs, the three plants and the three designs of ``comparisons/generators.py``.
DESIGNS = (("ioc-sim", "f16", "three-short", 0), ("pc-foh-fine", "two-mass", "own", 1),
           ("digital", "random", "long", 0), ("scipy-zoh", "two-mass", "three-short", 2),
           ("scipy-ivp", "f16", "long", 1), ("pc-foh-sample", "random", "own", 3))
GROUPS = ("S diagonal", "S off-diagonal", "R")
Z95 = 1.959963984540054


@lru_cache(maxsize=4)
def _clean(generator, plant, design, seed):
    p = gen.plant(plant, seed)
    trajs, dt = gen.clean_data(generator, p, design, seed)
    if dt is None:
        system = p.system
    else:
        Ad, Bd, _ = gen.discrete_plant(p)
        system = ioc.LinearSystem(Ad, Bd, dt)
    return trajs, dt, system, p


def entry_groups(n: int, m: int) -> np.ndarray:
    """The group (index into :data:`GROUPS`) of each distinct entry ``[S[triu], R[triu]]``."""
    i, j = np.triu_indices(n)
    return np.r_[np.where(i == j, 0, 1), np.full(m * (m + 1) // 2, 2)]


def run_one(case: dict) -> dict:
    """One redraw of one fixed design, fitted with its uncertainty (module level: workers import it)."""
    design = tuple(case["design"])
    trajs, dt, system, p = _clean(*design)
    rng = gen.rng_for("redraw", *design, case["kind"], case["level"], case["draw"])
    ds = gen.to_dataset(gen.add_noise(trajs, case["kind"], case["level"], rng), dt)
    rec = dict(case)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = ioc.fit(ds, case["method"], system=system if case["method"] in MODEL_BASED else None,
                        certify=case.get("certify", True), uncertainty="auto", seed=case["draw"])
    except ioc.IOCError as exc:
        rec["refused"] = " ".join(str(exc).split())[:200]
        return rec
    u = r.uncertainty
    if u is None:
        rec["refused"] = next((w for w in r.warnings if "uncertainty" in w), "no uncertainty")[:200]
        return rec
    iu, ju = np.triu_indices(p.n), np.triu_indices(p.m)

    def flat(key):
        S, R = u.get(f"S_{key}"), u.get(f"R_{key}")
        return None if S is None else np.r_[np.asarray(S)[iu], np.asarray(R)[ju]].tolist()

    truth = np.r_[p.S[iu], p.R[ju]]
    cert = r.certificate
    rec.update(passed=None if cert is None else bool(cert.passed), bias=flat("bias"))
    rec.update(estimate=np.r_[r.S[iu], r.R[ju]].tolist(), truth=truth.tolist(), std=flat("std"), dof=flat("dof"),
               lower=flat("lower"), upper=flat("upper"), group=entry_groups(p.n, p.m).tolist(),
               unc_method=u["method"])
    return rec


def sweep_designs(kind: str, seeds: int) -> list:
    """The noise-free designs ``(generator, plant, design, seed)`` of ``false_alarms.py``'s cell of ``kind`` at 1 %."""
    import false_alarms

    found = false_alarms.clean_cases(range(seeds), ["oneshot"], gen.GENERATORS, gen.NOISE_KINDS, [0.01])
    return [(c["gen"], c["plant"], c["design"], c["seed"]) for c in found if c["kind"] == kind]


def cases(methods, kinds, designs, draws, level, cells=None):
    """Every (method, kind, design, draw) to fit, design by design; ``cells`` (``{(method, kind)}``) keeps those only.

    ``designs``: a list of designs, or a function of the kind giving its list.
    """
    out = []
    for k in kinds:
        for d in (designs(k) if callable(designs) else designs):
            out += [{"method": m, "kind": k, "design": list(d), "draw": s, "level": level}
                    for m in methods if cells is None or (m, k) in cells for s in range(draws)]
    return out


def run_design(group: list) -> list:
    """:func:`run_one` of each case of one design (one task: its noise-free data are simulated once)."""
    return [run_one(c) for c in group]


def without_bias(rec: dict) -> dict:
    """``rec`` with the certificate's bias part taken out of its ``std`` and intervals (a copy; as is without one).

    The stated ``std`` is ``sqrt(spread² + bias²)`` and the interval ``estimate ± q·std``: the spread part
    alone, ``sqrt(std² - bias²)``, at the same quantile ``q`` (Student's t at the entry's dof, else the
    normal one) is what the fit states without the bias term.
    """
    if "estimate" not in rec or rec.get("bias") is None:
        return rec
    from ioc.core.distributions import student_quantile

    est, std, bias = (np.asarray(rec[k], float) for k in ("estimate", "std", "bias"))
    dof = np.array([np.nan if d is None else d for d in (rec.get("dof") or [None] * est.size)], float)
    q = np.where(np.isfinite(dof), student_quantile(0.975, np.where(np.isfinite(dof), dof, 1.0)), Z95)
    spread = np.sqrt(np.clip(np.square(std) - np.square(bias), 0.0, None))
    return {**rec, "std": spread.tolist(), "lower": (est - q * spread).tolist(), "upper": (est + q * spread).tolist(),
            "bias": None}


def _key(c):
    return (c["method"], c["kind"], tuple(c["design"]), c["draw"], c["level"])


def cell_summary(records) -> dict:
    """Per entry group and pooled: coverage, normal-quantile coverage, median |z|, std/spread, |bias|/spread."""
    ok = [r for r in records if "estimate" in r]
    out = {"fits": len(records), "refused": len(records) - len(ok)}
    if not ok:
        return out
    cols = {}
    for name in ("estimate", "truth", "std", "lower", "upper", "group", "dof"):
        cols[name] = np.concatenate([np.asarray(r[name] if r[name] is not None else [np.nan] * len(r["estimate"]),
                                                float) for r in ok])
    covered = (cols["lower"] <= cols["truth"]) & (cols["truth"] <= cols["upper"])
    err = cols["estimate"] - cols["truth"]
    z = np.abs(err) / np.where(cols["std"] > 0, cols["std"], np.nan)
    # per design and entry: stated std against the spread over its draws
    ratio, bias, seen = np.full(err.size, np.nan), np.full(err.size, np.nan), np.full(err.size, np.nan)
    starts = np.cumsum([0] + [len(r["estimate"]) for r in ok])
    by_design = {}
    for i, r in enumerate(ok):
        by_design.setdefault(tuple(r["design"]), []).append(i)
    for idx in by_design.values():
        if len(idx) < 3:
            continue
        rows = np.array([np.arange(starts[i], starts[i + 1]) for i in idx])  # draws × entries
        spread = np.std(err[rows], axis=0, ddof=1)
        ratio[rows] = np.square(spread) / np.mean(np.square(cols["std"][rows]), axis=0)  # v / s²
        bias[rows] = np.abs(np.mean(err[rows], axis=0)) / spread
        V = np.square(cols["std"][rows])
        seen[rows] = 2 * np.square(np.mean(V, axis=0)) / np.var(V, axis=0, ddof=1)
    for g, name in enumerate(GROUPS + ("all",)):
        sel = cols["group"] == g if g < len(GROUPS) else np.ones(err.size, bool)
        if not sel.any():
            continue
        out[name] = {"entries": int(sel.sum()), "coverage": float(np.mean(covered[sel])),
                     "normal": float(np.mean(z[sel] <= Z95)), "median_z": float(np.nanmedian(z[sel])),
                     "std_spread": float(1.0 / np.sqrt(np.nanmean(ratio[sel]))),
                     "bias_spread": float(np.nanmedian(bias[sel])),
                     "dof": float(np.nanmedian(cols["dof"][sel])) if np.isfinite(cols["dof"][sel]).any() else np.nan,
                     "dof_seen": float(np.nanmedian(seen[sel]))}
    return out


def table(records, methods, kinds) -> str:
    lines = ["| method | kind | fits | refused | group | entries | coverage | median abs(z) | std / spread "
             "| bias / spread | coverage, normal | dof stated | dof seen |", "|---" * 13 + "|"]
    for m in methods:
        for k in kinds:
            mine = [r for r in records if r["method"] == m and r["kind"] == k]
            if not mine:
                continue
            s = cell_summary(mine)
            for name in ("all",) + GROUPS:
                if name not in s:
                    continue
                c = s[name]
                flag = "**" if name == "all" and not (0.92 <= c["coverage"] <= 0.97) else ""
                lines.append(f"| {m} | {k} | {s['fits']} | {s['refused']} | {name} | {c['entries']} | "
                             f"{flag}{c['coverage']:.3f}{flag} | {c['median_z']:.2f} | {c['std_spread']:.2f} | "
                             f"{c['bias_spread']:.2f} | {c['normal']:.3f} | {c['dof']:.1f} | {c['dof_seen']:.1f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--kinds", default=",".join(gen.NOISE_KINDS))
    ap.add_argument("--cells", default=None, help="METHOD:KIND,... (only these cells)")
    ap.add_argument("--grid", default="sweep", choices=("sweep", "fixed"))
    ap.add_argument("--seeds", type=int, default=3, help="--grid sweep: the seeds of false_alarms.py's grid")
    ap.add_argument("--designs", type=int, default=3, help=f"--grid fixed: how many of the {len(DESIGNS)} designs")
    ap.add_argument("--draws", type=int, default=None, help="noise draws per design (default 4 sweep, 24 fixed)")
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="results/coverage_redraws")
    ap.add_argument("--no-certify", action="store_true",
                    help="fit without the certificate (faster; the intervals then hold no bias estimate)")
    ap.add_argument("--without-bias", action="store_true",
                    help="also the table with the bias part taken out of each fit's std (the same fits)")
    ap.add_argument("--quick", action="store_true", help="oneshot and utility-ls, white and AR(1), 1 design × 8")
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    kinds = [k for k in args.kinds.split(",") if k]
    if args.grid == "sweep":
        designs, draws = (lambda k: sweep_designs(k, args.seeds)), args.draws or 4
    else:
        designs, draws = DESIGNS[:args.designs], args.draws or 24
    cells = None
    if args.cells:
        cells = {tuple(c.split(":")) for c in args.cells.split(",") if c}
        methods = [m for m in methods if any(c[0] == m for c in cells)]
        kinds = [k for k in kinds if any(c[1] == k for c in cells)]
    if args.quick:
        methods, kinds, designs, draws = ["oneshot", "utility-ls"], ["white", "ar1"], DESIGNS[:1], 8
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    records = [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
    wanted = cases(methods, kinds, designs, draws, args.level, cells)
    for c in wanted if args.no_certify else ():
        c["certify"] = False
    done = {_key(r) for r in records}
    todo = [c for c in wanted if _key(c) not in done]
    print(f"{len(todo)} fits to run ({len(wanted) - len(todo)} logged)", file=sys.stderr)
    with log.open("a") as fh:
        if args.jobs > 1:
            import os

            from joblib import Parallel, delayed

            # the workers import this module by name (its cache does not pickle from __main__)
            here = str(Path(__file__).resolve().parent)
            os.environ["PYTHONPATH"] = os.pathsep.join([here] + [p for p in [os.environ.get("PYTHONPATH")] if p])
            import coverage_redraws

            groups = {}
            for c in todo:
                groups.setdefault(tuple(c["design"]), []).append(c)
            results = Parallel(n_jobs=args.jobs, batch_size=1, return_as="generator")(
                delayed(coverage_redraws.run_design)(g) for g in groups.values())
        else:
            results = ([run_one(c)] for c in todo)
        for done_group in results:
            for rec in done_group:
                fh.write(json.dumps(rec) + "\n")
                records.append(rec)
            fh.flush()
    keys = {_key(c) for c in wanted}
    mine = [r for r in records if _key(r) in keys]
    text = table(mine, methods, kinds)
    if args.without_bias:
        stripped = [without_bias(r) for r in mine]
        text += "\n\nWithout the bias part of std (the same fits):\n\n" + table(stripped, methods, kinds)
    (out / "coverage.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
