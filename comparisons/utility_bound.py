"""utility-ls against the Cramér–Rao bound of the data it reads (issue "Calibrated trust", items 1 and 5).

The utility regression reads the samples ``(x, u, ξ)`` and not the dynamics. Its data model is errors in
variables: ``x = x⁰ + e_x``, ``u = u⁰ + e_u``, ``ξ = x⁰'Sx⁰ + u⁰'Ru⁰ + e_ξ`` with every sample's
``(x⁰, u⁰)`` unknown. :func:`ioc.assess.crlb.utility_information` is that model's Fisher information of
``(vech S, vech R)`` with the nuisance eliminated; ``comparisons/false_alarms.py``'s ``utility_bound``
evaluates it at a case's true cost and noise (``crb_method``). Two parts:

- ``--mc``: a check of the bound on a tiny case (n = 2, m = 1, 40 samples): the maximum-likelihood
  estimate of the errors-in-variables model (the cost and every ``(x⁰, u⁰)`` jointly, by
  Levenberg–Marquardt on the whitened residuals), an efficient estimator as the noise gets small, over
  ``--mc-draws`` draws of white and AR(1) noise; its mean square error per entry ÷ the bound, and the
  plain least squares' (utility-ls's estimator).
- efficiency: the datasets of ``comparisons/utility_gls.py``'s grid, ``--draws`` noise draws each
  (:func:`utility_gls.run_case`); per case the RMS error of S of the plain regression (``ols``: utility-ls's
  answer before its projection onto the cones) and of the oracle-weighted one, ÷ the bound (the RMS over
  the draws of each draw's bound: per-channel levels are redrawn with the noise).

Usage::

    python comparisons/utility_bound.py --mc [--mc-draws 300]
    python comparisons/utility_bound.py [--plants f16:0,two-mass:0,random:2,random:4] [--draws 12] [--out DIR]

writes ``OUT/utility_bound.md`` and ``OUT/utility_bound.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import false_alarms as fa  # noqa: E402
import generators as gen  # noqa: E402
import utility_gls as ug  # noqa: E402
from common import markdown_table, write_report  # noqa: E402

from ioc.assess.crlb import utility_information  # noqa: E402
from ioc.core.linalg import unvech, utility_features, vech, vech_size  # noqa: E402

# --------------------------------------------------------------------------------------------
# the tiny Monte Carlo
# --------------------------------------------------------------------------------------------

def _utility(Z, S, R):
    n = S.shape[0]
    return np.einsum("ki,ij,kj->k", Z[:, :n], S, Z[:, :n]) + np.einsum("ki,ij,kj->k", Z[:, n:], R, Z[:, n:])


def mc(draws: int, phi: float, level: float = 0.05, seed: int = 7) -> dict:
    """Mean square error per entry of (vech S, vech R) ÷ the bound: the EIV MLE's and plain least squares'."""
    from scipy.optimize import least_squares

    rng = np.random.default_rng(seed)
    n, m, N = 2, 1, 40
    S, R = np.array([[2.0, 0.5], [0.5, 1.0]]), np.array([[1.5]])
    Z0 = rng.standard_normal((N, n + m))
    sz, sxi = level, 2 * level
    C = np.linalg.inv(utility_information(Z0[:, :n], Z0[:, n:], S, R, sz, sz, sxi, phi=phi))
    pn, p = vech_size(n), vech_size(n) + vech_size(m)
    c = np.sqrt(1 - phi ** 2)

    def white(r):  # Prais–Winsten along the samples
        return np.concatenate([r[:1], (r[1:] - phi * r[:-1]) / c])

    def residual(par, Z, xi):
        Zh = par[p:].reshape(N, n + m)
        f = _utility(Zh, unvech(par[:pn], n), unvech(par[pn:p], m))
        return np.concatenate([(white(Z - Zh) / sz).ravel(), white(xi - f) / sxi])

    truth = np.concatenate([vech(S), vech(R)])
    err = {"mle": [], "ols": []}
    for _ in range(draws):
        e = gen.ar1_noise((N, n + m + 1), phi, rng) if phi else rng.standard_normal((N, n + m + 1))
        Z, xi = Z0 + sz * e[:, :-1], _utility(Z0, S, R) + sxi * e[:, -1]
        F = np.empty((N, p))
        utility_features(Z[:, :n], F[:, :pn])
        utility_features(Z[:, n:], F[:, pn:])
        th = np.linalg.lstsq(F, xi, rcond=None)[0]
        sol = least_squares(residual, np.concatenate([th, Z.ravel()]), args=(Z, xi), method="lm")
        err["ols"].append(th - truth)
        err["mle"].append(sol.x[:p] - truth)
    return {k: (np.mean(np.square(v), axis=0) / np.diag(C)).tolist() for k, v in err.items()}


# --------------------------------------------------------------------------------------------
# efficiency on the grid
# --------------------------------------------------------------------------------------------

def run_case(case: dict, draws: int) -> dict:
    """:func:`utility_gls.run_case` and each draw's bound (per-channel levels move with the draw)."""
    rec = ug.run_case(case, draws)
    if case["kind"] == "per-channel":
        clean, _ = gen.clean_data(case["gen"], gen.plant(case["plant"], case["seed"]), case["design"], case["seed"])
        rec["bounds"] = [fa.utility_bound(case, ug.noisy_draw(clean, case, d)[1]) for d in range(draws)]
    else:
        rec["bounds"] = [fa.utility_bound(case)] * draws
    return rec


def summarize(records) -> str:
    rows = []
    for r in records:
        c, e, b = r["case"], r["errors"], ug.rms(r["bounds"])
        rows.append([r["plant_name"], c["gen"], c["design"], c["kind"], f"{100 * b:.3g}",
                     f"{100 * ug.rms(e['ols']):.3g}", f"{ug.rms(e['ols']) / b:.2f}", f"{ug.rms(e['oracle']) / b:.2f}"])
    md = ["Per case: the bound and the RMS error of S over the draws, in % (relative Frobenius), and their ratio "
          "(1: efficient; the bound is for unbiased estimators, and the regression's errors-in-variables bias "
          "counts in its RMS error).", "",
          markdown_table(["plant", "generator", "design", "noise", "bound %", "ols RMS %", "ols ÷ bound",
                          "oracle ÷ bound"], rows), "",
          "Per noise kind and plant: geometric mean (min–max) of RMS error ÷ bound over the cases, and how many "
          "are above 2×:", ""]
    srows = []
    for key in sorted({(r["plant_name"], r["case"]["kind"]) for r in records}):
        rs = [r for r in records if (r["plant_name"], r["case"]["kind"]) == key]
        cells = []
        for est in ("ols", "oracle"):
            q = np.array([ug.rms(r["errors"][est]) / ug.rms(r["bounds"]) for r in rs])
            cells.append(f"{np.exp(np.mean(np.log(q))):.2f} ({q.min():.2f}–{q.max():.2f}); {sum(q > 2)}/{q.size} > 2")
        srows.append(list(key) + cells)
    md.append(markdown_table(["plant", "noise", "ols ÷ bound", "oracle ÷ bound"], srows))
    return "\n".join(md)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mc", action="store_true", help="only the Monte Carlo check of the bound")
    ap.add_argument("--mc-draws", type=int, default=300)
    ap.add_argument("--plants", default="f16:0,two-mass:0,random:2,random:4")
    ap.add_argument("--generators", default="ioc-sim,digital")
    ap.add_argument("--designs", default=",".join(gen.DESIGNS))
    ap.add_argument("--kinds", default=",".join(gen.NOISE_KINDS))
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--draws", type=int, default=12)
    ap.add_argument("--out", default="results/utility_bound")
    args = ap.parse_args(argv)
    head = (f"# utility-ls against the bound of its data\n\n`python comparisons/utility_bound.py "
            f"{' '.join(sys.argv[1:] if argv is None else argv)}`\n\n")
    if args.mc:
        res = {phi: mc(args.mc_draws, phi) for phi in (0.0, gen.AR_PHI)}
        rows = [[phi, est, " ".join(f"{v:.2f}" for v in r[est]), f"{np.mean(r[est]):.2f}"]
                for phi, r in res.items() for est in ("mle", "ols")]
        text = head + (f"Tiny case (n = 2, m = 1, 40 samples, noise 5 % / 10 % of unit signals), {args.mc_draws} "
                       "draws: mean square error ÷ the bound per entry of (vech S, vech R). The sampling error of "
                       f"each ratio is about {np.sqrt(2 / args.mc_draws):.2f} of it.\n\n"
                       + markdown_table(["AR(1) φ", "estimator", "per entry", "mean"], rows))
        write_report(args.out, "utility_bound_mc", text, {str(k): v for k, v in res.items()})
        return 0
    cases = ug.grid_cases(args.plants.split(","), args.generators.split(","), args.designs.split(","),
                          args.kinds.split(","), args.level)
    records = []
    for c in cases:
        records.append(run_case(c, args.draws))
        print(records[-1]["plant_name"], c["gen"], c["design"], c["kind"], file=sys.stderr, flush=True)
    write_report(args.out, "utility_bound", head + summarize(records), records)
    return 0


if __name__ == "__main__":
    sys.exit(main())
