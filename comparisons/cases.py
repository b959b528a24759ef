"""Case functions of the comparison sweeps (run by :func:`ioc.apps.sweep.run_cases` on any backend).

Each takes one case (a dict of parameters) and returns a record (a dict of results); the
sweep engine runs them serially, in joblib processes or on Dask workers.
"""

from __future__ import annotations

import time

__all__ = ["noise_case", "scaling_case"]


def noise_case(case: dict) -> dict:
    """One noise-sweep case: ``scenario``, ``noise``, ``seed``, ``method`` (and ``options``).

    Errors are relative: S and R against the true cost, the gain ``K(Ŝ, R̂)`` from ``lqr``
    against the true expert gain.
    """
    from ioc.apps.comparison import compare
    from ioc.core.riccati import gain_error, lqr
    from ioc.data.scenarios import get_scenario

    sc = get_scenario(case["scenario"])
    ds = sc.dataset(seed=int(case["seed"]), noise=float(case["noise"]))
    truth = sc.truth()
    comp = compare(ds, [case["method"]], system=sc.system, truth=truth,
                   options={case["method"]: dict(case.get("options") or {})})
    row = comp.rows[0]
    rec = {k: v for k, v in row.as_dict().items() if k != "result"}
    if row.status == "ok":
        rec["gain_error_true"] = gain_error(lqr(sc.system, row.result.S, row.result.R)[0], truth["K"])
        import numpy as np

        u = row.result.uncertainty
        if u is not None and row.truth_scale is None:  # (estimate - truth) / std of the distinct entries
            iu, ju = np.triu_indices(truth["S"].shape[0]), np.triu_indices(truth["R"].shape[0])
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.concatenate([((row.result.S - truth["S"]) / u["S_std"])[iu],
                                    ((row.result.R - truth["R"]) / u["R_std"])[ju]])
            rec["z"] = [float(v) for v in z if np.isfinite(v)]
    return rec


def scaling_case(case: dict) -> dict:
    """Time and peak memory of one fit: ``method``, ``n``, ``m``, ``samples`` (or None), ``seed``.

    With ``samples`` the paper's F-16 (n = 3) is simulated for that many samples (one probed
    trajectory plus a pure expert one); otherwise :func:`ioc.data.scenarios.random_scenario` gives
    an ``n``-state system. The clock and the memory tracer cover the whole fit, moments
    included, but not the simulation.
    """
    import dataclasses
    import tracemalloc

    from ioc.core.linalg import relative_error
    from ioc.data.scenarios import get_scenario, random_scenario
    from ioc.pipeline import fit

    if case.get("samples"):
        sc = get_scenario("f16-nondiagonal")
        per = int(case["samples"]) // 2
        specs = tuple(dataclasses.replace(s, duration=(per - 1) * s.dt) for s in sc.specs)
        sc = dataclasses.replace(sc, specs=specs)
    else:
        sc = random_scenario(int(case["n"]), int(case["m"]), int(case.get("seed", 0)))
    ds = sc.dataset(seed=int(case.get("seed", 0)))
    tracemalloc.start()
    start = time.perf_counter()
    result = fit(ds, case["method"], sc.system, **dict(case.get("options") or {}))
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    truth = sc.truth()
    return {"seconds": seconds, "peak_mb": peak / 2 ** 20, "samples": ds.n_samples, "n": ds.n, "m": ds.m,
            "S_error": relative_error(result.S, truth["S"]), "R_error": relative_error(result.R, truth["R"]),
            "converged": bool(result.converged), "iterations": result.iterations}
