"""Parallel sweeps: same numbers on every backend, failures recorded, interrupted sweeps resumed."""

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ioc
from ioc.apps.sweep import _batch_size, case_id, load_results, parallel_pays, run_cases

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


def _sharing_case(case):
    """A case that tells where it ran; here (the sweep's process) it waits until a worker has run one."""
    marker = Path(case["marker"])
    if os.getpid() != case["parent"]:
        marker.touch()
        time.sleep(case.get("worker_sleep", 0.0))
        if case.get("die_in_worker"):
            os._exit(3)  # a worker that dies (killed, out of memory)
    else:
        if case["x"] >= case.get("interrupt_here", len(case["marker"]) + 10**6):
            raise KeyboardInterrupt  # Ctrl-C here, on the first case from this one on
        time.sleep(case.get("here_sleep", 0.0))
        waited = 0.0
        while case["x"] >= 2 and not marker.exists() and waited < 60:
            time.sleep(0.01)
            waited += 0.01
    return {"value": case["x"] ** 2, "pid": os.getpid()}


def _sharing_cases(tmp_path, n, **extra):
    return [dict({"x": x, "parent": os.getpid(), "marker": str(tmp_path / "worker-ran")}, **extra) for x in range(n)]


needs_two_cores = pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="sharing needs a second core")


@needs_two_cores
def test_shared_sweep_hands_cases_to_started_workers(tmp_path, monkeypatch):
    monkeypatch.setattr(ioc.apps.sweep, "parallel_pays", lambda *a, **k: True)
    cases = _sharing_cases(tmp_path, 12)
    records = run_cases(_sharing_case, cases, backend="processes", n_jobs=2, results_path=tmp_path / "r.json",
                        progress=False)
    assert [r["value"] for r in records] == [x * x for x in range(12)]
    pids = {r["pid"] for r in records}
    assert os.getpid() in pids and len(pids) == 2  # this process and one worker
    meta = json.loads((tmp_path / "r.json").read_text())["meta"]
    assert meta["dispatch"] == "this process and 1 worker"  # started before the first case
    assert meta["shared"]["here"] + meta["shared"]["workers"] == 12 and meta["shared"]["workers"] >= 1
    assert meta["shared"]["workers"] == sum(r["pid"] != os.getpid() for r in records)


def test_shared_sweep_stays_here_when_workers_would_not_pay(tmp_path):
    cases = [{"x": x} for x in range(6)]
    records = run_cases(_counting_case, cases, backend="processes", n_jobs=2, results_path=tmp_path / "r.json",
                        progress=False, early_start=False)
    assert [r["value"] for r in records] == [x * x for x in range(6)]
    meta = json.loads((tmp_path / "r.json").read_text())["meta"]
    assert meta["dispatch"] == "serial in this process (workers would not pay)"
    assert meta["shared"] == {"here": 6, "workers": 0, "both": 0}


@needs_two_cores
def test_shared_sweep_returns_every_record(tmp_path, monkeypatch):
    # many short cases on both sides, so that the workers' last tasks end around this process's last case
    monkeypatch.setattr(ioc.apps.sweep, "TASK_SECONDS", 0.0)  # one case per task: the most hand-overs
    for rep in range(3):
        cases = _sharing_cases(tmp_path / str(rep), 300, worker_sleep=0.001, here_sleep=0.001)
        (tmp_path / str(rep)).mkdir()
        records = run_cases(_sharing_case, cases, backend="processes", n_jobs=2, progress=False)
        assert [r["value"] for r in records] == [x * x for x in range(300)]
        assert len({r["pid"] for r in records}) == 2


@needs_two_cores
def test_shared_sweep_takes_back_the_cases_of_a_slow_worker(tmp_path):
    # the worker's cases take 5 s; this process runs them itself instead of waiting, and keeps its records
    cases = _sharing_cases(tmp_path, 6, worker_sleep=5.0)
    start = time.perf_counter()
    records = run_cases(_sharing_case, cases, backend="processes", n_jobs=2, results_path=tmp_path / "r.json",
                        progress=False)
    assert [r["value"] for r in records] == [x * x for x in range(6)]
    assert all(r["pid"] == os.getpid() for r in records)
    assert time.perf_counter() - start < 4.5  # not the 5 s of the worker's case (nor its start-up)
    meta = json.loads((tmp_path / "r.json").read_text())["meta"]
    assert meta["shared"]["here"] == 6 and meta["shared"]["workers"] == 0
    assert not _hand_out_threads()


def _hand_out_threads():
    import threading

    return [t for t in threading.enumerate() if t.name == "ioc-sweep-hand-out"]


@needs_two_cores
def test_shared_sweep_interrupted_here_keeps_what_finished(tmp_path, monkeypatch):
    monkeypatch.setattr(ioc.apps.sweep, "parallel_pays", lambda *a, **k: True)
    path = tmp_path / "r.json"
    cases = _sharing_cases(tmp_path, 40, interrupt_here=6, worker_sleep=0.05)
    with pytest.raises(KeyboardInterrupt):
        run_cases(_sharing_case, cases, backend="processes", n_jobs=2, results_path=path, progress=False)
    assert not _hand_out_threads()
    kept = load_results(path)
    assert {0, 1, 2} <= {r["case"]["x"] for r in kept} and len(kept) < 40
    assert all(r["value"] == r["case"]["x"] ** 2 for r in kept)


@needs_two_cores
def test_shared_sweep_raises_when_a_worker_dies(tmp_path, monkeypatch):
    monkeypatch.setattr(ioc.apps.sweep, "parallel_pays", lambda *a, **k: True)
    # the worker dies on its first case; this process takes 2 s over the others, loky notices in milliseconds
    cases = _sharing_cases(tmp_path, 40, die_in_worker=True, here_sleep=0.05)
    with pytest.raises(Exception, match="(?i)terminated"):
        run_cases(_sharing_case, cases, backend="processes", n_jobs=2, progress=False)
    assert not _hand_out_threads()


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


@needs_two_cores
def test_shared_and_joblib_sweeps_in_one_process(tmp_path, serial_records):
    # the shared queue's executor is its own: joblib's reusable one, before and after, still works
    for rep in range(2):
        (tmp_path / str(rep)).mkdir()
        shared = run_cases(_sharing_case, _sharing_cases(tmp_path / str(rep), 12), backend="processes", n_jobs=2,
                           progress=False)
        assert len({r["pid"] for r in shared}) == 2  # a worker took cases, and is idle at the end
        records = run_cases(noise_case, TINY, backend="processes", n_jobs=2, batch_size=1, pilot=False,
                            progress=False)
        _assert_same(records, serial_records)
    assert not _hand_out_threads()
