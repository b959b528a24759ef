"""Parallel sweeps: same numbers on every backend, failures recorded, interrupted sweeps resumed."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import ioc
from ioc.apps.sweep import case_id, load_results, run_cases
from ioc.core.parallel import batch_size_for as _batch_size
from ioc.core.parallel import parallel_pays

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
from cases import noise_case  # noqa: E402

TINY = [{"scenario": "f16-nondiagonal", "noise": nz, "seed": s, "method": m}
        for nz in (0.0, 0.01) for s in (0, 1) for m in ("oneshot", "utility-ls")]
METRICS = ("S_error", "R_error", "gain_error", "gain_error_true")


def _numbers(records):
    return {r["id"]: tuple(r[k] for k in METRICS) for r in records}


@pytest.fixture(scope="module")
def serial_records():
    return run_cases(noise_case, TINY, backend="serial", progress=False)


def test_serial_sweep_gives_answers(serial_records):
    assert len(serial_records) == 8
    assert all(r["status"] == "ok" for r in serial_records), [r.get("reason") for r in serial_records]
    clean = [r for r in serial_records if r["case"]["noise"] == 0.0]
    assert max(r["S_error"] for r in clean) <= 1e-6
    noisy = [r for r in serial_records if r["case"]["noise"] == 0.01]
    assert min(r["S_error"] for r in noisy) > max(r["S_error"] for r in clean)


def _assert_same(records, serial_records):
    a, b = _numbers(serial_records), _numbers(records)
    assert list(b) == list(a)  # same cases, in case order
    assert [r["status"] for r in records] == [r["status"] for r in serial_records]
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=0)


@pytest.mark.parametrize("n_jobs, batch_size, pilot", [(2, 1, False), (4, 3, False), (2, "auto", True)])
def test_joblib_processes_give_the_same_numbers(serial_records, n_jobs, batch_size, pilot):
    """Same records whatever the workers (4 > the cores is capped), the batching and the pilot."""
    records = run_cases(noise_case, TINY, backend="processes", n_jobs=n_jobs, batch_size=batch_size, pilot=pilot,
                        progress=False)
    _assert_same(records, serial_records)


def test_dask_local_cluster_gives_the_same_numbers(serial_records):
    pytest.importorskip("distributed")
    records = run_cases(noise_case, TINY, backend="dask", n_jobs=2, batch_size=3, pilot=False, progress=False)
    _assert_same(records, serial_records)


def test_batches_are_written_incrementally_and_resumed(tmp_path):
    path = tmp_path / "results.json"
    cases = [{"x": x} for x in range(7)]
    records = run_cases(_counting_case, cases[:4], backend="processes", n_jobs=2, batch_size=3, pilot=False,
                        results_path=path, progress=False)
    assert [r["value"] for r in records] == [0, 1, 4, 9]
    assert json.loads(path.read_text())["meta"]["dispatch"] == "2 joblib workers, batches of 3"
    records = run_cases(_counting_case, cases, backend="processes", n_jobs=2, batch_size=2, pilot=False,
                        results_path=path, resume=True, progress=False)
    assert [r["value"] for r in records] == [x * x for x in range(7)]
    assert [r["id"] for r in load_results(path)] == [case_id(c) for c in cases]


def test_parallel_only_when_it_pays():
    # Shared (this process goes on while the workers start): 14 cases of 0.5 s on 2 processes,
    # 7 s serially against 2 s start-up + 5 s / 2 = 4.5 s: workers.
    assert parallel_pays(14, 2, 0.5, 2.0)
    # 14 cases of 0.2 s: 2.8 s against 2 s + 0.8 s / 2 = 2.4 s saves less than a fifth: serial.
    assert not parallel_pays(14, 2, 0.2, 2.0)
    assert not parallel_pays(6, 2, 0.5, 2.0)  # 3 s against 2.5 s
    # A LocalCluster's workers pay their start-up before the first case: 2 s + 3 · 0.5 s against 3 s.
    assert not parallel_pays(6, 2, 0.5, 2.0, shared=False) and parallel_pays(20, 2, 0.5, 2.0, shared=False)
    assert not parallel_pays(100, 1, 10.0, 0.0) and not parallel_pays(1, 4, 10.0, 0.0)


def test_auto_batches():
    assert _batch_size(5, 100, 2, None) == 5
    assert _batch_size("auto", 100, 2, None) == 13              # 4 batches per worker
    assert _batch_size("auto", 100, 2, 0.2) == 5                # 1 s of work
    assert _batch_size("auto", 100, 2, 0.01) == 13              # but at least 4 batches per worker
    assert _batch_size("auto", 100, 2, 60.0) == 1
    assert _batch_size("auto", 100, 2, 0.005, 0.02) == 4       # the shared queue's 20 ms of work
    assert _batch_size("auto", 10, 2, 0.0001, 0.02) == 2       # at least 4 per worker there too
    with pytest.raises(ioc.InputError, match="batch_size"):
        run_cases(_counting_case, [{"x": 1}], backend="processes", batch_size=0)


CALLS = []
INTERRUPT = {"at": None}


def _counting_case(case):
    if case.get("explode"):
        raise ValueError("this case is broken")
    if case["x"] == INTERRUPT["at"]:
        raise KeyboardInterrupt  # an interruption (Ctrl-C), not a case failure: it stops the sweep
    CALLS.append(case["x"])
    return {"value": case["x"] ** 2}


def test_failed_case_is_recorded_and_sweep_goes_on(tmp_path):
    cases = [{"x": 1}, {"x": 2, "explode": True}, {"x": 3}]
    records = run_cases(_counting_case, cases, backend="serial", results_path=tmp_path / "r.json", progress=False)
    assert [r["status"] for r in records] == ["ok", "error", "ok"]
    assert "this case is broken" in records[1]["error"]
    assert json.loads((tmp_path / "r.json").read_text())["cases"][2]["value"] == 9


def test_interrupted_sweep_resumes_with_only_the_missing_cases(tmp_path):
    path = tmp_path / "results.json"
    cases = [{"x": x} for x in range(6)]
    CALLS.clear()
    INTERRUPT["at"] = 3
    try:
        with pytest.raises(KeyboardInterrupt):
            run_cases(_counting_case, cases, backend="serial", results_path=path, progress=False)
    finally:
        INTERRUPT["at"] = None
    assert [r["case"]["x"] for r in load_results(path)] == [0, 1, 2]  # kept what it finished
    CALLS.clear()
    records = run_cases(_counting_case, cases, backend="serial", results_path=path, resume=True, progress=False)
    assert CALLS == [3, 4, 5]
    assert [r["value"] for r in records] == [x * x for x in range(6)]
    assert [r["id"] for r in load_results(path)] == [case_id(c) for c in cases]


def test_bad_backend_and_duplicate_cases_are_input_errors():
    import ioc

    with pytest.raises(ioc.InputError, match="backend"):
        run_cases(_counting_case, [{"x": 1}], backend="threads")
    with pytest.raises(ioc.InputError, match="same parameters"):
        run_cases(_counting_case, [{"x": 1}, {"x": 1}], backend="serial")


def _nested_case(case):
    """A case whose own sweep (a fit's refits, say) must run serially: the outer sweep fills the cores."""
    path = Path(case["dir"]) / f"inner-{case['x']}.json"
    run_cases(_counting_case, [{"x": 1}, {"x": 2}], backend="processes", n_jobs=2, pilot=False, results_path=path,
              progress=False)
    return {"inner": json.loads(path.read_text())["meta"]["dispatch"], "pid": os.getpid()}


def test_a_sweep_inside_a_workers_case_runs_serially(tmp_path):
    cases = [{"x": x, "dir": str(tmp_path)} for x in range(3)]
    records = run_cases(_nested_case, cases, backend="processes", n_jobs=2, batch_size=1, pilot=False,
                        progress=False)
    assert all(r["pid"] != os.getpid() for r in records)
    assert [r["inner"] for r in records] == ["serial"] * 3


@pytest.mark.parametrize("shared", [True, False])
@pytest.mark.parametrize("remaining, workers, case_seconds, startup", [
    (2, 2, 0.01, 0.0), (14, 2, 0.5, 2.0), (1000, 2, 10.0, 0.0), (1000, 8, 10.0, 0.0), (7, 4, 3.0, 0.1)])
def test_workers_on_cores_others_keep_busy_never_pay(remaining, workers, case_seconds, startup, shared):
    # Workers that only take turns on this process's one core are never faster than serial (issue 32) ...
    assert not parallel_pays(remaining, workers, case_seconds, startup, shared=shared, cores=1.0)
    # ... and free cores count as before: the measure alone decides
    assert parallel_pays(remaining, workers, case_seconds, startup, shared=shared, cores=workers) == \
        parallel_pays(remaining, workers, case_seconds, startup, shared=shared)


def test_free_cores_are_read_from_the_idle_time_or_the_load(monkeypatch):
    import ioc.core.parallel as parallel

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    # idle ticks over total ticks of both CPUs, while this process kept one busy
    assert parallel.capacity((0, 0), (0, 200), cores=2) == 1.0  # the other core busy too
    assert parallel.capacity((0, 0), (100, 200), cores=2) == 2.0  # the other core idle
    assert parallel.capacity((0, 0), (50, 200), cores=2) == 1.5
    assert parallel.capacity((0, 0), (100, 200), cores=1) == 1.0  # at most the cores it may run on
    # too short a stretch to read: the load average, in which this process counts as one
    monkeypatch.setattr(os, "getloadavg", lambda: (2.0, 2.0, 2.0))
    assert parallel.capacity((0, 0), (1, 2), cores=2) == 1.0
    monkeypatch.setattr(os, "getloadavg", lambda: (0.3, 0.3, 0.3))
    assert parallel.capacity(cores=2) == 2.0


def _sleep_case(case):
    import time

    time.sleep(0.1)
    return {"x": case["x"]}


def test_a_sweep_on_a_busy_machine_stays_serial(monkeypatch):
    # Cases that would pay on idle cores (no start-up to speak of), on a machine whose other cores are busy.
    import ioc.core.parallel as parallel

    monkeypatch.setattr(parallel, "WORKER_STARTUP_FLOOR", 0.0)
    monkeypatch.setattr(parallel, "available_cores", lambda: 2)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    cases = [{"x": i} for i in range(8)]
    ticks = iter([(0, 0), (0, 1000)])  # no idle tick while the pilot ran
    monkeypatch.setattr(parallel, "cpu_times", lambda: next(ticks))
    meta = {}
    records = [r for recs in parallel.execute(_sleep_case, cases, "processes", 2, None, meta=meta) for r in recs]
    assert sorted(r["x"] for r in records) == list(range(8))
    assert meta["dispatch"].startswith("serial") and meta["pilot"]["free_cores"] == 1.0
    assert parallel.parallel_pays(6, 2, 0.1, 0.0, shared=False)  # on idle cores the same cases would pay


def _depth_case(case):
    from ioc.core.parallel import serial_depth

    return {"x": case["x"], "depth": serial_depth()}


def test_cases_kept_in_this_process_run_their_own_sweeps_serially(monkeypatch):
    # The pilot's cases and those a busy machine keeps here run as the serial backend's and a worker's do:
    # a fit's refits inside them start no workers of their own (they made such a sweep 0.91x serial, issue 32).
    import ioc.core.parallel as parallel

    monkeypatch.setattr(parallel, "available_cores", lambda: 2)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    ticks = iter([(0, 0), (0, 1000)])  # no idle tick while the pilot ran
    monkeypatch.setattr(parallel, "cpu_times", lambda: next(ticks))
    meta = {}
    records = [r for recs in parallel.execute(_depth_case, [{"x": i} for i in range(5)], "processes", 2, None,
                                              meta=meta) for r in recs]
    assert meta["dispatch"].startswith("serial")
    assert sorted(r["x"] for r in records) == list(range(5))
    assert all(r["depth"] >= 1 for r in records)
    assert parallel.serial_depth() == 0  # and restored afterwards
