"""The most hostile user (issue 35): no spelling of a path, no concurrent run and no file loses an input.

Each test names what it defends: an output that is an input however spelled, concurrent writers,
workers outliving a killed sweep, files that never end or have no line breaks, numbers outside
the grammar, spent budgets, memory that runs out.
"""

import json
import os
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.io import write_csv, write_system

ROOT = Path(__file__).resolve().parents[1]
POSIX = os.name == "posix"


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A data file, its system and its truth (f16, noiseless)."""
    d = tmp_path_factory.mktemp("hostile")
    sc = ioc.get_scenario("f16-nondiagonal")
    write_csv(sc.dataset(), d / "run.csv")
    write_system(sc.system, d / "sys.json")
    ioc.io.write_json(sc.truth(), d / "truth.json")
    return d


def _copy(src: Path, dst: Path) -> Path:
    dst.write_bytes(src.read_bytes())
    return dst


def _cli(*argv, stdin=None, timeout=120):
    """The command in a process of its own: ``(exit code, stdout, stderr)``."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "ioc", *map(str, argv)], input=stdin, capture_output=True,
                       timeout=timeout, env=env, cwd=ROOT)
    return p.returncode, p.stdout.decode(errors="replace"), p.stderr.decode(errors="replace")


# --- one same-file rule for every input against every output ---------------------------------------------------

SPELLINGS = ["dotdot", "symlink", "hardlink"]


def _alias(path: Path, how: str, where: Path) -> Path:
    if how == "dotdot":
        return path.parent / ".." / path.parent.name / path.name
    alias = where / f"alias-{how}{path.suffix}"
    alias.unlink(missing_ok=True)
    if how == "symlink":
        alias.symlink_to(path)
    else:
        os.link(path, alias)
    return alias


@pytest.mark.skipif(not POSIX, reason="links")
@pytest.mark.parametrize("how", SPELLINGS)
@pytest.mark.parametrize("which", ["data", "system"])
def test_fit_json_never_overwrites_an_input_however_spelled(folder, tmp_path, capsys, how, which):
    data, system = _copy(folder / "run.csv", tmp_path / "run.csv"), _copy(folder / "sys.json", tmp_path / "sys.json")
    target = data if which == "data" else system
    before = target.read_bytes()
    code, out, err = run_cli(capsys, "fit", data, "--system", system, "--method", "oneshot",
                             "--json", _alias(target, how, tmp_path))
    assert code == 2, err
    assert_one_error_line(err)
    assert out == ""  # refused before any work
    assert target.read_bytes() == before


@pytest.mark.skipif(not POSIX, reason="links")
def test_a_directory_of_data_is_every_file_in_it(folder, tmp_path, capsys):
    (tmp_path / "logs").mkdir()
    data = _copy(folder / "run.csv", tmp_path / "logs" / "a.csv")
    before = data.read_bytes()
    code, _, err = run_cli(capsys, "fit", tmp_path / "logs", "--method", "oneshot", "--json",
                           _alias(data, "hardlink", tmp_path))
    assert code == 2, err
    assert data.read_bytes() == before


@pytest.mark.skipif(not POSIX, reason="links")
def test_simulate_outputs_are_distinct_however_spelled(tmp_path, capsys):
    out = tmp_path / "d.csv"
    out.write_text("keep\n")
    code, _, err = run_cli(capsys, "simulate", "f16-diagonal", "--out", out, "--truth-out",
                           _alias(out, "symlink", tmp_path))
    assert code == 2, err
    assert out.read_text() == "keep\n"


@pytest.mark.parametrize("name", ["results.json", "report.md"])
def test_compare_out_never_replaces_an_input_inside_the_folder(folder, tmp_path, capsys, name):
    out = tmp_path / "report"
    out.mkdir()
    truth = _copy(folder / "truth.json", out / name)
    before = truth.read_bytes()
    code, _, err = run_cli(capsys, "compare", folder / "run.csv", "--system", folder / "sys.json", "--truth", truth,
                           "--methods", "oneshot", "--out", out, "--quiet")
    assert code == 2, err
    assert_one_error_line(err)
    assert truth.read_bytes() == before


def test_a_sweep_refuses_to_write_over_an_input(tmp_path):
    from ioc.apps.sweep import run_cases

    source = tmp_path / "cases.json"
    source.write_text("{}")
    with pytest.raises(ioc.InputError):
        run_cases(_square, [{"x": 1}], backend="serial", results_path=tmp_path / "." / "cases.json",
                  inputs=[source], progress=False)
    assert source.read_text() == "{}"


def _square(case):
    return {"value": case["x"] ** 2}


# --- concurrent writers ------------------------------------------------------------------------------------------

SWEEP = textwrap.dedent("""
    import sys, time
    from ioc.apps.sweep import run_cases

    def slow(case):
        time.sleep(float(sys.argv[3]))
        return {"value": case["x"]}

    if __name__ == "__main__":
        first = int(sys.argv[2])
        run_cases(slow, [{"x": first + i} for i in range(int(sys.argv[4]))], backend=sys.argv[5], n_jobs=2,
                  pilot=False, batch_size=1, results_path=sys.argv[1], progress=False)
""")


def _sweep(script, results, first, seconds=0.05, count=6, backend="serial"):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, str(script), str(results), str(first), str(seconds), str(count), backend],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def test_two_sweeps_at_once_into_one_file_keep_every_record(tmp_path):
    script = tmp_path / "sweep_script.py"
    script.write_text(SWEEP)
    results = tmp_path / "results.json"
    a, b = _sweep(script, results, 0), _sweep(script, results, 100)
    for p in (a, b):
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()
    ids = [r["id"] for r in json.loads(results.read_text())["cases"]]
    assert len(ids) == len(set(ids)) == 12  # 6 + 6: no record lost, none twice


def test_a_report_folder_is_written_whole_or_not_at_all(folder, tmp_path, capsys, monkeypatch):
    out = tmp_path / "report"
    argv = ["compare", folder / "run.csv", "--system", folder / "sys.json", "--truth", folder / "truth.json",
            "--methods", "oneshot", "--out", out, "--quiet"]
    code, _, err = run_cli(capsys, *argv)
    assert code == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    assert "results.json" in before and "report.md" in before

    import ioc.apps.report as report

    def broken(comp, where):  # the figures fail after results.json was written
        raise ioc.errors.OutputError("the disk is full")

    monkeypatch.setattr(report, "_figures", broken)
    code, _, err = run_cli(capsys, *argv)
    assert code == 1, err
    after = {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")}
    assert after == before  # the earlier report, whole
    assert not [p for p in out.iterdir() if p.is_dir()]  # no staging folder left behind


def _children(pid):
    kids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(entry.name))
    return kids


def _alive(pid):
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_workers_die_with_a_killed_sweep(tmp_path):
    script = tmp_path / "sweep_script.py"
    script.write_text(SWEEP)
    results = tmp_path / "results.json"
    p = _sweep(script, results, 0, seconds=1.0, count=40, backend="processes")
    try:
        deadline = time.monotonic() + 120
        while not results.exists() and time.monotonic() < deadline:  # the workers are running cases
            time.sleep(0.2)
        assert results.exists()
        kids = _children(p.pid)
        assert kids
    finally:
        p.kill()
        p.wait()
    deadline = time.monotonic() + 30  # "a few seconds"; generous for a loaded machine
    while any(_alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [k for k in kids if _alive(k)]
    for k in left:  # do not leave them behind for the next test
        os.kill(k, 9)
    assert not left


# --- reader guards --------------------------------------------------------------------------------------------------

def test_a_line_without_line_breaks_is_refused_with_a_short_message(tmp_path):
    p = tmp_path / "long.csv"
    p.write_bytes(b"t,x1,u1\n0,1,2\n1," + b"1" * (20 << 20) + b",3\n2,3,4\n")
    code, out, err = _cli("fit", p, "--method", "oneshot")
    assert code == 2, err
    assert_one_error_line(err)
    assert len(err) < 1000


def test_an_error_while_pyarrow_reads_ahead_ends_the_command_with_its_exit_code(tmp_path):
    # pyarrow's read-ahead thread is made slow, so it is still inside a read when the parse error ends
    # the read: the command must wait for it, not abort at interpreter exit (SIGABRT, -6).
    p = tmp_path / "long.csv"
    p.write_bytes(b"t,x1,u1\n0,1,2\n1," + b"1" * (20 << 20) + b",3\n2,3,4\n")
    script = textwrap.dedent(f"""
        import sys, threading, time
        from ioc.data.formats import batches
        read = batches._Span.read
        def slow(self, *a):
            if threading.current_thread() is not threading.main_thread():
                time.sleep(0.3)
            return read(self, *a)
        batches._Span.read = slow
        from ioc.apps.cli import run
        sys.argv = ["ioc", "fit", {str(p)!r}, "--method", "oneshot"]
        sys.exit(run())
    """)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120, env=env, cwd=ROOT)
    err = r.stderr.decode(errors="replace")
    assert r.returncode == 2, err
    assert_one_error_line(err)


def test_a_header_without_line_breaks_is_refused_with_a_short_message(tmp_path):
    p = tmp_path / "header.csv"
    p.write_bytes(b"t,x1,u1," + b"x" * (20 << 20))
    code, out, err = _cli("fit", p, "--method", "oneshot")
    assert code == 2, err
    assert_one_error_line(err)
    assert len(err) < 1000


def test_a_bad_cell_is_shortened_in_the_message(tmp_path, capsys):
    p = tmp_path / "cell.csv"
    p.write_text("t,x1,u1\n0,1,2\n0.1," + "abc" * 100_000 + ",3\n0.2,3,4\n")
    code, _, err = run_cli(capsys, "fit", p, "--method", "oneshot")
    assert code == 2
    assert_one_error_line(err)
    assert "line 3" in err and len(err) < 1000


def test_a_long_line_is_read_exactly_and_refused_past_the_cap():
    """The careful reader keeps a line's blocks as pieces (linear) and stops reading at the cap."""
    from ioc.data.formats import text

    class Stream:
        name = "stream"

        def __init__(self, data):
            self.data, self.at = data, 0

        def read(self, n):
            out = self.data[self.at:self.at + n]
            self.at += len(out)
            return out

    size = 3 * text.BLOCK + 17
    lines = list(text._physical_lines(Stream(b"1" * size + b"\r\n2\r3")))
    assert [ln[2] for ln in lines] == [b"1" * size + b"\r\n", b"2\r", b"3"]
    assert [ln[:2] for ln in lines] == [(1, 0), (2, size + 2), (3, size + 4)]
    endless = Stream(b"1" * (4 * text.LINE_CAP))
    with pytest.raises(ioc.InputError, match="line 1 is longer than"):
        list(text._physical_lines(endless))
    assert endless.at <= text.LINE_CAP + 2 * text.BLOCK  # stopped at the cap, not at the end of the stream


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
@pytest.mark.parametrize("flag", ["DATA", "--system"])
def test_a_device_is_refused_not_read_forever(folder, flag):
    argv = ["fit", "/dev/zero", "--method", "oneshot"] if flag == "DATA" else \
        ["fit", folder / "run.csv", "--method", "oneshot", "--system", "/dev/zero"]
    code, _, err = _cli(*argv, timeout=60)
    assert code == 2, err
    assert_one_error_line(err)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    code, _, err = _cli("fit", fifo, "--method", "oneshot", timeout=60)
    assert code == 2, err
    assert_one_error_line(err)
    assert "'-'" in err  # says how to read standard input


def test_dash_reads_standard_input(folder):
    out_json = folder / "from-stdin.json"
    code, out, err = _cli("fit", "-", "--method", "oneshot", "--quiet", "--json", str(out_json),
                          stdin=(folder / "run.csv").read_bytes())
    assert code == 0, err
    assert json.loads(out_json.read_text())["converged"] is True


def test_dash_names_standard_input_in_errors():
    code, _, err = _cli("fit", "-", "--method", "oneshot", stdin=b"t,x1,u1\n0,1,2\n0.1,1_0,3\n0.2,1,2\n")
    assert code == 2, err
    assert_one_error_line(err)
    assert "<stdin>" in err and "line 3" in err and "ioc-stdin" not in err


@pytest.mark.parametrize("n, rows", [(1500, 30), (20000, 20)])
def test_fewer_samples_than_states_are_refused_before_any_fit(tmp_path, capsys, monkeypatch, n, rows):
    import ioc.pipeline

    def no_fit(*args, **kwargs):
        raise AssertionError("a fit was started")

    monkeypatch.setattr(ioc.pipeline, "fit", no_fit)
    rng = np.random.default_rng(0)
    p = tmp_path / "wide.csv"
    body = np.column_stack([np.arange(rows) * 0.01, rng.random((rows, n)).round(2), np.ones(rows)])
    header = ",".join(["t", *(f"x{i + 1}" for i in range(n)), "u1"])
    np.savetxt(p, body, delimiter=",", header=header, comments="", fmt="%.3g")
    code, _, err = run_cli(capsys, "fit", p, "--method", "oneshot")
    assert code == 3, err
    assert_one_error_line(err)
    assert str(n) in err


F16_A = "[[-1.01887, 0.90506, -0.00215], [0.82225, -1.07741, -0.17555], [0.0, 0.0, -1.0]]"
SYSTEMS = {
    "huge integer": '{"A": [[1' + "0" * 5000 + ']], "B": [[1]]}',
    "deep nesting": '{"A": ' + "[" * 100_000 + "]" * 100_000 + ', "B": [[1]]}',
    # the f16 system with one cell that np.array(..., float) would read as a number
    "a string cell": '{"A": ' + F16_A + ', "B": [[0.0], [0.0], ["1_0"]]}',
    "a boolean cell": '{"A": ' + F16_A + ', "B": [[false], [0.0], [1.0]]}',
}


@pytest.mark.parametrize("case", sorted(SYSTEMS))
def test_every_json_failure_is_exit_2(folder, tmp_path, capsys, case):
    p = tmp_path / "sys.json"
    text = SYSTEMS[case]
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    code, _, err = run_cli(capsys, "fit", folder / "run.csv", "--method", "oneshot", "--system", p)
    assert code == 2, err
    assert_one_error_line(err)


@pytest.mark.parametrize("case", ["huge integer", "deep nesting"])
def test_a_sweep_cannot_resume_from_a_broken_file_and_says_so(tmp_path, case):
    from ioc.apps.sweep import load_results

    p = tmp_path / "results.json"
    p.write_text(SYSTEMS[case])
    with pytest.raises(ioc.InputError):
        load_results(p)


@pytest.mark.parametrize("error", [MemoryError(), ImportError("x.so: failed to map segment from shared object"),
                                   OSError(12, "Cannot allocate memory")])
def test_out_of_memory_is_one_line_and_exit_4(folder, capsys, monkeypatch, error):
    import ioc.apps.cli as cli

    def no_memory(*args, **kwargs):
        raise error

    monkeypatch.setattr(cli, "_read_data", no_memory)
    code, _, err = run_cli(capsys, "fit", folder / "run.csv", "--method", "oneshot")
    assert code == 4
    assert_one_error_line(err)
    assert "memory" in err


# --- budgets do what the help says ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def servo(tmp_path_factory):
    d = tmp_path_factory.mktemp("servo")
    write_csv(ioc.get_scenario("dc-servo-200hz").dataset(), d / "d.csv")
    return d / "d.csv"


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    d = tmp_path_factory.mktemp("noisy")
    sc = ioc.get_scenario("f16-nondiagonal")
    write_csv(sc.dataset(noise=0.01), d / "d.csv")
    write_system(sc.system, d / "sys.json")
    return d


def _budget_result(capsys, tmp_path, *argv):
    out = tmp_path / "r.json"
    code, text, err = run_cli(capsys, "fit", *argv, "--quiet", "--json", out)
    assert code == 0, err
    return json.loads(out.read_text())


def test_hippocampal_spent_episode_budget_is_not_converged(servo, tmp_path, capsys):
    r = _budget_result(capsys, tmp_path, servo, "--method", "hippocampal", "--episodes", "1")
    assert r["converged"] is False and r["status"] == "not-converged"
    assert r["iterations"] == 1
    assert any("budget" in w for w in r["warnings"])


@pytest.mark.parametrize("objective", ["input", "state", "both"])
def test_trajectory_spent_iteration_budget_is_not_converged(noisy, tmp_path, capsys, objective):
    r = _budget_result(capsys, tmp_path, noisy / "d.csv", "--system", noisy / "sys.json", "--method", "trajectory",
                       "--max-iter", "1", "--objective", objective)
    assert r["converged"] is False and r["status"] == "not-converged"
    assert any("budget" in w for w in r["warnings"])


# --- one number grammar for every input path -----------------------------------------------------------------------

def _frame(x1):
    pd = pytest.importorskip("pandas")
    t = np.arange(6) * 0.1
    return pd.DataFrame({"t": t, "x1": x1, "u1": np.cos(t)})


# each one a number to Python's float: 10, 1, 1 (full-width) and 1.5 (after an em space)
@pytest.mark.parametrize("cell", ["1_0", "\u0661", "\uff11", "\u20031.5"])
def test_dataframe_string_cells_are_held_to_the_decimal_grammar(cell):
    x1 = ["0.5", "0.25", cell, "0.1", "0.05", "0.01"]
    with pytest.raises(ioc.InputError, match=r"row 2, column 'x1'"):
        ioc.Dataset(_frame(x1))


def test_dataframe_complex_columns_are_refused():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before: a ComplexWarning and the imaginary part dropped
        with pytest.raises(ioc.InputError, match="complex"):
            ioc.Dataset(_frame(np.linspace(1, 2, 6) + 0.5j))


@pytest.mark.parametrize("which", ["X", "U", "V"])
def test_complex_trajectory_arrays_are_refused(which):
    k = 6
    arrays = {"t": np.arange(k) * 0.1, "X": np.ones((k, 2)), "U": np.ones((k, 1)), "V": np.ones((k, 1))}
    arrays[which] = arrays[which] + 1e-3j
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ioc.InputError, match="complex"):
            ioc.Trajectory(**arrays)


def test_string_arrays_follow_the_grammar_and_name_the_cell():
    k = 5
    X = np.full((k, 2), "1.5")
    X[3, 1] = "1_5"
    with pytest.raises(ioc.InputError, match=r"X\[3, 1\]"):
        ioc.Trajectory(np.arange(k) * 0.1, X, np.ones((k, 1)))
    tr = ioc.Trajectory(np.arange(k) * 0.1, np.full((k, 2), "1.5"), np.ones((k, 1)))
    assert tr.X.dtype == float and (tr.X == 1.5).all()


@pytest.mark.parametrize("which", ["A", "B"])
def test_complex_systems_are_refused(which):
    A, B = np.array([[0.0, 1.0], [-2.0, -0.5]]), np.array([[0.0], [1.0]])
    mats = {"A": A, "B": B}
    mats[which] = mats[which] + 0j
    mats[which][0, 0] += 1e-9j
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ioc.InputError, match="complex"):
            ioc.LinearSystem(mats["A"], mats["B"])


def test_a_system_file_with_complex_npz_arrays_is_refused(tmp_path):
    p = tmp_path / "sys.npz"
    np.savez(p, A=np.eye(2) * (1 + 1j), B=np.ones((2, 1)))
    with pytest.raises(ioc.InputError, match="'A'"):
        ioc.read_system(p)
