"""Running many independent cases: in this process, on joblib's worker processes or on a Dask cluster.

The library's refits (:mod:`ioc.assess.uncertainty`) and the sweeps (:mod:`ioc.apps.sweep`) both
run here. Each case is computed by the same function from its own parameters, so the records are
the same whichever backend, number of workers or batching ran them. BLAS runs on one thread
inside :func:`one_blas_thread` (threadpoolctl).

A local worker process ends within :data:`WATCH_SECONDS` of the process that dispatched its cases
(:func:`watch_owner`): joblib's workers wait for tasks from a parent that may have been killed
(``kill -9`` leaves no chance to stop them), and would otherwise outlive it for good.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
import traceback

from ..errors import InputError

__all__ = ["BACKENDS", "THREAD_VARS", "case_id", "safe_call", "execute", "map_cases", "parallel_pays",
           "batch_size_for", "one_blas_thread", "serial_depth", "workers_for", "capacity", "cpu_times",
           "available_cores", "run_batch", "by_value", "watch_owner",
           "owner", "WATCH_SECONDS"]

BACKENDS = ("serial", "processes", "dask")

#: Least start-up of a local worker process (spawn + ``import ioc``), seconds (docs/design.md §6.7);
#: the pilot's import estimate is used when larger.
WORKER_STARTUP_FLOOR = 1.0
#: Target seconds of work per batch after a pilot: a dispatch costs milliseconds.
BATCH_SECONDS = 1.0
#: Least number of batches per worker (load balance; without a pilot, exactly this many).
BATCHES_PER_WORKER = 4
#: Least share of the serial time that starting workers must save (:func:`parallel_pays`).
LEAST_SAVING = 0.2
#: Thread-count variables of the BLAS and OpenMP runtimes (one set by the user keeps the ``ioc``
#: command's BLAS as it is).
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "MKL_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS")

#: How often a worker checks that the process which dispatched its cases is alive, seconds.
WATCH_SECONDS = 0.5

# Serial runs in progress in this process: what their cases run stays serial too (no nested pools).
_SERIAL = {"depth": 0}
# The owner a worker process watches (one watcher thread per process).
_WATCHED = {"owner": None}


def owner():
    """``(host, pid)`` of this process: what the workers it dispatches to watch (:func:`watch_owner`)."""
    import socket

    return socket.gethostname(), os.getpid()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def watch_owner(who) -> None:
    """In a worker process: end it (``os._exit``) once the process ``who`` (:func:`owner`) has died.

    Checked every :data:`WATCH_SECONDS` on a daemon thread: the worker's parent changing (a joblib
    worker is reparented when its parent dies) or ``who`` being gone (a Dask worker's parent is
    its nanny). A no-op in ``who`` itself, on another host (a remote cluster) and when watching already.
    """
    import socket

    if who is None or _WATCHED["owner"] is not None:
        return
    host, pid = who
    if host != socket.gethostname() or pid == os.getpid():
        return
    _WATCHED["owner"] = who
    parent = os.getppid()

    def watch():
        while True:
            time.sleep(WATCH_SECONDS)
            if os.getppid() != parent or not _alive(pid):
                os._exit(1)  # the dispatcher is gone: nobody reads this worker's results

    threading.Thread(target=watch, name="ioc-watch-owner", daemon=True).start()


def serial_depth(change: int = 0) -> int:
    """Add ``change`` to the count of serial runs in progress here, and return it."""
    _SERIAL["depth"] += change
    return _SERIAL["depth"]


def case_id(case: dict) -> str:
    """Stable identifier of a case: its sorted ``key=value`` pairs."""
    return ",".join(f"{k}={case[k]}" for k in sorted(case) if k != "options")


def safe_call(fn, case):
    """Run one case; an exception becomes a record with its error (the others go on)."""
    start = time.perf_counter()
    try:
        record = dict(fn(case))
        record.setdefault("status", "ok")
    except Exception as exc:  # any failure of one case is data, not a crash of the run
        record = {"status": "error", "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}",
                  "traceback": traceback.format_exc(limit=3)}
    record["id"] = case_id(case)
    record["case"] = {k: v for k, v in case.items() if k != "options"}
    record["wall_seconds"] = time.perf_counter() - start
    return record


def by_value(fn):
    """Let worker processes unpickle a case function whose module they cannot import (a script's)."""
    import sys

    module = sys.modules.get(getattr(fn, "__module__", ""), None)
    name = getattr(module, "__name__", "")
    if module is not None and name != "__main__" and name != "ioc" and not name.startswith("ioc."):
        import cloudpickle

        cloudpickle.register_pickle_by_value(module)


def run_batch(fn, batch, who=None):
    """One worker task: the cases of a batch, serially, in order (a run inside a case runs serially too).

    ``who``: the dispatching process (:func:`owner`), which this worker then watches (:func:`watch_owner`).
    """
    watch_owner(who)
    _SERIAL["depth"] += 1
    try:
        return [safe_call(fn, c) for c in batch]
    finally:
        _SERIAL["depth"] -= 1


def _here(fn, case):
    """One case in this process, as a worker or the serial backend runs it: what runs inside it runs serially.

    The pilot's cases and those it keeps here ran with their own refits free to start workers; on a busy
    machine that made a sweep kept serial 0.91× the serial backend's speed (issue 32).
    """
    _SERIAL["depth"] += 1
    try:
        return safe_call(fn, case)
    finally:
        _SERIAL["depth"] -= 1


def _batches(cases, size):
    return [cases[i:i + size] for i in range(0, len(cases), size)]


def batch_size_for(batch_size, remaining: int, workers: int, case_seconds: float | None,
                   target: float = BATCH_SECONDS) -> int:
    """Cases per task: about ``target`` seconds of work by the measured case time.

    At least :data:`BATCHES_PER_WORKER` tasks per worker all the same (a short first estimate
    must not hand all the cases to one worker).
    """
    if batch_size != "auto":
        return int(batch_size)
    balanced = max(1, math.ceil(remaining / (workers * BATCHES_PER_WORKER)))
    if case_seconds is None:
        return balanced
    return max(1, min(balanced, math.ceil(target / max(case_seconds, 1e-3))))


def parallel_pays(remaining: int, workers: int, case_seconds: float, startup_seconds: float,
                  shared: bool = True, cores: float | None = None) -> bool:
    """Whether ``remaining`` cases of ``case_seconds`` each are worth starting workers for.

    Serially they take ``T = remaining · case_seconds``. ``shared``: this process goes on with
    the cases while ``workers - 1`` new workers start, then all ``workers`` share what is left,
    ``s + (T - s) / workers`` for a start-up ``s``. Otherwise ``workers`` new workers pay their
    start-up, then share the cases. ``cores``: the cores the workers may have (:func:`capacity`;
    default one each); more workers than that share them, each case taking ``workers / cores``
    times longer. Workers are started only when they save at least :data:`LEAST_SAVING` of ``T``
    (a start-up costs CPU, and the estimate comes from few cases); so never on one core.
    """
    if workers < 2 or remaining < 2:
        return False
    serial = remaining * case_seconds
    slowdown = 1.0 if cores is None else max(1.0, workers / max(cores, 1.0))
    if shared:
        parallel = startup_seconds + max(serial - startup_seconds, 0.0) * slowdown / workers
    else:
        parallel = startup_seconds + math.ceil(remaining / workers) * case_seconds * slowdown
    return parallel < (1 - LEAST_SAVING) * serial


def cpu_times():
    """``(idle, total)`` CPU time of the whole machine so far, in clock ticks (Linux's ``/proc/stat``), or None."""
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if len(fields) < 5 or fields[0] != b"cpu":
        return None
    ticks = [int(v) for v in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest is in user)
    return ticks[3] + ticks[4], sum(ticks)


#: Least clock ticks (all CPUs) between two :func:`cpu_times` for their idle share to be read; shorter,
#: the load average is read instead.
LEAST_TICKS = 20


def capacity(before=None, after=None, cores: int | None = None) -> float:
    """The cores a sweep may count on: its own process's, plus those idle beside it.

    ``before`` and ``after``: :func:`cpu_times` around a stretch of this process's work (the
    pilot's cases), whose idle share of the machine's CPUs counts the cores nobody else used
    meanwhile. Without them (or over too short a stretch), the one-minute load average, in which
    this process counts as one. ``cores``: the cores this process may run on (its affinity). A
    sweep's workers on a busy machine only take turns on the cores other work leaves: measured
    0.80× the serial speed at 2 workers with the other of two cores busy (issue 32).
    """
    cores = available_cores() if cores is None else int(cores)
    if before is not None and after is not None and after[1] - before[1] >= LEAST_TICKS:
        idle = (after[0] - before[0]) / (after[1] - before[1]) * (os.cpu_count() or cores)
    else:
        try:
            idle = cores - max(os.getloadavg()[0], 1.0)
        except (AttributeError, OSError):  # no load average here: every core counts
            idle = cores - 1.0
    return float(min(max(1.0 + idle, 1.0), cores))


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def workers_for(backend, n_jobs, scheduler):
    """``(local, workers)``: whether the workers are on this machine, and how many (capped at the cores)."""
    local = backend == "processes" or (backend == "dask" and not scheduler)
    cores = available_cores()
    return local, (max(1, min(n_jobs or cores, cores)) if local else (n_jobs or None))


def execute(fn, cases, backend="processes", n_jobs=None, scheduler=None, batch_size="auto", pilot=True, meta=None):
    """Yield lists of records (one per case) as cases or batches finish; ``meta["dispatch"]`` says how.

    ``pilot`` (local workers): two cases run here first (the first also pays this process's
    imports); the others go to workers only when :func:`parallel_pays` says they save time.
    """
    meta = {} if meta is None else meta
    if not cases:
        return
    if _SERIAL["depth"] and backend == "processes":
        backend = "serial"  # inside a serial run's case (a fit's refits): no worker processes either
    local, workers = workers_for(backend, n_jobs, scheduler)
    if backend == "serial" or (local and workers == 1):
        meta["dispatch"] = "serial" if backend == "serial" else "serial (one worker: in this process)"
        _SERIAL["depth"] += backend == "serial"
        try:
            for c in cases:
                yield [safe_call(fn, c)]
        finally:
            _SERIAL["depth"] -= backend == "serial"
        return
    by_value(fn)
    case_seconds = None
    if local and pilot:
        before = cpu_times()
        first = _here(fn, cases[0])
        yield [first]
        cases = cases[1:]
        if not cases:
            return
        second = _here(fn, cases[0])
        yield [second]
        cases = cases[1:]
        case_seconds = second["wall_seconds"]
        startup = max(first["wall_seconds"] - case_seconds, WORKER_STARTUP_FLOOR)
        # the cores idle while this process ran the pilot: workers beyond them only take turns
        free = capacity(before, cpu_times())
        workers = min(workers, max(1, math.floor(free + 0.5)))
        meta["pilot"] = {"first_case_seconds": first["wall_seconds"], "case_seconds": case_seconds,
                         "startup_seconds": startup, "remaining": len(cases), "workers": workers,
                         "free_cores": round(free, 2)}
        if not parallel_pays(len(cases), workers, case_seconds, startup, shared=False, cores=free):
            meta["dispatch"] = ("serial after the pilot (workers would not pay)" if free >= 1.5 else
                                f"serial after the pilot (no idle core: {free:.1f} free)")
            for c in cases:
                yield [_here(fn, c)]
            return
    if not cases:
        return
    if backend == "processes":
        from joblib import Parallel, delayed
        from joblib.parallel import LokyBackend

        me = owner()
        # every worker watches this process from its start, also one that never gets a case
        loky = LokyBackend(initializer=watch_owner, initargs=(me,))
        if batch_size == "auto":  # joblib batches the one-case tasks by their measured times
            meta["dispatch"] = f"{workers} joblib workers, joblib's batching"
            par = Parallel(n_jobs=workers, backend=loky, return_as="generator_unordered", batch_size="auto")
            yield from par(delayed(run_batch)(fn, [c], me) for c in cases)
            return
        size = int(batch_size)
        meta["dispatch"] = f"{workers} joblib workers, batches of {size}"
        par = Parallel(n_jobs=workers, backend=loky, return_as="generator_unordered")
        yield from par(delayed(run_batch)(fn, b, me) for b in _batches(cases, size))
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
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        try:
            n_workers = workers or max(1, sum(client.nthreads().values()))
            size = batch_size_for(batch_size, len(cases), n_workers, case_seconds)
            meta["dispatch"] = f"{n_workers} dask workers, batches of {size}"
            who = owner() if cluster is not None else None  # a remote cluster's workers outlive us by design
            futures = [client.submit(run_batch, fn, b, who, pure=False) for b in _batches(cases, size)]
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def map_cases(fn, cases, backend: str = "processes", scheduler=None, n_jobs=None) -> list:
    """The records of ``fn`` over ``cases``, in case order (:func:`execute` with its pilot)."""
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    cases = list(cases)
    records = {}
    for recs in execute(fn, cases, backend, n_jobs, scheduler):
        for rec in recs:
            records[rec["id"]] = rec
    return [records[case_id(c)] for c in cases]


_BLAS_LOCK = threading.Lock()
_BLAS_STATE = {"depth": 0, "limiter": None}


@contextlib.contextmanager
def one_blas_thread():
    """Run BLAS on one thread inside the block (restored after the outermost one).

    A fit's matrices are small and its QRs tall and skinny: BLAS threads only wait on each other
    (docs/design.md §6.6).
    """
    with _BLAS_LOCK:
        st = _BLAS_STATE
        if st["depth"] == 0:
            import scipy.linalg.lapack  # noqa: F401 — SciPy's BLAS loaded before the scan, so that it is limited too
            from threadpoolctl import threadpool_limits

            st["limiter"] = threadpool_limits(limits=1, user_api="blas")
        st["depth"] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            st["depth"] -= 1
            if st["depth"] == 0:
                st["limiter"].restore_original_limits()
                st["limiter"] = None
