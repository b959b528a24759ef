"""Calibration of the intervals of K and P: do nominal 95 % intervals cover the true LQR gain?

The same designs as ``comparisons/calibration.py`` (random initial states per seed), fitted with
``uncertainty=`` ``--kind`` (default ``auto``), with the system given (``K``, ``P`` the Riccati
solution at the recovered cost: the delta method through the Riccati equation) or without it
(``--no-system``: ``K`` is the estimated expert gain ``K̂`` and oneshot's ``P`` its least
squares' own). Pooled over seeds and the entries of ``K`` (and the distinct entries of ``P``)
against the truth's ``K``, ``P`` (python-control's ``lqr`` / ``dlqr`` at the true cost):

- ``coverage``: the fraction of entries whose interval holds the truth (goal 0.90–0.98);
- ``median |z|``: the median of ``|estimate - truth| / std`` (a standard normal gives 0.67).

Usage: ``python comparisons/calibration_gain.py [--seeds N] [--methods LIST] [--plants LIST]
[--noise 1e-2] [--kind auto] [--no-system] [--jobs J]`` (prints a markdown table).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibration import _dataset  # noqa: E402  (the same designs as the S, R calibration)

import ioc  # noqa: E402


def one(plant, method, seed, noise, kind, system):
    import control

    from ioc.data.dataset import Dataset

    ds, sc = _dataset(plant, seed, noise)
    A, B, S, R = sc.system.A, sc.system.B, sc.cost.S, sc.cost.R
    K_true, P_true, _ = control.lqr(A, B, S, R) if sc.system.dt is None else control.dlqr(A, B, S, R)
    if not system:
        ds = Dataset(tuple(ds), None, dict(ds.meta), dt=ds.dt)
    try:
        r = ioc.fit(ds, method, certify=False, uncertainty=kind, seed=seed)
    except ioc.IOCError as exc:
        return {"refused": str(exc)[:120]}
    u = r.uncertainty
    if u is None or u.get("K_std") is None:
        return {"refused": "no uncertainty of K"}
    out = {"kind": u["method"], "zK": ((r.K - K_true) / u["K_std"]).ravel().tolist()}
    if u.get("P_std") is not None:
        iu = np.triu_indices(P_true.shape[0])
        out["zP"] = ((r.P - P_true) / u["P_std"])[iu].tolist()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--methods", default="oneshot,utility-ls")
    ap.add_argument("--plants", default="f16-nondiagonal,two-mass-mimo")
    ap.add_argument("--noise", type=float, default=1e-2)
    ap.add_argument("--kind", default="auto", choices=("auto", "bootstrap", "linearized"))
    ap.add_argument("--no-system", action="store_true", help="fit without the system (K = K̂)")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    work = [(p, m, s) for m in args.methods.split(",") for p in args.plants.split(",") for s in range(args.seeds)]
    if args.jobs > 1:
        from joblib import Parallel, delayed

        runs = Parallel(n_jobs=args.jobs)(delayed(one)(p, m, s, args.noise, args.kind, not args.no_system)
                                          for p, m, s in work)
    else:
        runs = [one(p, m, s, args.noise, args.kind, not args.no_system) for p, m, s in work]
    print(f"noise {args.noise:g}, uncertainty={args.kind}, system {'not ' if args.no_system else ''}given")
    print("| method | plant | fits | refused | kind | K: coverage (95 %) | K: median abs(z) "
          "| P: coverage | P: median abs(z) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for m in args.methods.split(","):
        for p in args.plants.split(",") + ["pooled"]:
            mine = [r for (pp, mm, _), r in zip(work, runs) if mm == m and (p == "pooled" or pp == p)]
            ok = [r for r in mine if "zK" in r]
            cells = []
            for key in ("zK", "zP"):
                z = np.abs(np.concatenate([r[key] for r in ok if key in r] or [np.zeros(0)]))
                cells += ["-", "-"] if not z.size else [f"{np.mean(z <= 1.959964):.3f}", f"{np.median(z):.2f}"]
            kinds = ",".join(sorted({r["kind"] for r in ok})) or "-"
            print(f"| {m} | {p} | {len(mine)} | {len(mine) - len(ok)} | {kinds} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
