"""Misspecified digital experts given their true discrete-time system: flagged, or covered by the precision?

    python comparisons/digital_misspecified.py [--methods sdp] [--out results.json]

The sweeps' detection block (``false_alarms.py``) simulates continuous-time experts only. Here a digital
LQR expert (``control.dlqr`` on the zero-order-hold plant, ``generators.discrete_plant``) is made wrong in
one of three ways: its gain 30 % too large, its input a sample late, or its input clipped at ±1. Two
trajectories of 1000 samples, white or sine probe, 0.2 % or 1 % noise on states, inputs and utility, the
F-16 and two-mass plants, two seeds each: 48 datasets per method. A fit is *silent wrong* where it
succeeds with S more than 5 % and more than 3× its stated precision off.
"""

import argparse
import json
import os
import sys
import warnings
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import generators as gen  # noqa: E402

import ioc  # noqa: E402

PATTERNS = ("nonoptimal", "delay", "saturated")


def dataset(plant_name, seed, probe, pattern, level, k=1000, trajectories=2):
    """The misspecified expert's noisy records and its plant (``generators.plant``)."""
    p = gen.plant(plant_name, seed)
    Ad, Bd, K = gen.discrete_plant(p)
    n, m = p.n, p.m
    rng = np.random.default_rng(zlib.crc32(repr((plant_name, seed, probe, pattern, level)).encode()))
    trajs = []
    for _ in range(trajectories):
        t = np.arange(k) * p.dt
        if probe == "white":
            V = rng.standard_normal((k, m))
        else:
            w = rng.uniform(0.5, 8.0, (4, m))
            V = np.sin(t[:, None, None] * w + rng.uniform(0, 2 * np.pi, (4, m))).sum(axis=1)
        X, U, x = np.zeros((k, n)), np.zeros((k, m)), rng.standard_normal(n)
        gain = 1.3 * K if pattern == "nonoptimal" else K
        for i in range(k):  # the loop is the expert's recursion (each input depends on the last state)
            X[i] = x
            u = -K @ X[max(i - 1, 0)] + V[i] if pattern == "delay" else -gain @ x + V[i]
            U[i] = np.clip(u, -1.0, 1.0) if pattern == "saturated" else u
            x = Ad @ x + Bd @ U[i]
        xi = np.einsum("ki,ij,kj->k", X, p.S, X) + np.einsum("ki,ij,kj->k", U, p.R, U)
        sx, su = level * np.sqrt(np.mean(X ** 2, 0)), level * np.sqrt(np.mean(U ** 2, 0))
        sxi = level * np.sqrt(np.mean(xi ** 2))
        trajs.append(ioc.Trajectory(t, X + sx * rng.standard_normal(X.shape), U + su * rng.standard_normal(U.shape),
                                    V=V, xi=xi + sxi * rng.standard_normal(k)))
    return ioc.Dataset(trajs, dt=p.dt), ioc.LinearSystem(Ad, Bd, p.dt), p


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default="sdp")
    ap.add_argument("--out", default="digital_misspecified.json")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    out = []
    for plant_name in ("f16", "two-mass"):
        for seed in (0, 1):
            for probe in ("white", "sines"):
                for pattern in PATTERNS:
                    for level in (0.002, 0.01):
                        ds, system, p = dataset(plant_name, seed, probe, pattern, level)
                        for method in args.methods.split(","):
                            rec = dict(id=(plant_name, seed, probe, pattern, level, method))
                            try:
                                r = ioc.fit(ds, method, system if ioc.get_method(method).model_based else None,
                                            seed=seed)
                            except ioc.IOCError:
                                out.append(dict(rec, outcome="refused"))
                                continue
                            eS = float(np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S))
                            prec = r.certificate.precision.get("S")
                            out.append(dict(rec, outcome="ok", success=bool(r.success), eS=eS, prec=prec,
                                            failed=[k for k, c in r.certificate.checks.items()
                                                    if not c.get("passed", True)]))
                            print(out[-1], flush=True)
    silent = [r for r in out if r["outcome"] == "ok" and r["success"] and r["eS"] > 0.05
              and r["eS"] > 3 * (r["prec"] or 0.0)]
    print(f"{len(out)} fits: refused {sum(r['outcome'] == 'refused' for r in out)}, flagged "
          f"{sum(r['outcome'] == 'ok' and not r['success'] for r in out)}, silent wrong {len(silent)}")
    for r in silent:
        print("  silent wrong:", r["id"], f"S {r['eS']:.3g} off at a stated {r['prec']:.3g}")
    with open(args.out, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
