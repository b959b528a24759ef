"""False alarms and detection of the certificate (issue "Calibrated trust", deliverable 5).

**False alarms.** Well-specified data — an optimal LQR expert, a known probe, utility on every
sample — made in independent ways (``comparisons/generators.py``: ioc's simulator, python-control's
``forced_response`` on a 16x finer and on the sample grid, scipy's ``solve_ivp`` with a smooth or a
first-order-held probe and with a zero-order-held input, a digital ``dlqr`` expert in discrete
time), on three plants (F-16, two-mass, a random stable plant), three designs (the scenario's own,
three short trajectories, two long ones) and five noise kinds (white, AR(1)
φ = 0.9, proportional to the signal, Student t with 3 dof, per-channel levels) at 0, 0.1 % and 1 %
of each channel's RMS. Every dataset is fitted by every method (``ioc.fit(data, method,
system=..., seed=k)``; the model-based ones get the true system, the model-free ones none unless
``--give-system``). A run is a **false alarm** when it is refused (an ``ioc.IOCError``) or its
certificate fails: nothing is misspecified. A refused noisy fit also records the Cramér–Rao bound of S
under the data's own noise (``crb_own``, the full likelihood) and, for utility-ls, that of the samples
(x, u, ξ) it reads without the dynamics (``crb_method``); the tables set apart the refusals where the bound
is at least ``JUSTIFIED`` of S. Also recorded: ``converged`` (and whether only the
precision note unset it), the failed checks with their value/tolerance ratios, S and R errors
(relative Frobenius, raw, and after fixing the scale by tr R), the stated precision, and with
``--uncertainty`` the coverage of the 95 % intervals of the distinct S and R entries and the
median |error|/std.

The grid is fractional: for every seed, generator and noise condition (kind × level, and the
noise-free one) there is one dataset, whose plant and design rotate with the seed and the
condition, so that every (generator, kind, level) cell meets every plant and design over three
seeds. ``--full`` runs the full factorial instead.

**Detection.** The misspecified experts of ``comparisons/silent_wrong.py`` (non-optimal gain,
saturated input, 0.1 s delay, wrong system given) on the three plants' own designs with white
noise at each level; every method gets the (given) system, as in silent_wrong.py. With ``--detect-digital``
also ``comparisons/digital_misspecified.py``'s digital experts (gain 30 % off, a sample late, clipped input;
white and sine probes; patterns ``digital-*``), given their true discrete-time system. Detection rate:
refused or certificate failed; **silent wrong**: converged, certificate passed and S or R more
than 5 % off.

Each case is computed from its own parameters (seeded), so the records repeat whichever runner
or order ran them (``ioc.apps.sweep.run_cases``: serial, or ``--jobs J`` processes).

Usage::

    python comparisons/false_alarms.py --quick
    python comparisons/false_alarms.py [--seeds N] [--methods LIST] [--uncertainty] [--jobs J] [--out DIR]

writes ``OUT/false_alarms.md``, ``OUT/false_alarms.json`` (the summary tables and every record) and
``OUT/results.json`` (the sweep's incremental records; ``--resume`` continues from it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from collections import Counter, defaultdict
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import digital_misspecified as dm  # noqa: E402
import generators as gen  # noqa: E402

import ioc  # noqa: E402
from ioc.apps.sweep import run_cases  # noqa: E402
from ioc.core.linalg import ar1_whiten, unvech  # noqa: E402
from ioc.data.dataset import as_dataset  # noqa: E402
from ioc.equations import likelihood as lk  # noqa: E402

METHODS = ("oneshot", "sdp", "utility-ls", "hippocampal", "trajectory")
MODEL_BASED = ("sdp", "trajectory")
LEVELS = (0.0, 1e-3, 1e-2)
GOAL = 0.02
WRONG = 0.05
PRECISION_NOTE = "the data determine the cost only roughly"
# a refusal is justified where even the Cramér–Rao bound of S under the data's own noise is this large
JUSTIFIED = 0.3
#: The generator name of ``--detect-digital``'s cases (``comparisons/digital_misspecified.py``'s experts).
DIGITAL_DETECT = "digital-expert"


# --------------------------------------------------------------------------------------------
# one case
# --------------------------------------------------------------------------------------------

@lru_cache(maxsize=8)
def _data(block, generator, plant, design, kind, level, seed):
    if block == "clean":
        return gen.well_specified(generator, plant, design, kind, level, seed)
    if generator == DIGITAL_DETECT:  # design: the probe; kind: digital_misspecified's pattern, prefixed
        return dm.dataset(plant, seed, design, kind.removeprefix("digital-"), level)
    return gen.misspecified_data(kind, plant, level, seed)


def _rel(a, b):
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), np.finfo(float).tiny))


def _coverage(r, S, R):
    u = r.uncertainty
    if u is None or u.get("S_lower") is None:
        return {}
    out = {"unc_method": u.get("method")}
    z = []
    for name, X, truth in (("S", r.S, S), ("R", r.R, R)):
        iu = np.triu_indices(truth.shape[0])
        lo, hi = np.asarray(u[f"{name}_lower"])[iu], np.asarray(u[f"{name}_upper"])[iu]
        t = truth[iu]
        out[f"cov_{name}"] = [int(np.sum((lo <= t) & (t <= hi))), int(t.size)]
        std = np.asarray(u[f"{name}_std"])[iu]
        err = np.abs(X[iu] - t)
        out[f"zero_std_{name}"] = int(np.sum(std <= 0))
        z += list(np.where(std > 0, err / np.where(std > 0, std, 1), np.inf))
    out["z"] = [float(v) for v in z]
    return out


def noise_bound(case, given: bool, model: str = "own") -> float:
    """The Cramér–Rao bound of S (relative Frobenius) of the case's dataset; ``model="white"``: ioc.crlb's model.

    ``model="own"``: the generator's noise as drawn: per-channel levels, AR(1) whitened exactly, Student t's
    information per unit variance. Proportional noise is modelled at each channel's RMS level.
    """
    c = case
    ds, system, p = _data("clean", c["gen"], c["plant"], c["design"], c["kind"], c["level"], c["seed"])
    n, m = p.n, p.m
    factors = _channel_factors(c, n, m) if model == "own" else np.ones(n + m + 1)
    dataset = as_dataset(ds)
    if given:
        dataset = dataset.with_system(system)
    des = lk.design(dataset, gen.HOLD[c["gen"]] if ds.dt is None else "auto", who="weak_refusals")
    lay = lk.Layout(n, m, len(des.tracks), not given)
    theta = lay.pack(p.S, p.R, [tr.X[0] for tr in des.tracks], system.A, system.B)
    sigma = lk.noise_weights(des, dataset, c["level"])
    sigma = sigma * np.concatenate([factors[:n + m + (1 if tr.xi.size else 0)] for tr in des.tracks])
    theta = lk.initial_states(des, lay, theta, system, sigma)
    Jw = lk.jacobian(des, lay, theta, system) / sigma[lk.channel_index(des)][:, None]
    if model == "own" and c["kind"] == "ar1":
        # e_k = φ e_(k-1) + √(1-φ²) w_k: (r_k - φ r_(k-1)) / √(1-φ²) is white (the first sample is as it is)
        sizes = des.channel_sizes()
        first = np.zeros(Jw.shape[0], bool)
        first[np.cumsum([0] + sizes[:-1])] = True
        Jw = ar1_whiten(Jw, np.full(Jw.shape[0], gen.AR_PHI), first)
    if model == "own" and c["kind"] == "student-t":
        Jw = Jw * np.sqrt(_t_information(gen.T_DOF))  # Student t's information per unit variance (2 at 3 dof)
    C = lk.information_covariance(Jw, np.ones(Jw.shape[0]), lay, theta,
                                  constraint=None if des.has_utility else lk.scale_constraint(lay), who="weak_refusals")
    sd = np.sqrt(np.clip(np.diag(C)[:lay.ns], 0.0, None))
    return float(np.linalg.norm(unvech(sd, n)) / np.linalg.norm(p.S))



def _t_information(nu: float) -> float:
    """Fisher information of a location under Student t noise of ``nu`` dof, per unit variance (Gaussian: 1)."""
    return (nu + 1) / (nu + 3) * nu / (nu - 2)


def _channel_factors(case, n, m):
    """Each channel's noise level over the case's level: the generator's own draw for per-channel noise, else 1."""
    c = case
    if c["kind"] != "per-channel":
        return np.ones(n + m + 1)
    rng = gen.rng_for("noise", c["gen"], c["plant"], c["design"], c["kind"], c["level"], c["seed"])
    return rng.permutation(np.geomspace(1 / 3, 3, n + m + 1))  # add_noise's first draw


def _clean_trajectories(case):
    """``([(X, U, xi)], plant)``: the case's noise-free samples (before the generator adds its noise)."""
    c = case
    p = gen.plant(c["plant"], c["seed"])
    if c["gen"] == "ioc-sim" and c["design"] == "own" and p.scenario is not None and c["kind"] == "white":
        # gen.well_specified's branch with ioc's own noise model (level × each channel's RMS, white)
        ds = ioc.get_scenario(p.scenario).dataset(seed=c["seed"], noise=0.0)
        return [(tr.X, tr.U, tr.xi) for tr in ds], p
    trajs, _ = gen.clean_data(c["gen"], p, c["design"], c["seed"])
    return [(X, U, xi) for _, X, U, _, xi in trajs], p


def utility_bound(case, sigmas=None) -> float:
    """The Cramér–Rao bound of S (relative Frobenius) from the data utility-ls reads: its samples (x, u, ξ) alone.

    :func:`ioc.assess.crlb.utility_information` at the case's true cost and noise-free samples, with
    the generator's noise as drawn: each channel's level × its RMS (per-channel: × the drawn
    factor; proportional: × each sample's |value|), AR(1) along time with φ = ``gen.AR_PHI``, and
    Student t's information per unit variance (2 at 3 dof, as in :func:`noise_bound`). Every sample's true
    (x, u) is a nuisance: no dynamics, as in the regression.
    ``sigmas``: instead, each trajectory's noise standard deviations, ``(N or 1, n + m + 1)``
    (a redraw's, ``comparisons/utility_gls.py``). Infinite where the information is singular.
    """
    from ioc.assess.crlb import utility_information

    trajs, p = _clean_trajectories(case)
    kind, level = case["kind"], case["level"]
    n, m = p.n, p.m
    fac = _channel_factors(case, n, m)
    scale = _t_information(gen.T_DOF) if kind == "student-t" else 1.0
    info = 0.0
    for i, (X, U, xi) in enumerate(trajs):
        if xi is None:
            continue
        Y = np.hstack([X, U, xi[:, None]])
        rms = np.sqrt(np.mean(Y ** 2, axis=0))
        if sigmas is not None:
            sd = np.broadcast_to(np.asarray(sigmas[i], float), Y.shape)
        else:
            sd = level * fac * (np.abs(Y) if kind == "proportional" else np.broadcast_to(rms, Y.shape))
        sd = np.maximum(sd, lk.NOISE_FLOOR * np.maximum(rms, 1e-300))  # a zero sample's proportional noise
        info = info + utility_information(X, U, p.S, p.R, sd[:, :n], sd[:, n:n + m], sd[:, -1],
                                          phi=gen.AR_PHI if kind == "ar1" else 0.0, scale=scale)
    return _relative_bound(info, p.S)


def _relative_bound(info, S) -> float:
    """``‖sd(S)‖_F / ‖S‖_F`` of the inverse of ``info`` (vech S first); infinite where it is singular."""
    n = S.shape[0]
    if np.ndim(info) == 0:
        return float("inf")
    d = np.sqrt(np.diag(info))
    if not (d > 0).all():
        return float("inf")
    w, V = np.linalg.eigh(info / np.outer(d, d))  # scaled: the entries of S and R differ in size
    if w.min() <= 1e3 * np.finfo(float).eps * w.max():
        return float("inf")
    C = (V / w) @ V.T / np.outer(d, d)
    sdS = np.sqrt(np.clip(np.diag(C)[:n * (n + 1) // 2], 0.0, None))
    return float(np.linalg.norm(unvech(sdS, n)) / np.linalg.norm(S))


# the bound a refusal is judged by, beyond the full likelihood's: that of the data the method reads
METHOD_BOUND = {"utility-ls": utility_bound}


def _bound_or_none(case, given, bound=None):
    """:func:`noise_bound` (or ``bound``) of a refused case, or None where the bound itself cannot be computed."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return noise_bound(case, given) if bound is None else bound(case)
    except Exception:  # noqa: BLE001 - a missing bound leaves the refusal counted as a false alarm
        return None


def _add_bounds(rec, case, given: bool, backfill: bool = False):
    """Record a refused noisy well-specified fit's bounds: ``crb_own`` and, for METHOD_BOUND's, ``crb_method``."""
    if not (rec.get("outcome") == "refused" and case["block"] == "clean" and case["level"] > 0):
        return rec
    if not backfill or "crb_own" not in rec:
        rec["crb_own"] = _bound_or_none(case, given)
    if case["method"] in METHOD_BOUND and (not backfill or "crb_method" not in rec):
        rec["crb_method"] = _bound_or_none(case, given, METHOD_BOUND[case["method"]])
    return rec


def run_one(case: dict) -> dict:
    """Build the case's dataset from its parameters and fit it (module level: the sweep's workers import it)."""
    block, method = case["block"], case["method"]
    ds, system, p = _data(block, case["gen"], case["plant"], case["design"], case["kind"], case["level"],
                          case["seed"])
    given = system if (method in MODEL_BASED or case.get("give_system") or block == "detect") else None
    hold = case.get("hold", "auto")
    if ds.dt is not None and hold not in ("auto", "zoh"):
        hold = "auto"  # discrete-time data hold their input by definition
    rec = {"plant_name": p.name, "n": p.n, "m": p.m, "discrete": ds.dt is not None}
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():  # each result's warnings are recorded below, not printed
            warnings.simplefilter("ignore")
            r = ioc.fit(ds, method, system=given, seed=case["seed"], hold=hold,
                        uncertainty="auto" if case.get("unc") else None)
    except ioc.IOCError as exc:
        rec.update(outcome="refused", error_type=type(exc).__name__, exit=getattr(exc, "exit_code", None),
                   why=" ".join(str(exc).split())[:240], seconds=time.perf_counter() - start)
        return _add_bounds(rec, case, given is not None)
    except Exception as exc:  # a crash is a defect to report, not a reason to stop the sweep
        rec.update(outcome="crash", error_type=type(exc).__name__, why=" ".join(str(exc).split())[:240],
                   seconds=time.perf_counter() - start)
        return rec
    rec["seconds"] = time.perf_counter() - start
    rec["hold"] = r.diagnostics.get("hold", {}).get("hold")
    S, R = p.S, p.R
    c = float(np.trace(r.R) / np.trace(R))
    eS, eR = _rel(r.S, S), _rel(r.R, R)
    eSn, eRn = (_rel(r.S / c, S), _rel(r.R / c, R)) if c > 0 else (np.inf, np.inf)
    cert = r.certificate
    failed, ratios = [], {}
    if cert is not None:
        if cert.gain_error is not None and cert.gain_tolerance:
            ratios["gain"] = float(cert.gain_error / cert.gain_tolerance)
            if not cert.gain_error <= cert.gain_tolerance:
                failed.append("gain")
        for name, chk in cert.checks.items():
            if chk.get("tolerance"):
                ratios[name] = float(chk["value"] / chk["tolerance"])
            if not chk.get("passed", True):
                failed.append(name)
    texts = [" ".join(str(w).split()) for w in r.warnings]
    rec.update(
        outcome="ok", converged=bool(r.converged), fit_success=getattr(r, "success", None),
        fit_status=getattr(r, "status", None), passed=None if cert is None else bool(cert.passed),
        failed=failed, ratios=ratios,
        gain=None if cert is None else [cert.gain_error, cert.gain_tolerance],
        residual=None if cert is None else [cert.residual, cert.residual_tolerance, cert.family],
        precision={k: float(v) for k, v in (cert.precision if cert is not None else {}).items()},
        precision_note=any(w.startswith(PRECISION_NOTE) for w in texts),
        eS=eS, eR=eR, eS_scaled=eSn, eR_scaled=eRn, err=max(eS, eR), scale=c,
        warnings=[w[:200] for w in texts][:4])
    if case.get("unc"):
        rec.update(_coverage(r, S, R))
    return rec


# --------------------------------------------------------------------------------------------
# the cases
# --------------------------------------------------------------------------------------------

def clean_cases(seeds, methods, generators, kinds, levels, full=False):
    conditions = [("none", 0.0)] if 0.0 in levels else []
    conditions += [(k, lv) for lv in levels if lv > 0 for k in kinds]
    out = []
    for s in seeds:
        for gi, g in enumerate(generators):
            for j, (kind, level) in enumerate(conditions):
                if full:
                    combos = [(p, d) for p in gen.PLANTS for d in gen.DESIGNS]
                else:  # rotate plant and design: every cell meets each over three seeds
                    combos = [(gen.PLANTS[(s + j) % 3], gen.DESIGNS[(s + j // 3 + gi) % 3])]
                for p, d in combos:
                    for m in methods:
                        out.append({"block": "clean", "gen": g, "plant": p, "design": d, "kind": kind,
                                    "level": level, "seed": s, "method": m})
    return out


def detect_cases(seeds, methods, patterns, levels, plants):
    return [{"block": "detect", "gen": "rk4/ioc-sim", "plant": p, "design": "own", "kind": pat, "level": lv,
             "seed": s, "method": m}
            for s in seeds for pat in patterns for lv in levels for p in plants for m in methods]


def detect_digital_cases(seeds, methods, levels, plants):
    """``--detect-digital``: comparisons/digital_misspecified.py's digital experts (gain 30 % off, a sample late,
    clipped), white and sine probes, given the true discrete-time system (every method, as the detection block)."""
    return [{"block": "detect", "gen": DIGITAL_DETECT, "plant": p, "design": probe, "kind": "digital-" + pat,
             "level": lv, "seed": s, "method": m}
            for s in seeds for pat in dm.PATTERNS for lv in levels for p in plants for probe in ("white", "sines")
            for m in methods]


# --------------------------------------------------------------------------------------------
# summaries
# --------------------------------------------------------------------------------------------

def _is_alarm(r):
    """Refused, certificate failed, or a misspecification check of the certificate failed (a warning says so)."""
    return r["outcome"] == "refused" or (r["outcome"] == "ok" and (r["passed"] is False or bool(r["failed"])))


def _is_alarm_passed(r):
    """Refused or ``certificate.passed`` False (what ``success`` follows; ignores the misspecification checks)."""
    return r["outcome"] == "refused" or (r["outcome"] == "ok" and r["passed"] is False)


def _justified(r):
    """Refused where the Cramér–Rao bound of S is at least ``JUSTIFIED``: no estimator could answer.

    The bound is that of the data's own noise under the full likelihood (``crb_own``), except for the
    methods of METHOD_BOUND: that of the data the method reads (``crb_method``; for utility-ls its
    samples (x, u, ξ), without the dynamics), where it was computed. No estimator using those inputs could answer.
    """
    bound = r.get("crb_method") if r["case"]["method"] in METHOD_BOUND else None
    bound = r.get("crb_own") if bound is None else bound
    return r["outcome"] == "refused" and (bound or 0.0) >= JUSTIFIED


def _check_only(r):
    """The certificate passed, but a misspecification check failed."""
    return r["outcome"] == "ok" and r["passed"] is True and bool(r["failed"])


def _is_unconverged(r):
    return r["outcome"] == "ok" and not r["converged"]


def _precision_only(r):
    return r["outcome"] == "ok" and not r["converged"] and r["passed"] and r.get("precision_note")


def _silent_wrong(r):
    """Exit-0-like (converged, certificate passed) and S or R more than 5 % off."""
    return r["outcome"] == "ok" and r["converged"] and r["passed"] and r["err"] > WRONG


def _silent_wrong_stated(r):
    """As :func:`_silent_wrong`, and beyond three times the precision the result states (silent_wrong.py's rule)."""
    stated = max(r.get("precision", {}).values(), default=0.0)
    return _silent_wrong(r) and r["err"] > 3 * stated


def _pct(k, n):
    return "–" if n == 0 else f"{k}/{n} ({100 * k / n:.0f} %)"


def _cov(rows):
    k = sum(r["cov_S"][0] + r["cov_R"][0] for r in rows if "cov_S" in r)
    n = sum(r["cov_S"][1] + r["cov_R"][1] for r in rows if "cov_S" in r)
    if n == 0:
        return "–", "–"
    z = [v for r in rows if "z" in r for v in r["z"]]
    return f"{k / n:.3f} ({n})", f"{np.median(z):.2f}"


def _cov_part(rows, part):
    k = sum(r[f"cov_{part}"][0] for r in rows if f"cov_{part}" in r)
    n = sum(r[f"cov_{part}"][1] for r in rows if f"cov_{part}" in r)
    return "–" if n == 0 else f"{k / n:.3f}"


def precision_ratio(rows, part="S"):
    """Stated precision / real RMS error over seeds, per cell: ``{cell: 1 / sqrt(mean((e / p)²))}``.

    A cell is a (method, generator, kind, level) condition; where every cell's records share their plant
    and design (``--full``) it is split by them too. Each draw's relative error ``e`` is taken in units of
    its own stated precision ``p`` (a standard error: the RMS of ``e``), so that draws of different
    plants or designs pool; a cell whose precision is the same on every draw gets ``p / RMS(e)``.
    Cells with fewer than two draws are left out.
    """
    key = ("method", "gen", "kind", "level")
    mine = [r for r in rows if r.get("precision") and r["precision"].get(part, 0) > 0
            and np.isfinite(r.get(f"e{part}", np.inf))]
    fine = _group(mine, *key, "plant", "design")
    if fine and all(len(v) > 1 for v in fine.values()):
        cells = fine
    else:
        cells = _group(mine, *key)
    out = {}
    for k, v in cells.items():
        if len(v) < 2:
            continue
        q = np.mean([(r[f"e{part}"] / r["precision"][part]) ** 2 for r in v])
        out[k] = float(np.inf if q == 0 else 1.0 / np.sqrt(q))
    return out


def table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _group(rows, *keys):
    g = defaultdict(list)
    for r in rows:
        g[tuple(r["case"][k] for k in keys)].append(r)
    return g


def _med(values):
    v = [x for x in values if x is not None and np.isfinite(x)]
    return f"{np.median(v):.3g}" if v else "–"


def summarize(records, methods):
    clean = [r for r in records if r["case"]["block"] == "clean" and r.get("status", "ok") == "ok"]
    detect = [r for r in records if r["case"]["block"] == "detect" and r.get("status", "ok") == "ok"]
    errors = [r for r in records if r.get("status") == "error"]
    md, js = [], {}
    noisy = [r for r in clean if r["case"]["level"] > 0]

    # --- per method, overall
    rows = []
    js["per_method"] = {}
    for m in methods:
        mine = [r for r in clean if r["case"]["method"] == m]
        mine01 = [r for r in mine if r["case"]["level"] == 1e-2]
        n, fa = len(mine), sum(map(_is_alarm, mine))
        jr = sum(map(_justified, mine))
        ref = sum(r["outcome"] == "refused" for r in mine)
        cf = sum(r["outcome"] == "ok" and r["passed"] is False for r in mine)
        co = sum(map(_check_only, mine))
        fap = sum(map(_is_alarm_passed, mine))
        un = sum(map(_is_unconverged, mine))
        po = sum(map(_precision_only, mine))
        sw = sum(map(_silent_wrong, mine))
        sws = sum(map(_silent_wrong_stated, mine))
        crash = sum(r["outcome"] == "crash" for r in mine)
        cov, z = _cov([r for r in mine if r["case"]["level"] > 0])
        ns = sum(r["outcome"] == "refused" or (r["outcome"] == "ok" and r.get("fit_success") is False)
                 for r in mine) if any("fit_success" in r for r in mine) else None
        rows.append([m, n, _pct(fa, n), "yes" if n and fa / n <= GOAL else "no", jr, _pct(fa - jr, n),
                     "yes" if n and (fa - jr) / n <= GOAL else "no", _pct(fap, n), ref, cf, co,
                     _pct(sum(map(_is_alarm, mine01)), len(mine01)), _pct(un, n),
                     "–" if ns is None or all(r.get("fit_success") is None for r in mine) else _pct(ns, n), po, sw,
                     sws, crash, cov,
                     _cov_part([r for r in mine if r["case"]["level"] > 0], "S"),
                     _cov_part([r for r in mine if r["case"]["level"] > 0], "R"), z])
        js["per_method"][m] = {"fits": n, "false_alarms": fa, "justified_refusals": jr,
                               "refused": ref, "certificate_failed": cf,
                               "unconverged": un, "unconverged_precision_only": po, "silent_wrong": sw,
                               "silent_wrong_beyond_stated": sws,
                               "crash": crash}
    md += ["## False alarms per method (well-specified data, every generator, kind and level)", "",
           "False alarm = refused, certificate failed, or one of its misspecification checks (linear-policy, "
           "system) failed: each gives the user a refusal or a warning. 'by passed' = refused or "
           "certificate.passed False only (the library's `passed`, and so `success`, ignores the "
           "misspecification checks); 'check only' = passed, but a misspecification check failed. "
           f"Goal: at most {100 * GOAL:.0f} % at the certificate's "
           "level 0.01. Justified = refused where even the Cramér–Rao bound of S under the data's own noise "
           f"(AR(1) whitened, per-channel levels as drawn; `noise_bound`, recorded as `crb_own`) is ≥ "
           f"{100 * JUSTIFIED:.0f} % of S: the data cannot determine S, and a refusal is the right answer; for "
           "utility-ls the bound is instead that of the data it reads, its samples (x, u, ξ) without the dynamics "
           "(every sample's true x, u unknown, the same noise; `utility_bound`, recorded as `crb_method`), so a "
           "refusal counts as justified where no estimator using utility-ls's inputs could determine S to "
           f"{100 * JUSTIFIED:.0f} %. The next column counts the false alarms without the justified refusals. "
           "Unconverged = returned with converged=False; precision-only = certificate passed, "
           "converged=False set only by the precision note (before design §9); success (where the result has it) = "
           "converged and certificate passed. Silent wrong = converged, passed, error > 5 % (and, last "
           "column, also beyond 3× the stated precision, silent_wrong.py's rule). "
           "Coverage of the nominal 95 % intervals (distinct S and R entries, noisy data only).", "",
           table(["method", "fits", "false alarms", f"≤ {100 * GOAL:.0f} %", "justified",
                  "without justified", f"≤ {100 * GOAL:.0f} %", "by passed", "refused", "cert failed",
                  "check only", "FA at 1 % noise", "unconverged", "refused or not success", "precision-only",
                  "silent wrong > 5 %", "> 3× stated", "crash", "coverage (entries)",
                  "cov S", "cov R", "median abs(err)/std"], rows), ""]

    # --- per method × generator, × kind, × level, × design, × plant
    for key, title in (("gen", "generator"), ("kind", "noise kind"), ("level", "noise level"),
                       ("design", "design"), ("plant", "plant")):
        values = sorted({r["case"][key] for r in clean}, key=str)
        rows = []
        for m in methods:
            row = [m]
            for v in values:
                mine = [r for r in clean if r["case"]["method"] == m and r["case"][key] == v]
                row.append(_pct(sum(map(_is_alarm, mine)), len(mine)))
            rows.append(row)
        allrow = ["all"]
        for v in values:
            mine = [r for r in clean if r["case"][key] == v]
            allrow.append(_pct(sum(map(_is_alarm, mine)), len(mine)))
        rows.append(allrow)
        md += [f"## False-alarm rate per method × {title}", "", table(["method"] + [str(v) for v in values], rows), ""]

    # --- coverage per method × noise kind and × generator (noisy fits with uncertainty)
    with_unc = [r for r in noisy if "cov_S" in r]
    if with_unc:
        for key, title in (("kind", "noise kind"), ("gen", "generator"), ("level", "noise level")):
            values = sorted({r["case"][key] for r in with_unc}, key=str)
            rows = []
            for m in methods:
                row = [m]
                for v in values:
                    cov, z = _cov([r for r in with_unc if r["case"]["method"] == m and r["case"][key] == v])
                    row.append("–" if cov == "–" else f"{cov.split()[0]} / {z}")
                rows.append(row)
            md += [f"## Coverage of the 95 % intervals per method × {title} (coverage / median abs(err)/std)", "",
                   table(["method"] + [str(v) for v in values], rows), ""]

    # --- causes
    md += ["## Causes of false alarms", "",
           "Per generator and noise kind (level > 0; noise-free under kind 'none'): which check failed "
           "(a fit can fail several) and the median value/tolerance ratio of the failed ones; refusals by type.", ""]
    rows = []
    js["causes"] = {}
    for (g, kind), mine in sorted(_group(clean, "gen", "kind").items()):
        alarms = [r for r in mine if _is_alarm(r)]
        fails = Counter(f for r in alarms if r["outcome"] == "ok" for f in r["failed"])
        ratio = {f: _med([r["ratios"].get(f) for r in alarms if r["outcome"] == "ok" and f in r["failed"]])
                 for f in fails}
        refusals = Counter(f"{r['error_type']}" for r in alarms if r["outcome"] == "refused")
        rows.append([g, kind, _pct(len(alarms), len(mine)),
                     ", ".join(f"{f} {c} (×{ratio[f]})" for f, c in fails.most_common()) or "–",
                     ", ".join(f"{k} {c}" for k, c in refusals.most_common()) or "–"])
        js["causes"][f"{g}/{kind}"] = {"fits": len(mine), "alarms": len(alarms), "failed": dict(fails),
                                       "ratio": ratio, "refused": dict(refusals)}
    md += [table(["generator", "kind", "false alarms", "failed checks (median value/tolerance)", "refused"], rows), ""]
    refusal_msgs = Counter((r["case"]["method"], r["why"][:110]) for r in clean if r["outcome"] == "refused")
    if refusal_msgs:
        md += ["Refusal messages (method, start of message, count):", ""]
        md += [f"- {m}: `{w}` × {c}" for (m, w), c in refusal_msgs.most_common(12)]
        md += [""]

    # --- how far the figures sit from their tolerances (for calibrating the level)
    rows = []
    for key in sorted({(r["case"]["level"] > 0, r["case"]["kind"]) for r in clean}, key=str):
        mine = [r for r in clean if (r["case"]["level"] > 0, r["case"]["kind"]) == key and r["outcome"] == "ok"
                and r.get("ratios")]
        worst = np.array([max(r["ratios"].values()) for r in mine])
        if worst.size == 0:
            continue
        q = np.percentile(worst, [50, 90, 99])
        per = {name: np.percentile([r["ratios"][name] for r in mine if name in r["ratios"]], 90)
               for name in ("gain", "fixed-point", "utility", "linear-policy", "utility-fit", "system")
               if any(name in r["ratios"] for r in mine)}
        rows.append([key[1], len(mine), f"{q[0]:.2g}", f"{q[1]:.2g}", f"{q[2]:.2g}",
                     f"{100 * np.mean(worst > 1):.0f} %", ", ".join(f"{k} {v:.2g}" for k, v in per.items())])
    md += ["## Value/tolerance ratios on well-specified data (returned fits)", "",
           "worst = the largest value/tolerance over the gain, the equation families and the checks of one fit; a "
           "certificate at level 0.01 needs its 99th percentile at or below 1 on every kind (each tolerance is its "
           "figure's quantile at level/k under the influence jackknife, or the one-draw gate where smaller).", "",
           table(["noise kind", "fits", "worst: median", "90 %", "99 %", "share > 1", "90 % per figure"], rows), ""]

    # --- the full cell table
    rows = []
    js["cells"] = []
    for (m, g, kind, lv), mine in sorted(_group(clean, "method", "gen", "kind", "level").items(),
                                         key=lambda kv: (methods.index(kv[0][0]), kv[0][1:])):
        n = len(mine)
        fa, un, po = sum(map(_is_alarm, mine)), sum(map(_is_unconverged, mine)), sum(map(_precision_only, mine))
        cov, z = _cov(mine) if lv > 0 else ("–", "–")
        errs = _med([r.get("err") for r in mine])
        prec = _med([max(r["precision"].values()) if r.get("precision") else None for r in mine])
        rows.append([m, g, kind, lv, n, fa, un, po, errs, prec, cov, z])
        js["cells"].append({"method": m, "gen": g, "kind": kind, "level": lv, "fits": n, "false_alarms": fa,
                            "unconverged": un, "precision_only": po})
    md += ["## Per method × generator × noise kind × level", "",
           "err: median max(S, R) relative error; precision: median stated precision (max of S, R).", "",
           table(["method", "generator", "kind", "level", "fits", "false alarms", "unconverged", "precision-only",
                  "err", "precision", "coverage", "median abs(z)"], rows), ""]

    # --- precision statement against the real error
    rows = []
    js["precision_ratio"] = {}
    for m in methods:
        mine = [r for r in noisy if r["case"]["method"] == m and r["outcome"] == "ok" and r.get("precision")]
        cellS, cellR = precision_ratio(mine, "S"), precision_ratio(mine, "R")
        kinds = sorted({r["case"]["kind"] for r in mine})
        per_kind = {k: precision_ratio([r for r in mine if r["case"]["kind"] == k], "S") for k in kinds}
        single = [r["precision"]["S"] / r["eS"] for r in mine if r["eS"] > 0]
        vS = list(cellS.values())
        rows.append([m, len(mine), len(vS), _med(vS),
                     f"{np.percentile(vS, 10):.3g}–{np.percentile(vS, 90):.3g}" if vS else "–",
                     _med(list(cellR.values())),
                     ", ".join(f"{k} {_med(list(v.values()))}" for k, v in per_kind.items()), _med(single)])
        js["precision_ratio"][m] = {"S": _med(vS), "R": _med(list(cellR.values())),
                                    "per_kind_S": {k: _med(list(v.values())) for k, v in per_kind.items()},
                                    "single_draw_S": _med(single)}
    md += ["## Stated precision / real RMS error (noisy data)", "",
           "Per cell (method, generator, noise kind, level; and plant, design under --full), over its seeds: "
           "the stated precision over the RMS error, each draw's error in units of its own stated precision, "
           "`1 / sqrt(mean((error / precision)²))` (the precision is a standard error, the RMS of the "
           "relative Frobenius error; the plant and design rotate with the seed). Median over cells; goal "
           "0.7–1.4. The last column is the median of single draws' precision / error, which is not 1 for a "
           "calibrated precision (one draw's error of a few dominant directions is chi-distributed: with one, "
           "the median of precision / error is 1.48).", "",
           table(["method", "fits", "cells", "median precision_S / RMS error_S", "10–90 % of cells",
                  "median precision_R / RMS error_R", "per noise kind (S)", "single draws (S)"], rows), ""]

    # --- detection
    if detect:
        rows = []
        js["detection"] = []
        for (pat, lv, m), mine in sorted(_group(detect, "kind", "level", "method").items(),
                                         key=lambda kv: (kv[0][0], kv[0][1], methods.index(kv[0][2]))):
            n = len(mine)
            det = sum(map(_is_alarm, mine))
            detp = sum(map(_is_alarm_passed, mine))
            flagged = sum(_is_alarm(r) or _is_unconverged(r) for r in mine)
            sw = sum(map(_silent_wrong, mine))
            swc = sum(_silent_wrong(r) and not r["failed"] for r in mine)
            sws = sum(map(_silent_wrong_stated, mine))
            rows.append([pat, lv, m, n, _pct(det, n), _pct(detp, n), _pct(flagged, n), sw, swc, sws,
                         _med([r.get("err") for r in mine])])
            js["detection"].append({"pattern": pat, "level": lv, "method": m, "fits": n, "detected": det,
                                    "detected_by_passed": detp, "flagged": flagged, "silent_wrong": sw,
                                    "silent_wrong_no_warning": swc, "silent_wrong_beyond_stated": sws})
        md += ["## Detection of misspecified experts (comparisons/silent_wrong.py's patterns)", "",
               "detected = refused, certificate failed or a misspecification check failed; by passed = refused or "
               "certificate.passed False; flagged = detected or unconverged; silent wrong = converged, "
               "certificate.passed, S or R error > 5 % (what `success` and exit 0 follow); of which 'no warning' "
               "= with no failed check either; '> 3× stated' = silent wrong beyond 3× the stated precision.", "",
               table(["pattern", "level", "method", "fits", "detected", "by passed", "flagged", "silent wrong",
                      "no warning", "> 3× stated", "median err"], rows), ""]
        rows = []
        for pat in sorted({r["case"]["kind"] for r in detect}):
            row = [pat]
            for lv in sorted({r["case"]["level"] for r in detect}):
                mine = [r for r in detect if r["case"]["kind"] == pat and r["case"]["level"] == lv]
                row.append(f"{_pct(sum(map(_is_alarm, mine)), len(mine))}, by passed "
                           f"{_pct(sum(map(_is_alarm_passed, mine)), len(mine))}, sw {sum(map(_silent_wrong, mine))}")
            rows.append(row)
        md += ["Pooled over methods and plants (detected, detected by passed, silent wrong):", "",
               table(["pattern"] + [str(lv) for lv in sorted({r["case"]["level"] for r in detect})], rows), ""]
    if errors:
        md += ["## Sweep errors", ""] + [f"- {r['id']}: {r.get('error')}" for r in errors[:20]] + [""]
    slow = defaultdict(list)
    for r in clean + detect:
        if r.get("seconds") is not None:
            slow[r["case"]["method"]].append(r["seconds"])
    md += ["## Time per fit", "", table(["method", "fits", "median s", "max s", "total s"],
                                        [[m, len(v), f"{np.median(v):.2f}", f"{max(v):.1f}", f"{sum(v):.0f}"]
                                         for m, v in slow.items()]), ""]
    return "\n".join(md), js


# --------------------------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------------------------

def _git():
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "ioc"], cwd=root, capture_output=True,
                               text=True).stdout.strip()
    except OSError:
        return {}
    return {"commit": head, "ioc_dirty": dirty.splitlines()[:20]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a small set (a few minutes)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of the well-specified grid (default 3)")
    ap.add_argument("--detect-seeds", type=int, default=1, help="seeds of the detection block (default 1)")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--generators", default=",".join(gen.GENERATORS))
    ap.add_argument("--kinds", default=",".join(gen.NOISE_KINDS))
    ap.add_argument("--levels", default=",".join(str(v) for v in LEVELS))
    ap.add_argument("--full", action="store_true", help="every plant × design per cell instead of a rotation")
    ap.add_argument("--no-detect", action="store_true")
    ap.add_argument("--detect-digital", action="store_true",
                    help="add comparisons/digital_misspecified.py's digital experts to the detection block (off "
                         "by default, so that older records stay comparable)")
    ap.add_argument("--uncertainty", action="store_true", help="uncertainty='auto' on the noisy fits (slower)")
    ap.add_argument("--uncertainty-methods", default=None,
                    help="restrict --uncertainty to these methods, METHOD@N: on its first N seeds only "
                         "(default: all selected methods, every seed)")
    ap.add_argument("--trajectory-seeds", type=int, default=None,
                    help="run the trajectory method on the first N seeds only (it is the slowest)")
    ap.add_argument("--give-system", action="store_true", help="give the true system to the model-free methods too")
    ap.add_argument("--hold", default="auto", choices=("auto", "smooth", "foh", "zoh"),
                    help="the input hold given to every continuous-time fit (default auto: decided from the data)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (ioc.apps.sweep.run_cases)")
    ap.add_argument("--resume", action="store_true", help="skip cases already in OUT/results.json")
    ap.add_argument("--out", default="results/false_alarms")
    ap.add_argument("--table-only", action="store_true", help="rebuild the tables from OUT/results.json")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    generators = [g for g in args.generators.split(",") if g]
    kinds = [k for k in args.kinds.split(",") if k]
    levels = [float(v) for v in args.levels.split(",") if v]
    seeds, dseeds = range(args.seeds), range(args.detect_seeds)
    if args.quick:
        seeds, dseeds = range(1), range(1)
        kinds = kinds[:3] if args.kinds == ",".join(gen.NOISE_KINDS) else kinds
    cases = clean_cases(seeds, methods, generators, kinds, levels, args.full)
    if not args.no_detect:
        plants = ("f16",) if args.quick else gen.PLANTS
        patterns = gen.PATTERNS
        cases += detect_cases(dseeds, methods, patterns, levels, plants)
    if args.detect_digital:
        cases += detect_digital_cases(dseeds, methods, levels, ("f16",) if args.quick else gen.PLANTS)
    if args.trajectory_seeds is not None:
        cases = [c for c in cases if c["method"] != "trajectory" or c["seed"] < args.trajectory_seeds]
    # METHOD or METHOD@N (the first N seeds only, for the slow ones)
    unc_seeds = {}
    for item in (args.uncertainty_methods.split(",") if args.uncertainty_methods else methods):
        name, _, k = item.partition("@")
        unc_seeds[name] = int(k) if k else None
    for c in cases:
        if args.uncertainty and c["block"] == "clean" and c["level"] > 0 and c["method"] in unc_seeds and (
                unc_seeds[c["method"]] is None or c["seed"] < unc_seeds[c["method"]]):
            c["unc"] = True
        if args.give_system:
            c["give_system"] = True
        if args.hold != "auto":
            c["hold"] = args.hold
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"argv": sys.argv[1:] if argv is None else list(argv), "git": _git(), "ioc_version": ioc.__version__,
            "ioc_path": str(Path(ioc.__file__).parent),
            "methods": methods}
    print(f"{len(cases)} fits ({sum(c['block'] == 'clean' for c in cases)} well-specified, "
          f"{sum(c['block'] == 'detect' for c in cases)} misspecified) -> {out}", file=sys.stderr)
    start = time.perf_counter()
    if args.table_only:
        records = json.loads((out / "results.json").read_text())["cases"]
        if (out / "false_alarms.json").exists():  # the wall time of the run that computed them
            previous = json.loads((out / "false_alarms.json").read_text())
            note = "(tables rebuilt with --table-only)"
            meta = dict(previous["meta"], argv=[a for a in previous["meta"]["argv"] if a != note] + [note])
            start -= previous.get("wall_seconds", 0.0)
    else:
        # the case function by module, not by __main__: its cached helpers unpickle in the workers
        import false_alarms
        records = run_cases(false_alarms.run_one, cases, backend="serial" if args.jobs <= 1 else "processes",
                            n_jobs=args.jobs, results_path=out / "results.json", resume=args.resume, meta=meta)
    wall = time.perf_counter() - start
    for r in records:  # the record's own fields at top level, the case's under "case"
        r.setdefault("outcome", "crash" if r.get("status") == "error" else None)
        if args.table_only:  # records of a run before the bounds were recorded
            _add_bounds(r, r["case"], r["case"]["method"] in MODEL_BASED or bool(r["case"].get("give_system")),
                        backfill=True)
    text, js = summarize(records, methods)
    root = Path(__file__).resolve().parent.parent
    ours = Path(meta["ioc_path"]).resolve() == (root / "ioc").resolve()
    where = (f"ioc/ of the work tree at commit {meta['git'].get('commit', '?')[:10]}"
             + (f" (modified: {', '.join(d.split()[-1] for d in meta['git']['ioc_dirty'])})"
                if meta["git"].get("ioc_dirty") else "")) if ours else \
        f"ioc from {meta['ioc_path']} (the repository is at commit {meta['git'].get('commit', '?')[:10]})"
    header = (f"# False alarms and detection of the certificate\n\n`python comparisons/false_alarms.py "
              f"{' '.join(meta['argv'])}` — {len(records)} fits, {wall:.0f} s wall; ioc {meta['ioc_version']}, "
              f"{where}.\n\n")
    (out / "false_alarms.md").write_text(header + text)
    (out / "false_alarms.json").write_text(json.dumps({"meta": meta, "wall_seconds": wall, "summary": js,
                                                       "records": records}, indent=1, default=float))
    print(header + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
