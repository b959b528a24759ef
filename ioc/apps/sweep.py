"""Parallel sweeps of many cases, written incrementally and resumable.

Cases run through joblib (local processes by default) or on a Dask distributed cluster
(``backend="dask"``, with a scheduler address or a fresh ``LocalCluster``); no scheduler of
our own. A case that fails is recorded with its error and the sweep goes on. After every
finished case (or batch of cases) ``results.json`` is rewritten atomically, so an interrupted
sweep keeps what it finished and ``resume=True`` computes only the missing cases.

Short cases are not worth a process each: a worker pays its start-up and its imports
(``ioc``, CVXPY, python-control: seconds) before its first case. So, on the local backends,

- the workers are capped at the number of cores (more only compete for them);
- with ``pilot=True`` (the default) joblib's backend runs the cases in this process, one at a
  time from the front of one queue, and ``n_jobs - 1`` workers take cases from the same queue
  as soon as they have started (``early_start``: they start before the first case, while this
  process imports; otherwise only once the measured cases say they pay, :func:`parallel_pays`).
  When the queue is empty, this process runs the cases of a worker's first task still out
  itself (that task also pays the worker's imports) and keeps whichever record comes first,
  so a sweep never waits on a worker that is starting: more workers are never slower than
  one, beyond the share of the cores the workers take (a Dask ``LocalCluster`` runs a
  two-case pilot, then serially or on its workers);
- with ``pilot=False`` every case goes to the workers in contiguous batches (``batch_size``),
  each run serially by one worker and returned together.

Each case is computed by the same function from its own parameters (seeded), so the records
are the same whichever backend, number of workers or batching ran them.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from ..core.parallel import (
    BACKENDS,
    THREAD_VARS,
    WORKER_STARTUP_FLOOR,
    by_value,
    case_id,
    execute,
    one_blas_thread,
    parallel_pays,
    run_batch,
    safe_call,
    serial_depth,
    workers_for,
)
from ..core.parallel import batch_size_for as _batch_size
from ..errors import InputError

__all__ = ["run_cases", "load_results", "case_id", "BACKENDS"]

#: Least work per task handed to a worker when this process shares the cases (:func:`_shared`): a
#: task's round trip to a started worker is about 0.5 ms, so 20 ms of work keeps it under 3 %.
TASK_SECONDS = 0.02
#: Least number of cases for which the shared queue's workers start before the first case
#: (:func:`_shared`): two are measured before any is handed to a worker.
EARLY_START_CASES = 4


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
    from ..core.outputs import atomic_write_text, jsonable

    atomic_write_text(path, json.dumps(jsonable({"meta": meta, "cases": records}), indent=1) + "\n")


def run_cases(fn, cases, *, backend: str = "processes", n_jobs: int | None = None, scheduler: str | None = None,
              results_path=None, resume: bool = False, progress: bool | None = None, meta: dict | None = None,
              batch_size: int | str = "auto", pilot: bool = True, early_start: bool = True):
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
        cases were dispatched (``dispatch``: serial, or the workers and in what batches, or from
        which case; ``shared``: the records kept from here and from the workers, and the cases
        run in both places; ``pilot``: the measure that started the workers).
    resume : bool
        Skip cases whose id is already in ``results_path``.
    progress : bool, optional
        Progress bar on stderr (default: when stderr is a terminal).
    batch_size : int or "auto"
        Cases per task sent to a worker. ``"auto"``: with the pilot, about :data:`TASK_SECONDS`
        of work on joblib (one case before two are measured; :data:`BATCH_SECONDS` on a
        LocalCluster), by the mean case time measured; at least :data:`BATCHES_PER_WORKER`
        batches per worker (exactly that many without a pilot).
    pilot : bool
        Local backends: run the cases here too, share one queue with the workers and never
        wait on them (joblib), or measure two cases and go on serially when workers would not
        pay (a LocalCluster); see the module docstring. ``False`` sends every case to the
        workers.
    early_start : bool
        joblib with the pilot: start the workers before the first case, while this process
        imports what the cases need (at least :data:`EARLY_START_CASES` cases); a worker still
        busy when the sweep ends is stopped. ``False``: start them only once the measured cases
        say they pay (a fit's refits, in a process that has imported everything, whose cases
        take milliseconds and carry the data).

    Returns
    -------
    list of dict
        One record per case (previous ones included when resuming), in case order.
    """
    from ..core.progress import Progress

    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if batch_size != "auto" and (isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1):
        raise InputError(f"batch_size must be a positive integer or 'auto', got {batch_size!r}")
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

    def finished(recs):
        for rec in recs:
            records[rec["id"]] = rec
        if path is not None:
            _write(path, [records[i] for i in ids if i in records], meta)
        bar.update(len(records), recs[-1]["id"][:40])

    try:
        for recs in _execute(fn, todo, backend, n_jobs, scheduler, batch_size, pilot, meta, early_start):
            finished(recs)
    finally:
        bar.close()
    return [records[i] for i in ids if i in records]


def _ready():
    """A worker's first task: its return says the worker has started."""
    return os.getpid()


def _shared(fn, cases, workers: int, batch_size, meta: dict, early_start: bool = True):
    """Yield records of ``cases`` run by this process and by ``workers - 1`` worker processes.

    This process takes the cases one at a time from the front of one queue and measures them
    (the first one also pays this process's imports). With ``early_start`` (and at least
    :data:`EARLY_START_CASES` cases) the workers start before the first case, so that they
    start while this process imports; otherwise only once :func:`parallel_pays` says, by the
    measures, that they pay. A worker that has started (its :func:`_ready` task returned)
    takes ``size`` cases at a time from the same queue, one task in flight per worker: one case
    before there is a measure, then about :data:`TASK_SECONDS` of work. When the queue is
    empty, this process runs the cases of the workers' first tasks still out itself (a
    worker's first case also pays its imports), the last of each task first, and keeps
    whichever record comes first. So the sweep never waits on a worker that is starting: it
    costs at most the case this process is running when the worker's answer comes. A later
    task is left to its worker (a copy would only compete with it for the cores). One thread
    here hands out the workers' tasks; workers still busy at the end are stopped.
    """
    import collections
    import queue
    import threading
    from concurrent.futures import FIRST_COMPLETED, wait

    todo = collections.deque(cases)
    lock = threading.Lock()
    stop, go = threading.Event(), threading.Event()
    results: queue.Queue = queue.Queue()
    counts = meta["shared"] = {"here": 0, "workers": 0, "both": 0}  # records kept from here and from workers
    meta["dispatch"] = "serial in this process (workers would not pay)"
    state = {"pool": None, "thread": None, "size": 1, "submitted": ()}
    out: dict = {}  # the tasks out at the workers: future -> its cases
    finished: set = set()  # ids of the cases with a record kept
    extra = workers - 1

    def take(k):
        with lock:
            return [todo.popleft() for _ in range(min(k, len(todo)))]

    def hand_out(pool):
        try:
            starting = {pool.submit(_ready) for _ in range(extra)}
            running: set = set()
            idle = 0  # started workers without a task
            new = 0  # of which have had no task yet: their first case also pays their imports
            state["submitted"] = (starting, running)
            while not stop.is_set():
                if not (starting or running):
                    stop.wait(0.05)
                done, _ = wait(starting | running, timeout=0.05, return_when=FIRST_COMPLETED)
                for fut in done:
                    if fut in running:
                        running.discard(fut)
                        results.put(fut.result())
                        with lock:
                            out.pop(fut, None)
                    else:
                        starting.discard(fut)
                        fut.result()
                        new += 1
                    idle += 1
                while go.is_set() and idle and (batch := take(state["size"])):
                    fut = pool.submit(run_batch, fn, batch)
                    with lock:
                        out[fut] = (batch, new > 0)
                    running.add(fut)
                    idle -= 1
                    new = max(new - 1, 0)
        except BaseException as exc:  # a worker that died: raised in the sweep's thread
            results.put(exc)

    def start_pool():
        from joblib.externals.loky import ProcessPoolExecutor

        # The sweep's own executor (loky's, for cloudpickle and its clean kill), not the reusable one
        # that joblib's Parallel shares; one BLAS thread in every process: the sweep fills the cores.
        pool = state["pool"] = ProcessPoolExecutor(max_workers=extra, env={v: "1" for v in THREAD_VARS})
        state["thread"] = threading.Thread(target=hand_out, args=(pool,), name="ioc-sweep-hand-out", daemon=True)
        state["thread"].start()

    def share(case_seconds=None, startup=None):
        meta["dispatch"] = f"this process and {extra} worker{'s' * (extra > 1)}"
        if case_seconds is not None:
            meta["pilot"] = {"first_case_seconds": times[0], "case_seconds": case_seconds,
                             "startup_seconds": startup, "remaining": len(todo), "workers": workers}
            meta["dispatch"] += f" from case {len(times) + 1}"
        if state["pool"] is None:
            start_pool()
        go.set()

    def keep(recs, here):
        """The records of cases not yet kept (a case may have run both here and at a worker)."""
        new = []
        with lock:
            for rec in recs:
                if rec["id"] in finished:
                    counts["both"] += 1
                else:
                    finished.add(rec["id"])
                    new.append(rec)
        counts["here" if here else "workers"] += len(new)
        return new

    def from_workers():
        """The workers' finished tasks waiting (their new records)."""
        recs = []
        while True:
            try:
                item = results.get(block=False)
            except queue.Empty:
                return keep(recs, False)
            if isinstance(item, BaseException):
                raise item
            recs.extend(item)

    def next_case():
        """The next case to run here: from the queue, else the last unfinished case of a worker's first task."""
        if batch := take(1):
            return batch[0]
        with lock:
            late = [b for f, (b, first) in out.items() if first and not f.done()]
            for batch in late:
                for case in reversed(batch):
                    if case_id(case) not in finished:
                        return case
        return None

    times: list[float] = []
    clean = False
    serial_depth(+1)  # the cases run here start no process pools of their own
    try:
        if early_start and len(todo) >= EARLY_START_CASES:
            share()
        with one_blas_thread():
            while (case := next_case()) is not None or out:
                if case is None:  # every case is out at a worker or kept: wait for the workers
                    time.sleep(0.01)
                else:
                    rec = safe_call(fn, case)
                    times.append(rec["wall_seconds"])
                    if new := keep([rec], True):
                        yield new
                if recs := from_workers():
                    yield recs
                if len(times) >= 2:  # the first case also paid the imports: the mean of the others
                    case_seconds = sum(times[1:]) / (len(times) - 1)
                    if go.is_set():
                        state["size"] = _batch_size(batch_size, len(todo), workers, case_seconds, TASK_SECONDS)
                    elif parallel_pays(len(todo), workers, case_seconds,
                                       startup := max(times[0] - case_seconds, WORKER_STARTUP_FLOOR)):
                        share(case_seconds, startup)
                with lock:
                    if len(finished) == len(cases):
                        break
        # A task's records are queued before it leaves ``out``: the last ones may be waiting. A worker
        # found dead is an error, even when its cases were run here.
        if recs := from_workers():
            yield recs
        if missing := [case_id(c) for c in cases if case_id(c) not in finished]:
            raise RuntimeError(f"sweep: {len(missing)} case(s) got no record, first {missing[0]}")
        clean = True
    finally:
        serial_depth(-1)
        stop.set()
        if state["thread"] is not None:
            state["thread"].join()
            starting = state["submitted"][0] if state["submitted"] else ()
            if clean and not out and not any(not f.done() for f in starting):
                state["pool"].shutdown(wait=False)  # every worker started and idle: they exit
            else:  # interrupted, failed, or a worker still starting or on a case kept from here
                _kill(state["pool"], *state["submitted"])


def _kill(pool, *submitted):
    """Stop ``pool``'s workers now, once its manager has taken the tasks ``submitted`` (sets of futures).

    loky's manager thread raises ``KeyError`` (a traceback on stderr) when a kill finds a task
    it has not yet queued for a worker; it takes one within milliseconds of its submission.
    """
    futures = [f for group in submitted for f in list(group)]
    deadline = time.monotonic() + 0.2
    while time.monotonic() < deadline and not all(f.running() or f.done() for f in futures):
        time.sleep(0.002)
    pool.shutdown(wait=False, kill_workers=True)


def _execute(fn, cases, backend, n_jobs, scheduler, batch_size="auto", pilot=True, meta=None, early_start=True):
    """Yield lists of records as cases or batches finish (:func:`ioc.core.parallel.execute`, or the shared queue)."""
    meta = {} if meta is None else meta
    if not cases:
        return
    local, workers = workers_for(backend, n_jobs, scheduler)
    if backend == "processes" and pilot and workers > 1 and not serial_depth():
        by_value(fn)
        yield from _shared(fn, cases, workers, batch_size, meta, early_start)
        return
    yield from execute(fn, cases, backend, n_jobs, scheduler, batch_size, pilot, meta)
