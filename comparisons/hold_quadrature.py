"""Window quadrature of held inputs: the rules' error and its estimate against a 64x finer truth.

For noise-free data of a first-order-held probe (python-control's ``forced_response`` on the sample
grid, ``pc-foh-sample``), of a zero-order-held input (a digital controller on the continuous
plant, ``scipy-zoh``) and of a probe held first-order between points 16 times finer than the
samples (``pc-foh-fine``), on the F-16, the two-mass system and random plants, the window rows
``[δxx, ∫xx', ∫xu']`` and ``[∫x, ∫u, δx]`` are computed

- by the smooth-input rule (composite Simpson at the default window of 10 intervals) and by the
  rule ``hold="auto"`` picks (:mod:`ioc.statistics.hold`: the hold's own rule, or Simpson with the
  sub-sample hold in its error estimate, ``simpson+sub``);
- as the truth: the same windows integrated by composite Simpson on a simulation 64x finer than
  the samples (the probe or input held exactly as in the data between the fine points).

Reported per case: each rule's actual relative error ``‖F - F_true‖ / ‖F_true‖``, its estimated
error (the statistics' ``windows_quad`` rows: ``f · (alternative - rule)``) relative to the same
norm, the ratio estimate/actual, what is left after subtracting the estimate, and
``ioc.fit(..., "oneshot")``'s S error and certificate under ``hold="smooth"`` and ``hold="auto"``::

    python comparisons/hold_quadrature.py [--seeds 3] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import generators as gen  # noqa: E402

import ioc  # noqa: E402
from ioc.core.linalg import utility_features, vech_size  # noqa: E402
from ioc.statistics.hold import dataset_hold  # noqa: E402
from ioc.statistics.moments import alternative_rule, held_rule, rule_name, segment_features  # noqa: E402

FINE = 64
WINDOW = 10


def _fine_trajectories(p, specs, hold, probe_grid=1):
    """``[(t_fine, X_fine, U_fine, U_held)]``: the design simulated on a grid FINE times finer, input held as
    in the data (``probe_grid``: the foh probe is linear between points that many times finer than the samples)."""
    from scipy.linalg import expm

    K = p.gain()
    n, m = p.n, p.m
    out = []
    for s in specs:
        t = gen._grid(s)
        h = t[1] - t[0]
        V = np.zeros((t.size, m)) if s.probe is None else s.probe(t)
        tf = np.linspace(0.0, t[-1], (t.size - 1) * FINE + 1)
        if hold == "foh":  # closed loop driven by the probe, linear between samples: exact on the fine grid
            import control

            Kc, _, _ = control.lqr(p.A, p.B, p.S, p.R)
            loop = control.ss(p.A - p.B @ Kc, p.B, np.vstack([np.eye(n), -Kc]),
                              np.vstack([np.zeros((n, m)), np.eye(m)]))
            tp = np.linspace(0.0, t[-1], (t.size - 1) * probe_grid + 1)
            Vp = np.zeros((tp.size, m)) if s.probe is None else s.probe(tp)
            vf = np.column_stack([np.interp(tf, tp, Vp[:, j]) for j in range(m)])
            Y = np.asarray(control.forced_response(loop, tf, vf.T, s.x0).outputs).reshape(n + m, -1).T
            out.append((tf, Y[:, :n], Y[:, n:], None))
            continue
        # zoh: u_k = -K x_k + v_k held; the plant's exact transition over a fine step
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = p.A, p.B
        E = expm(M * h / FINE)
        Xf = np.zeros((tf.size, n))
        Xf[0] = s.x0
        Uk = np.zeros((t.size, m))
        for k in range(t.size - 1):
            Uk[k] = -K @ Xf[k * FINE] + V[k]
            for j in range(FINE):
                i = k * FINE + j
                Xf[i + 1] = E[:n, :n] @ Xf[i] + E[:n, n:] @ Uk[k]
        out.append((tf, Xf, None, Uk))
    return out


def _truth_rows(tf, Xf, Uf, Uk, k, hold):
    """Window rows of the fine simulation: composite Simpson over each sample interval's FINE steps."""
    n = Xf.shape[1]
    w = (k - 1) // WINDOW
    hf = tf[1] - tf[0]
    c = np.ones(FINE + 1)
    c[1:-1:2], c[2:-1:2] = 4.0, 2.0
    c *= hf / 3
    idx = np.arange(w * WINDOW)[:, None] * FINE + np.arange(FINE + 1)[None]
    xs = Xf[idx]  # (intervals, FINE+1, n)
    us = Uf[idx] if hold == "foh" else np.repeat(Uk[:w * WINDOW, None], FINE + 1, axis=1)  # zoh: u_k on the interval
    m = us.shape[2]
    Q = np.empty((xs.shape[0] * xs.shape[1], vech_size(n)))
    utility_features(xs.reshape(-1, n), Q)
    Q = Q.reshape(xs.shape[0], FINE + 1, -1)
    per = [np.einsum("j,kjp->kp", c, Q), np.einsum("j,kjp->kp", c, (xs[..., :, None] * us[..., None, :]).reshape(
        xs.shape[0], FINE + 1, n * m)), np.einsum("j,kjp->kp", c, xs), np.einsum("j,kjp->kp", c, us)]
    Ixx, Ixu, Ix, Iu = (a.reshape(w, WINDOW, -1).sum(axis=1) for a in per)
    ends = Xf[np.arange(1, w + 1) * WINDOW * FINE]
    starts = Xf[np.arange(w) * WINDOW * FINE]
    qa, qb = np.empty((w, vech_size(n))), np.empty((w, vech_size(n)))
    utility_features(ends, qa)
    utility_features(starts, qb)
    return np.hstack([qa - qb, Ixx, Ixu]), np.hstack([Ix, Iu, ends - starts])


def case(plant, seed, generator):
    hold = gen.HOLD[generator]
    p = gen.plant(plant, seed)
    specs = gen.design(p, "own", seed)
    trajs, _ = gen.clean_data(generator, p, "own", seed)
    ds = gen.to_dataset(trajs)
    held, _ = dataset_hold(ds, "auto")
    rule = held_rule(held, "simpson")
    fine = _fine_trajectories(p, specs, "foh" if generator == "pc-foh-fine" else hold,
                              gen.FINE if generator == "pc-foh-fine" else 1)
    out = {"plant": p.name, "generator": generator, "hold": hold}
    for label, r in (("smooth", "simpson"), ("auto", rule)):
        alt, factor, _ = alternative_rule(r, WINDOW)
        act, est, truth_norm = [], [], []
        for (t, X, U, V, _xi), (tf, Xf, Uf, Uk) in zip(trajs, fine):
            w = (t.size - 1) // WINDOW
            feats = segment_features(t, X, U, WINDOW, (r, alt), 0, w, V=V)
            F, lin = feats[r]
            Fa, lina = feats[alt]
            Ft, lint = _truth_rows(tf, Xf, Uf, Uk, t.size, "zoh" if Uf is None else "foh")
            act.append(np.hstack([F - Ft, lin - lint]))
            est.append(np.hstack([factor * (Fa - F), factor * (lina - lin)]))
            truth_norm.append(np.hstack([Ft, lint]))
        A, E, T = np.vstack(act), np.vstack(est), np.vstack(truth_norm)
        size = np.linalg.norm(T)
        out[label] = {"rule": rule_name(r) + ("+sub" if alt is not None and type(alt).__name__ == "Blend" else ""),
                      "actual": float(np.linalg.norm(A) / size), "estimate": float(np.linalg.norm(E) / size),
                      "corrected": float(np.linalg.norm(A - E) / size),
                      "ratio": float(np.linalg.norm(E) / max(np.linalg.norm(A), 1e-300))}
    for h in ("smooth", "auto"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = ioc.fit(ds, "oneshot", hold=h)
        c = res.certificate
        out[f"fit-{h}"] = {"hold": res.diagnostics["hold"]["hold"], "S_error": float(np.linalg.norm(res.S - p.S)
                                                                                   / np.linalg.norm(p.S)),
                           "status": res.status, "gain": [c.gain_error, c.gain_tolerance]}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="random plants (seeds 0..N-1)")
    ap.add_argument("--json", help="write the records here")
    args = ap.parse_args(argv)
    cases = [(pl, 0) for pl in ("f16", "two-mass")] + [("random", s) for s in range(args.seeds)]
    records = []
    print(f"{'plant':<18} {'data':<14} {'rule':<11} {'actual':>9} {'estimate':>9} {'est/act':>8} {'act-est':>9}   "
          f"{'fit: hold':<7} {'S error':>9} {'gain/tol':>9} status")
    for generator in ("pc-foh-sample", "scipy-zoh", "pc-foh-fine"):
        for pl, seed in cases:
            rec = case(pl, seed, generator)
            records.append(rec)
            for label, fkey in (("smooth", "fit-smooth"), ("auto", "fit-auto")):
                q, f = rec[label], rec[fkey]
                print(f"{rec['plant']:<18} {generator:<14} {q['rule']:<11} {q['actual']:9.2e} {q['estimate']:9.2e} "
                      f"{q['ratio']:8.3g} {q['corrected']:9.2e}   {f['hold']:<7} {f['S_error']:9.2e} "
                      f"{f['gain'][0] / f['gain'][1]:9.3g} {f['status']}")
    if args.json:
        Path(args.json).write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
