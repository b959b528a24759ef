"""Parallel sweeps of many cases, written incrementally and resumable.

Cases run through joblib (local processes by default) or on a Dask distributed cluster
(``backend="dask"``, with a scheduler address or a fresh ``LocalCluster``); no scheduler of
our own. A case that fails is recorded with its error and the sweep goes on. After every
finished case (or batch of cases) ``results.json`` is rewritten atomically, so an interrupted
sweep keeps what it finished and ``resume=True`` computes only the missing cases.

Several sweeps may write one ``results.json`` at once: each write takes a lock on a sidecar
file (``.results.json.lock``) and merges, rereading the file and keeping every record of a
case this sweep did not compute, so no sweep's records are lost (merge on write). The file is
the union of the cases run into it; a record is replaced only by a newer record of the same
case. Worker processes end with the sweep, even when it is killed (:func:`ioc.core.parallel.run_batch`).

Short cases are not worth a process each: a worker pays its start-up and its imports
(``ioc``, CVXPY, python-control: seconds) before its first case. So, on the local backends,
the workers are capped at the number of cores, and with ``pilot=True`` (the default) two cases
run here first; the rest go to the workers only when the measured cases say they pay
(:func:`ioc.core.parallel.parallel_pays`) on the cores that were idle meanwhile
(:func:`ioc.core.parallel.capacity`: on a busy machine workers only take turns), batched by
joblib itself (``batch_size="auto"``) or in batches of ``batch_size`` cases. The cases run in :mod:`ioc.core.parallel`.

Each case is computed by the same function from its own parameters (seeded), so the records
are the same whichever backend, number of workers or batching ran them.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..core.outputs import atomic_write_text, check_distinct, jsonable, locked
from ..core.parallel import (
    BACKENDS,
    case_id,
    execute,
)
from ..core.progress import Progress
from ..errors import InputError

__all__ = ["run_cases", "load_results", "case_id", "BACKENDS"]

def load_results(path) -> list[dict]:
    """Records of a previous run (empty when the file does not exist)."""
    p = Path(path)
    if not p.exists():
        return []
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: not valid JSON ({exc.msg}); cannot resume from it") from None
    except (ValueError, RecursionError) as exc:  # undecodable bytes, huge integers, deep nesting
        raise InputError(f"{p}: not a readable results file ({type(exc).__name__}); cannot resume from it") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read: {exc.strerror or exc}") from None
    cases = obj.get("cases", []) if isinstance(obj, dict) else []
    return [r for r in cases if isinstance(r, dict) and isinstance(r.get("id"), str)] if isinstance(cases, list) \
        else []


def lock_path(path) -> Path:
    """The sidecar file whose lock the writers of ``path`` take."""
    p = Path(path)
    return p.with_name(f".{p.name}.lock")


def _write(path: Path, records: dict, order: list, meta: dict) -> None:
    """Merge ``records`` into the file under its lock, then rewrite it atomically.

    The records already in the file whose case is not in ``records`` (another sweep's, or an
    earlier run's) are kept, in their order, after this sweep's in ``order``.
    """
    with locked(lock_path(path), str(path)):
        ours = [records[i] for i in order if i in records]
        theirs = [r for r in load_results(path) if r["id"] not in records]
        atomic_write_text(path, json.dumps(jsonable({"meta": meta, "cases": ours + theirs}), indent=1) + "\n")


def run_cases(fn, cases, *, backend: str = "processes", n_jobs: int | None = None, scheduler: str | None = None,
              results_path=None, resume: bool = False, progress: bool | None = None, meta: dict | None = None,
              batch_size: int | str = "auto", pilot: bool = True, inputs=()):
    """Run ``fn(case)`` for every case and collect the records.

    Parameters
    ----------
    fn : callable
        Module-level function ``case -> dict`` (it must be importable by worker processes).
    cases : list of dict
    backend : {"serial", "processes", "dask"}
    n_jobs : int, optional
        Processes for joblib / the LocalCluster (default, and at most: all cores). With joblib
        and the pilot, this process is one of them.
    scheduler : str, optional
        Dask scheduler address (``tcp://host:8786``); without it a ``LocalCluster`` is started.
        A remote cluster gets no pilot and no cap on its workers.
    results_path : path, optional
        ``results.json`` written after every finished case or batch; its ``meta`` records how the
        cases were dispatched (``dispatch``: serial, or the workers and in what batches;
        ``pilot``: the measure that decided). Each write holds the file's lock and merges: records
        of cases this sweep does not run, also those a concurrent sweep writes, are kept.
    resume : bool
        Skip cases whose id is already in ``results_path``.
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    batch_size : int or "auto"
        Cases per task sent to a worker. ``"auto"``: joblib's own batching (by the measured task
        times); on Dask about :data:`~ioc.core.parallel.BATCH_SECONDS` of work by the pilot's case
        time, at least :data:`~ioc.core.parallel.BATCHES_PER_WORKER` batches per worker.
    pilot : bool
        Local backends: measure two cases here and go on serially when workers would not pay, on
        the cores left idle by other work while those two ran. ``False`` sends every case to the
        workers, whatever the load.
    inputs : iterable of path
        Files the cases read: ``results_path`` (and its lock) must be none of them, however spelled
        (:func:`ioc.core.outputs.check_distinct`; an :class:`~ioc.errors.InputError` before any case).

    Returns
    -------
    list of dict
        One record per case (previous ones included when resuming), in case order.
    """

    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if batch_size != "auto" and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
        raise InputError(f"batch_size must be a positive integer or 'auto', got {batch_size!r}")
    cases = list(cases)
    ids = [case_id(c) for c in cases]
    if len(set(ids)) != len(ids):
        raise InputError("two cases have the same parameters")
    path = Path(results_path) if results_path is not None else None
    if path is not None:
        check_distinct([(f"input {str(p)!r}", p) for p in inputs],
                       [("results_path", path), ("its lock", lock_path(path))])
    done = {}
    if path is not None and resume:
        done = {r["id"]: r for r in load_results(path) if r.get("id") in set(ids)}
    todo = [c for c, i in zip(cases, ids) if i not in done]
    records = dict(done)
    meta = dict(meta or {}, backend=backend)
    bar = Progress(len(cases), "cases", enabled=progress)
    bar.update(len(records))

    def finished(recs):
        for rec in recs:
            records[rec["id"]] = rec
        if path is not None:
            _write(path, records, ids, meta)
        bar.update(len(records), recs[-1]["id"][:40])

    try:
        for recs in execute(fn, todo, backend, n_jobs, scheduler, batch_size, pilot, meta):
            finished(recs)
    finally:
        bar.close()
    return [records[i] for i in ids if i in records]
