"""Parallel sweeps of many cases, written incrementally and resumable.

Cases run through joblib (local processes by default) or on a Dask distributed cluster
(``backend="dask"``, with a scheduler address or a fresh ``LocalCluster``); no scheduler of
our own. A case that fails is recorded with its error and the sweep goes on. After every
finished case ``results.json`` is rewritten atomically, so an interrupted sweep keeps what
it finished and ``resume=True`` computes only the missing cases.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from pathlib import Path

from .errors import InputError

__all__ = ["run_cases", "load_results", "case_id", "BACKENDS"]

BACKENDS = ("serial", "processes", "dask")


def case_id(case: dict) -> str:
    """Stable identifier of a case: its sorted ``key=value`` pairs."""
    return ",".join(f"{k}={case[k]}" for k in sorted(case) if k != "options")


def load_results(path) -> list[dict]:
    """Records of a previous run (empty when the file does not exist)."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        obj = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not valid JSON ({exc.msg}); cannot resume from it") from None
    return list(obj.get("cases", [])) if isinstance(obj, dict) else []


def _write(path: Path, records: list[dict], meta: dict) -> None:
    """Atomic rewrite with a unique temporary name (concurrent sweeps into one folder cannot collide)."""
    from .outputs import atomic_write_text
    from .result import _jsonable

    atomic_write_text(path, json.dumps(_jsonable({"meta": meta, "cases": records}), indent=1) + "\n")


def _safe_call(fn, case):
    """Run one case; an exception becomes a record with its error (the sweep goes on)."""
    start = time.perf_counter()
    try:
        record = dict(fn(case))
        record.setdefault("status", "ok")
    except Exception as exc:  # any failure of one case is data, not a crash of the sweep
        record = {"status": "error", "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}",
                  "traceback": traceback.format_exc(limit=3)}
    record["id"] = case_id(case)
    record["case"] = {k: v for k, v in case.items() if k != "options"}
    record["wall_seconds"] = time.perf_counter() - start
    return record


def run_cases(fn, cases, *, backend: str = "processes", n_jobs: int | None = None, scheduler: str | None = None,
              results_path=None, resume: bool = False, progress: bool | None = None, meta: dict | None = None):
    """Run ``fn(case)`` for every case and collect the records.

    Parameters
    ----------
    fn : callable
        Module-level function ``case -> dict`` (it must be importable by worker processes).
    cases : list of dict
    backend : {"serial", "processes", "dask"}
    n_jobs : int, optional
        Worker processes for joblib / the LocalCluster (default: all cores).
    scheduler : str, optional
        Dask scheduler address (``tcp://host:8786``); without it a ``LocalCluster`` is started.
    results_path : path, optional
        ``results.json`` written after every finished case.
    resume : bool
        Skip cases whose id is already in ``results_path``.
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).

    Returns
    -------
    list of dict
        One record per case (previous ones included when resuming), in case order.
    """
    from .progress import Progress

    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    cases = list(cases)
    ids = [case_id(c) for c in cases]
    if len(set(ids)) != len(ids):
        raise InputError("two cases have the same parameters")
    path = Path(results_path) if results_path is not None else None
    done = {}
    if path is not None and resume:
        done = {r["id"]: r for r in load_results(path) if r.get("id") in set(ids)}
    todo = [c for c, i in zip(cases, ids) if i not in done]
    records = dict(done)
    meta = dict(meta or {}, backend=backend)
    bar = Progress(len(cases), "cases", enabled=progress)
    bar.update(len(records))

    def finished(rec):
        records[rec["id"]] = rec
        if path is not None:
            _write(path, [records[i] for i in ids if i in records], meta)
        bar.update(len(records), rec["id"][:40])

    try:
        for rec in _execute(fn, todo, backend, n_jobs, scheduler):
            finished(rec)
    finally:
        bar.close()
    return [records[i] for i in ids if i in records]


def _by_value(fn):
    """Let worker processes unpickle a case function whose module they cannot import (a script's)."""
    import sys

    module = sys.modules.get(getattr(fn, "__module__", ""), None)
    name = getattr(module, "__name__", "")
    if module is not None and name != "__main__" and name != "ioc" and not name.startswith("ioc."):
        import cloudpickle

        cloudpickle.register_pickle_by_value(module)


def _execute(fn, cases, backend, n_jobs, scheduler):
    if not cases:
        return
    if backend != "serial":
        _by_value(fn)
    if backend == "serial":
        for c in cases:
            yield _safe_call(fn, c)
    elif backend == "processes":
        from joblib import Parallel, delayed

        par = Parallel(n_jobs=n_jobs or -1, return_as="generator_unordered")
        yield from par(delayed(_safe_call)(fn, c) for c in cases)
    else:
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise InputError("the dask backend needs the 'distributed' extra: "
                             "pip install 'ioc-lqr[distributed]'") from None
        cluster = None
        if scheduler:
            client = Client(scheduler)
        else:
            cluster = LocalCluster(n_workers=n_jobs or os.cpu_count() or 1, threads_per_worker=1,
                                   processes=True, dashboard_address=None)
            client = Client(cluster)
        try:
            futures = [client.submit(_safe_call, fn, c, pure=False) for c in cases]
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
