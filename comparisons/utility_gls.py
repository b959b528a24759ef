"""What weighting the utility regression's rows by the data's noise would buy (issue "Calibrated trust", items 1, 5).

``utility-ls`` (and the utility block of ``oneshot``) regress ``ξ`` on ``(vech xx', vech uu')`` with
every row weighted alike, as if each row's error were white and of one size. Under the data kinds of
``comparisons/false_alarms.py`` they are not: a row's error is ``e_ξ - 2 x'S e_x - 2 u'R e_u`` (to first
order), so its variance ``σ_ξ² + 4‖Σx^½ S x‖² + 4‖Σu^½ R u‖²`` moves with the signal and with each
channel's level (``per-channel``), and under AR(1) noise it is correlated along time. This script fits
the same rows, on the same datasets, five ways:

- ``ols``: the library's estimator (column-scaled least squares of every utility row);
- ``pw``: Prais–Winsten along each trajectory, φ the pooled lag-1 autocorrelation of the ols residuals;
- ``wls``: feasible weighted least squares, each row weighted by ``1/σ_k`` from the ols answer and each
  channel's estimated level (:func:`ioc.statistics.noise.channel_noise`);
- ``wls+pw``: both (weights first, then the residual-φ whitening);
- ``oracle``: ``wls+pw`` at the true cost, the generator's own channel levels and its φ (AR(1) kinds):
  what any reweighting of these rows could reach.

Each case is a dataset of the false-alarm sweep (its noise draw first, from its own generator key), then
``--draws - 1`` redraws of the noise on the same clean data. Errors are ``‖Ŝ - S‖_F / ‖S‖_F``; a refusal at
the library's 100 % precision limit is right for an estimator whose RMS error is at or beyond 100 %.

Usage::

    python comparisons/utility_gls.py [--sweep-plant random-n4-m1-s4 --seeds 6] [--draws 8] [--out DIR]
    python comparisons/utility_gls.py --plants random:2,f16:0 --generators ioc-sim,scipy-zoh [--draws 8]

writes ``OUT/utility_gls.md`` and ``OUT/utility_gls.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import false_alarms as fa  # noqa: E402
import generators as gen  # noqa: E402
from common import write_report  # noqa: E402

from ioc.core.linalg import unvech, vech_size  # noqa: E402
from ioc.statistics.moments import sample_rows  # noqa: E402
from ioc.statistics.noise import channel_noise  # noqa: E402

ESTIMATORS = ("ols", "pw", "wls", "wls+pw", "oracle")


def _lstsq(F, y):
    """Column-scaled least squares (as utility-ls solves it)."""
    s = np.linalg.norm(F, axis=0)
    s[s == 0] = 1.0
    return np.linalg.lstsq(F / s, y, rcond=None)[0] / s


def _prais_winsten(F, y, phi):
    """Rows whitened along time for AR(1) errors of coefficient ``phi`` (the first row as it is)."""
    if phi == 0:
        return F, y
    c = np.sqrt(1 - phi ** 2)
    return (np.vstack([F[:1], (F[1:] - phi * F[:-1]) / c]), np.concatenate([y[:1], (y[1:] - phi * y[:-1]) / c]))


def _row_sd(tr, S, R, sigma):
    """First-order standard deviation of each utility row's error at ``(S, R)``; ``sigma`` (k or 1, n+m+1)."""
    n = S.shape[0]
    v = sigma[:, -1] ** 2 + ((2 * tr.X @ S) ** 2 * sigma[:, :n] ** 2).sum(1) \
        + ((2 * tr.U @ R) ** 2 * sigma[:, n:-1] ** 2).sum(1)
    return np.sqrt(np.maximum(v, np.finfo(float).tiny))


def _fit(rows, S, R, sigmas, phi):
    """``θ`` of the rows weighted at ``(S, R)`` and ``sigmas`` (None: unweighted), then whitened at ``phi``."""
    F, y = [], []
    for (Fi, yi, tr), sig in zip(rows, sigmas):
        w = 1.0 if sig is None else 1.0 / _row_sd(tr, S, R, sig)[:, None]
        Fw, yw = _prais_winsten(Fi * w, yi * np.ravel(w), phi)
        F.append(Fw)
        y.append(yw)
    return _lstsq(np.vstack(F), np.concatenate(y))


def estimates(ds, true_sigma, true_phi, p) -> dict:
    """``{estimator: θ}`` of one dataset (every trajectory's utility measured on every sample)."""
    n, m, pn = p.n, p.m, vech_size(p.n)
    rows, true_sigma = [], [s for tr, s in zip(ds, true_sigma) if tr.xi is not None]
    for tr in ds:
        _, U_rows, mask = sample_rows(tr.X, tr.U, tr.V, tr.xi, gain=False)
        if U_rows is not None:  # the sweep measures ξ on every sample of a trajectory that has it
            assert mask.all()
            rows.append((U_rows[:, :-1], -U_rows[:, -1], tr))
    none = [None] * len(rows)
    th = {"ols": _fit(rows, None, None, none, 0.0)}
    res = [yi - Fi @ th["ols"] for Fi, yi, _ in rows]
    phi = float(np.clip(sum(r[1:] @ r[:-1] for r in res) / max(sum(r[:-1] @ r[:-1] for r in res), 1e-300), 0, 0.99))
    th["pw"] = _fit(rows, None, None, none, phi)
    S0, R0 = unvech(th["ols"][:pn], n), unvech(th["ols"][pn:], m)
    est = [channel_noise(tr.t, np.column_stack([tr.X, tr.U, tr.xi]))[None, :] for _, _, tr in rows]
    th["wls"] = _fit(rows, S0, R0, est, 0.0)
    th["wls+pw"] = _fit(rows, S0, R0, est, phi)
    th["oracle"] = _fit(rows, p.S, p.R, true_sigma, true_phi)
    return th


def noisy_draw(clean, case, draw):
    """The case's noisy trajectories (draw 0: the sweep's own) and each trajectory's true noise levels."""
    c = case
    key = ("noise", c["gen"], c["plant"], c["design"], c["kind"], c["level"], c["seed"])
    rng = (lambda: gen.rng_for(*key)) if draw == 0 else (lambda: gen.rng_for("utility-gls", *key[1:], draw))
    trajs = gen.add_noise(clean, c["kind"], c["level"], rng())
    n, m = clean[0][1].shape[1], clean[0][2].shape[1]
    factors = np.ones(n + m + 1)
    if c["kind"] == "per-channel":  # add_noise's first draw from its generator: the channels' factors
        factors = rng().permutation(np.geomspace(1 / 3, 3, n + m + 1))
    sig = []
    for t, X, U, _, xi in clean:
        Y = np.column_stack([X, U, np.zeros(len(t)) if xi is None else xi])
        scale = np.abs(Y) if c["kind"] == "proportional" else np.sqrt(np.mean(Y ** 2, axis=0))[None, :]
        sig.append(c["level"] * factors * scale)
    return trajs, sig


def run_case(case, draws: int) -> dict:
    c = case
    p = gen.plant(c["plant"], c["seed"])
    clean, dt = gen.clean_data(c["gen"], p, c["design"], c["seed"])
    errors = {k: [] for k in ESTIMATORS}
    for d in range(draws):
        trajs, sig = noisy_draw(clean, c, d)
        th = estimates(gen.to_dataset(trajs, dt), sig, gen.AR_PHI if c["kind"] == "ar1" else 0.0, p)
        for k, v in th.items():
            errors[k].append(float(np.linalg.norm(unvech(v[:vech_size(p.n)], p.n) - p.S) / np.linalg.norm(p.S)))
    return {"case": c, "plant_name": p.name, "errors": errors}


def sweep_cases(plant_name, level, seeds):
    """The false-alarm sweep's utility-ls datasets of ``plant_name`` at ``level`` (its own rotation)."""
    # the sweep's whole case list: its rotation of plant and design runs over every level's conditions
    cases = fa.clean_cases(range(seeds), ["utility-ls"], list(gen.GENERATORS), list(gen.NOISE_KINDS), list(fa.LEVELS))
    return [c for c in cases if c["level"] == level and gen.plant(c["plant"], c["seed"]).name == plant_name]


def grid_cases(plants, generators, designs, kinds, level):
    return [dict(gen=g, plant=name, design=d, kind=k, level=level, seed=int(seed))
            for name, seed in (x.split(":") for x in plants) for g in generators for d in designs for k in kinds
            if not (g == "ioc-sim" and d == "own" and k == "white")]  # that one is ioc's own scenario noise


def rms(v):
    return float(np.sqrt(np.mean(np.square(v))))


def summarize(records):
    rows = []
    for r in records:
        c, e = r["case"], r["errors"]
        cells = [f"{100 * e[k][0]:.0f} / {100 * np.median(e[k]):.0f} / {100 * rms(e[k]):.0f}" for k in ESTIMATORS]
        rows.append([r["plant_name"], c["gen"], c["design"], c["kind"]] + cells)
    md = ["Error of S in % (relative Frobenius): the sweep's draw / median / RMS over the draws.", "",
          fa.table(["plant", "generator", "design", "noise"] + list(ESTIMATORS), rows), "",
          "RMS error ÷ ols's RMS error per noise kind (geometric mean over cases, min–max), and cases whose RMS "
          "error is under 100 %:", ""]
    kinds = sorted({r["case"]["kind"] for r in records})
    srows = []
    for k in kinds:
        rs = [r for r in records if r["case"]["kind"] == k]
        cells = []
        for est in ESTIMATORS:
            q = np.array([rms(r["errors"][est]) / rms(r["errors"]["ols"]) for r in rs])
            under = sum(rms(r["errors"][est]) < 1 for r in rs)
            cells.append(f"{np.exp(np.mean(np.log(q))):.2f} ({q.min():.2f}–{q.max():.2f}); {under}/{len(rs)} < 100 %")
        srows.append([k] + cells)
    md.append(fa.table(["noise"] + list(ESTIMATORS), srows))
    return "\n".join(md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep-plant", default="random-n4-m1-s4", help="the sweep's datasets of this plant")
    ap.add_argument("--seeds", type=int, default=6, help="the false-alarm sweep's seeds (default 6)")
    ap.add_argument("--plants", default=None, help="instead: a grid over name:seed,… (e.g. random:2,f16:0)")
    ap.add_argument("--generators", default="ioc-sim,scipy-zoh")
    ap.add_argument("--designs", default=",".join(gen.DESIGNS))
    ap.add_argument("--kinds", default="white,ar1,per-channel")
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--out", default="results/utility_gls")
    args = ap.parse_args(argv)
    if args.plants:
        cases = grid_cases(args.plants.split(","), args.generators.split(","), args.designs.split(","),
                           args.kinds.split(","), args.level)
    else:
        cases = sweep_cases(args.sweep_plant, args.level, args.seeds)
    records = []
    for c in cases:
        records.append(run_case(c, args.draws))
        print(records[-1]["plant_name"], c["gen"], c["design"], c["kind"], file=sys.stderr, flush=True)
    text = (f"# The utility regression, weighted by the data's noise\n\n`python comparisons/utility_gls.py "
            f"{' '.join(sys.argv[1:] if argv is None else argv)}`\n\n" + summarize(records))
    write_report(args.out, "utility_gls", text, records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
