"""Command line and file contracts (docs/design.md §5)."""

import json
import os
import subprocess
import sys
import types

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.data.scenarios import PAPER_F16_NONDIAGONAL
from ioc.io import read_csv, read_system, read_truth, write_csv


def test_scenarios_lists_every_builtin(capsys):
    code, out, _ = run_cli(capsys, "scenarios")
    assert code == 0
    for name in ("f16-diagonal", "f16-nondiagonal", "f16-diagonal-expert-utility",
                 "f16-nondiagonal-expert-utility", "cartpole-unstable", "two-mass-mimo"):
        assert name in out


def test_simulate_writes_contract_files(tmp_path, capsys):
    d, s, t = tmp_path / "d.csv", tmp_path / "s.json", tmp_path / "t.json"
    code, out, err = run_cli(capsys, "simulate", "f16-nondiagonal", "--out", d, "--system-out", s, "--truth-out", t)
    assert code == 0, err
    header = [ln for ln in d.read_text().splitlines() if not ln.startswith("#")][0].split(",")
    assert header == ["trajectory", "t", "x1", "x2", "x3", "u1", "v1", "xi"]
    sysobj = json.loads(s.read_text())
    np.testing.assert_allclose(sysobj["A"], ioc.get_scenario("f16-nondiagonal").system.A)
    truth = json.loads(t.read_text())
    assert set(truth) == {"S", "R", "K", "P"}
    np.testing.assert_allclose(np.round(truth["P"], 4), PAPER_F16_NONDIAGONAL["P"])
    np.testing.assert_allclose(read_truth(t)["K"], truth["K"])
    assert read_system(s).n == 3


def test_csv_round_trip_is_exact(tmp_path):
    ds = ioc.get_scenario("two-mass-mimo").dataset(noise=0.01)
    write_csv(ds, tmp_path / "d.csv")
    back = read_csv(tmp_path / "d.csv")
    assert len(back) == len(ds)
    for a, b in zip(ds, back):
        for f in ("t", "X", "U", "V"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        np.testing.assert_array_equal(a.xi, b.xi)
        assert a.name == b.name


def test_csv_with_partial_utility_comments_and_column_order(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("# a comment\nu1,t,x2,x1,xi\n0.5,0,1,2,\n0.4,0.1,1,2,3.5\n# mid comment\n0.3,0.2,1,2,\n")
    ds = read_csv(p)
    tr = ds[0]
    np.testing.assert_array_equal(tr.X[:, 0], [2, 2, 2])
    assert tr.utility_mask.tolist() == [False, True, False]
    assert tr.V is None


def test_npz_system_file(tmp_path):
    np.savez(tmp_path / "s.npz", A=np.eye(2), B=np.ones((2, 1)))
    assert read_system(tmp_path / "s.npz").m == 1


GOOD = "t,x1,x2,u1\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n"
BAD_CSVS = {
    "missing column": ("t,x1,u1\n0,1,1\n".replace("u1", "y1"), "unknown column"),
    "no input column": ("t,x1,x2\n0,1,2\n0.1,1,2\n0.2,1,2\n", "no u1"),
    "nan in x": ("t,x1,x2,u1\n0,1,2,3\n0.1,nan,2,3\n0.2,1,2,3\n", "line 3, column 'x1'"),
    "empty x cell": ("t,x1,x2,u1\n0,1,2,3\n0.1,,2,3\n0.2,1,2,3\n", "line 3, column 'x1': empty"),
    "non-increasing t": ("t,x1,x2,u1\n0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n", "strictly increasing"),
    "x/u count mismatch": ("t,x1,x2,u1,v1,v2\n0,1,2,3,0,0\n0.1,1,2,3,0,0\n0.2,1,2,3,0,0\n", "2 probe columns"),
    "single sample": ("t,x1,x2,u1\n0,1,2,3\n", "at least 3"),
    "gap in x": ("t,x1,x3,u1\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n", "x2 is missing"),
    "duplicate column": ("t,x1,x1,u1\n0,1,2,3\n", "duplicate column"),
    "text cell": ("t,x1,x2,u1\n0,1,2,3\n0.1,1,abc,3\n0.2,1,2,3\n", "'abc' is not a number"),
    "ragged row": ("t,x1,x2,u1\n0,1,2,3\n0.1,1,2\n0.2,1,2,3\n", "line 3 has 3 cells"),
    "empty file": ("", "empty file"),
    "header only": ("t,x1,u1\n", "no data rows"),
    "huge number": ("t,x1,x2,u1\n0,1,2,3\n0.1,1e400,2,3\n0.2,1,2,3\n", "non-finite"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSVS))
def test_bad_csv_exits_2_with_one_error_line(case, tmp_path, capsys):
    text, match = BAD_CSVS[case]
    p = tmp_path / "bad.csv"
    p.write_text(text)
    code, out, err = run_cli(capsys, "fit", p, "--method", "oneshot")
    assert code == 2
    assert_one_error_line(err)
    assert match in err


def test_good_csv_reads(tmp_path):
    p = tmp_path / "good.csv"
    p.write_text(GOOD)
    assert read_csv(p).n == 2


def test_binary_garbage_and_missing_files(tmp_path, capsys):
    p = tmp_path / "junk.csv"
    p.write_bytes(bytes(range(256)) * 4)
    code, _, err = run_cli(capsys, "fit", p, "--method", "oneshot")
    assert code == 2 and "binary" in err
    assert_one_error_line(err)
    code, _, err = run_cli(capsys, "fit", tmp_path / "nope.csv", "--method", "oneshot")
    assert code == 2 and "no such file" in err


@pytest.mark.parametrize("content, match", [
    ("{not json", "not valid JSON"), ('{"A": [[1]]}', "missing 'B'"), ("[1, 2]", "JSON object"),
    ('{"A": [[1, 2]], "B": [[1]]}', "square"), ('{"A": [["x"]], "B": [[1]]}', "not a numeric matrix"),
])
def test_bad_system_file_exits_2(content, match, tmp_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text(GOOD)
    s = tmp_path / "s.json"
    s.write_text(content)
    code, _, err = run_cli(capsys, "fit", data, "--method", "sdp", "--system", s)
    assert code == 2
    assert_one_error_line(err)
    assert match in err


def test_usage_errors_exit_2(capsys):
    for argv in (["simulate", "no-such-scenario", "--out", "x.csv"], ["fit"], ["frobnicate"],
                 ["simulate", "f16-diagonal", "--out", "x.csv", "--noise", "-1"]):
        code, _, err = run_cli(capsys, *argv)
        assert code == 2, argv
        assert_one_error_line(err)


def test_python_dash_m_entry_point_has_no_traceback(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text(BAD_CSVS["nan in x"][0])
    proc = subprocess.run([sys.executable, "-m", "ioc", "fit", str(p), "--method", "oneshot"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert_one_error_line(proc.stderr)
    proc = subprocess.run([sys.executable, "-m", "ioc", "scenarios"], capture_output=True, text=True)
    assert proc.returncode == 0 and "f16-diagonal" in proc.stdout


def test_cli_start_up_does_not_import_heavy_solvers():
    heavy = "('cvxpy', 'casadi', 'control', 'matplotlib')"
    code = (f"import sys, ioc.apps.cli; ioc.apps.cli.build_parser(); "
            f"print(sorted(m for m in {heavy} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr



def test_a_oneshot_fit_imports_no_module_it_does_not_use(tmp_path):
    # `ioc fit --method oneshot` reads a CSV, fits, certifies and writes: no convex or NLP solver, plotting,
    # python-control, DataFrame library, Dask, pyarrow.compute, nor any SciPy beyond linalg and special
    data, out = tmp_path / "d.csv", tmp_path / "out.json"
    write_csv(ioc.get_scenario("f16-nondiagonal").dataset(), data)
    unused = ("cvxpy", "casadi", "control", "matplotlib", "pandas", "dask", "pyarrow.compute", "pyarrow.dataset",
              "scipy.stats", "scipy.optimize", "scipy.signal", "scipy.integrate", "scipy.interpolate", "scipy.spatial")
    code = (f"import sys; from ioc.apps.cli import main; code = main(['fit', {str(data)!r}, '--method', 'oneshot', "
            f"'--json', {str(out)!r}, '--quiet']); print(); "
            f"print(code, sorted(m for m in {unused!r} if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.strip().splitlines()[-1] == "0 []", proc.stdout + proc.stderr
    assert json.loads(out.read_text())["method"] == "oneshot"


def _python(code, **env):
    from ioc.core.parallel import THREAD_VARS as _THREAD_VARS

    environ = {k: v for k, v in os.environ.items() if k not in _THREAD_VARS}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**environ, **env})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_import_ioc_loads_no_numpy_and_keeps_its_names():
    # the package loads its names on first use, so the command can set up BLAS before NumPy loads
    assert _python("import sys, ioc; print('numpy' in sys.modules)") == "False"
    # the module ioc.apps.comparison imported first must not replace the function ioc.compare
    code = ("import ioc.apps.comparison, ioc, types; import ioc.apps.comparison as c; "
            "print(callable(ioc.compare), isinstance(ioc.compare, types.FunctionType), c.compare is ioc.compare, "
            "ioc.io.__name__, ioc.fit.__module__)")
    assert _python(code) == "True True True ioc.io ioc.pipeline"
    assert _python("import ioc; print(sorted(set(ioc.__all__) - set(dir(ioc))))") == "[]"
    submodules = "import ioc; print(ioc.pipeline.Problem.__module__, ioc.methods.__name__)"
    assert _python(submodules) == "ioc.methods.problem ioc.methods"
    code = "from ioc import InputError, compare, get_scenario; print(compare.__module__)"
    assert _python(code) == "ioc.apps.comparison"
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        ioc.nonexistent  # noqa: B018


def test_the_package_pickles_by_name():
    # a function sent to joblib or Dask workers carries the modules it refers to by name (a plain module)
    cloudpickle = pytest.importorskip("cloudpickle")
    assert type(ioc) is types.ModuleType and cloudpickle.loads(cloudpickle.dumps(ioc)) is ioc

    def uses_the_package():
        return ioc.fit

    assert cloudpickle.loads(cloudpickle.dumps(uses_the_package))() is ioc.fit


def test_the_command_runs_blas_on_one_thread_unless_told_otherwise():
    code = ("import os, ioc.apps.cli; ioc.apps.cli._one_blas_thread(); import numpy; "
            "print(os.environ.get('OPENBLAS_NUM_THREADS'))")
    assert _python(code) == "1"
    assert _python(code, OPENBLAS_NUM_THREADS="3") == "3"  # the user's setting is kept
    assert _python(code, OMP_NUM_THREADS="2") == "None"  # OpenBLAS's fallback: the user's choice too
    # NumPy already loaded (a script calling main() in its own process): the environment is left alone
    late = ("import numpy, os, ioc.apps.cli; ioc.apps.cli._one_blas_thread(); "
            "print(os.environ.get('OPENBLAS_NUM_THREADS'))")
    assert _python(late) == "None"


# ---- issue 15: outputs checked before any work, atomic writes, pipes and full disks ---------------

@pytest.fixture(scope="module")
def f16_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    sc = ioc.get_scenario("f16-nondiagonal")
    write_csv(sc.dataset(), d / "d.csv")
    ioc.io.write_system(sc.system, d / "sys.json")
    return d / "d.csv"


@pytest.mark.parametrize("argv, match", [
    (["fit", "{data}", "--method", "oneshot", "--json", "{dir}"], "is a folder"),
    (["fit", "{data}", "--method", "oneshot", "--json", "/nonexistent/r.json"], "does not exist"),
    (["fit", "{data}", "--method", "oneshot", "--json", ""], "empty"),
    (["compare", "{data}", "--methods", "oneshot", "--out", "{file}"], "not a folder"),
    (["simulate", "f16-diagonal", "--out", "{dir}"], "is a folder"),
    (["simulate", "f16-diagonal", "--out", "{dir}/ok.csv", "--system-out", "{dir}/missing/s.json"], "does not exist"),
    (["simulate", "f16-diagonal", "--out", "{file}", "--truth-out", "{file}"], "name the same file"),
    (["fit", "{file}", "--method", "oneshot", "--json", "{file}"], "name the same file"),
])
def test_outputs_are_checked_before_any_work(argv, match, f16_csv, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep me\n")
    argv = [a.format(data=f16_csv, dir=tmp_path, file=afile) for a in argv]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2, err
    assert_one_error_line(err)
    assert match in err
    assert out == ""  # nothing was fitted, simulated or printed
    assert not (tmp_path / "ok.csv").exists()
    assert afile.read_text() == "keep me\n"


def test_atomic_writes_use_unique_temporary_names_and_keep_the_old_file_on_failure(tmp_path):
    from ioc.core.outputs import atomic_path, atomic_write_text

    target = tmp_path / "r.json"
    target.write_text("old")
    with atomic_path(target) as a, atomic_path(target) as b:
        assert a != b and a.parent == b.parent == tmp_path
        a.write_text("from a")
        b.write_text("from b")
    assert target.read_text() == "from a"  # b replaced first, then a: both complete, neither collided
    with pytest.raises(RuntimeError):
        with atomic_path(target) as c:
            c.write_text("half")
            raise RuntimeError
    assert target.read_text() == "from a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary left behind
    atomic_write_text(target, "new")
    assert target.read_text() == "new"


def test_concurrent_sweep_writes_do_not_share_a_temporary_name(tmp_path, monkeypatch):
    import ioc.apps.sweep as sweep

    names = []
    real = os.replace

    def spy(src, dst):
        names.append(str(src))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    sweep._write(tmp_path / "results.json", {"a": {"id": "a"}}, ["a"], {})
    sweep._write(tmp_path / "results.json", {"b": {"id": "b"}}, ["b"], {})
    assert len(names) == 2 and names[0] != names[1]
    # merge on write: the second writer keeps the first one's record
    assert json.loads((tmp_path / "results.json").read_text())["cases"] == [{"id": "b"}, {"id": "a"}]


def test_report_folder_keeps_other_files_and_loses_stale_figures(f16_csv, tmp_path, capsys):
    out = tmp_path / "rep"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "hippocampal_convergence.png").write_bytes(b"stale")
    (out / "heatmaps.png").write_bytes(b"stale")
    code, _, err = run_cli(capsys, "compare", f16_csv, "--methods", "oneshot", "--out", out, "--quiet")
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "mine"
    assert not (out / "hippocampal_convergence.png").exists()  # this run has no hippocampal row
    assert not (out / "heatmaps.png").exists()  # and no truth to draw against
    assert (out / "report.md").exists() and (out / "errors_times.png").exists()


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_a_full_device_is_a_clean_error(f16_csv, capsys):
    code, _, err = run_cli(capsys, "fit", f16_csv, "--method", "oneshot", "--json", "/dev/full")
    assert code == 1
    assert_one_error_line(err)
    assert "internal error" not in err and "/dev/full" in err
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "ioc", "fit", str(f16_csv), "--method", "oneshot"],
                              stdout=full, stderr=subprocess.PIPE, text=True)
    assert proc.returncode == 1
    assert_one_error_line(proc.stderr)
    assert "Exception ignored" not in proc.stderr


def test_a_closed_pipe_ends_quietly(f16_csv):
    proc = subprocess.Popen([sys.executable, "-m", "ioc", "fit", str(f16_csv), "--method", "oneshot"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # like `| head -0`: the reader is gone before the summary is printed
    err = proc.stderr.read()
    proc.wait()
    assert "BrokenPipeError" not in err and "Traceback" not in err and "Exception ignored" not in err, err
    assert proc.returncode == 141
    shell = subprocess.run(f"{sys.executable} -m ioc fit {f16_csv} --method oneshot | head -4", shell=True,
                           capture_output=True, text=True)
    assert len(shell.stdout.splitlines()) == 4 and "Error" not in shell.stderr, shell.stderr


def test_output_flags_have_help(capsys):
    for cmd, flags in (("simulate", ("--seed", "--noise", "--out", "--system-out", "--truth-out")),
                       ("compare", ("--seed", "--noise", "--truth", "--out", "--dt", "--columns")),
                       ("fit", ("--json", "--dt", "--columns"))):
        with pytest.raises(SystemExit):
            run_cli(capsys, cmd, "--help")
        text = capsys.readouterr().out
        for flag in flags:
            line = next(ln for ln in text.splitlines() if ln.strip().startswith(flag))
            rest = line.strip()[len(flag):].split(maxsplit=1)
            assert len(rest) == 2 or text.split(line, 1)[1].lstrip("\n").startswith(" " * 10), (cmd, flag)


# ---- issue 15: library wording in Python, command-line wording in flags -------------------------

def test_library_speaks_python_and_the_cli_speaks_flags(tmp_path, capsys):
    sc = ioc.get_scenario("f16-nondiagonal")
    bare = ioc.Dataset(tuple(ioc.Trajectory(tr.t, tr.X, tr.U, tr.V, None, tr.name) for tr in sc.dataset()))
    with pytest.raises(ioc.NotIdentifiableError) as lib:
        ioc.fit(bare, "oneshot")
    assert "normalize='trace'" in str(lib.value) and "--normalize" not in str(lib.value)
    with pytest.raises(ioc.InputError) as lib:
        ioc.fit(bare, "sdp")
    assert "system=" in str(lib.value) and "--system" not in str(lib.value)
    with pytest.raises(ioc.InputError) as lib:
        ioc.fit(sc.dataset(), "oneshot", normalize="fixed")
    assert "R_fixed=" in str(lib.value) and "--R-fixed" not in str(lib.value)
    write_csv(bare, tmp_path / "bare.csv")
    code, _, err = run_cli(capsys, "fit", tmp_path / "bare.csv", "--method", "oneshot")
    assert code == 3
    assert "--normalize trace" in err and "normalize='trace'" not in err
    code, _, err = run_cli(capsys, "fit", tmp_path / "bare.csv", "--method", "oneshot", "--normalize", "fixed")
    assert code == 2 and "--R-fixed" in err and "R_fixed=" not in err


# ---- issue 15: --dt and --columns ---------------------------------------------------------------

@pytest.fixture(scope="module")
def servo_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("servo")
    write_csv(ioc.get_scenario("dc-servo-200hz").dataset(), d / "servo.csv")
    return d / "servo.csv"


def test_dt_declares_discrete_time_data(servo_csv, tmp_path, capsys):
    sc = ioc.get_scenario("dc-servo-200hz")
    code, out, err = run_cli(capsys, "fit", servo_csv, "--method", "oneshot", "--dt", sc.system.dt,
                             "--json", tmp_path / "r.json")
    assert code == 0, err
    S = np.array(json.loads((tmp_path / "r.json").read_text())["S"])
    assert np.linalg.norm(S - sc.truth()["S"]) <= 1e-6 * np.linalg.norm(sc.truth()["S"])
    code, _, err = run_cli(capsys, "fit", servo_csv, "--method", "oneshot", "--dt", 2 * sc.system.dt)
    assert code == 2
    assert_one_error_line(err)
    assert "--dt 0.01" in err and "step" in err
    code, _, err = run_cli(capsys, "compare", servo_csv, "--methods", "oneshot", "--dt", 2 * sc.system.dt, "--quiet")
    assert code == 2 and "--dt" in err
    code, _, err = run_cli(capsys, "fit", servo_csv, "--method", "oneshot", "--dt", "-1")
    assert code == 2


def test_columns_rename_the_files_header(f16_csv, tmp_path, capsys):
    text = f16_csv.read_text().replace("trajectory,t,x1,x2,x3,u1,v1,xi", "run,time,alpha,q,theta,force,probe,cost",
                                       1)
    renamed = tmp_path / "renamed.csv"
    renamed.write_text(text)
    mapping = "trajectory=run,t=time,x1=alpha,x2=q,x3=theta,u1=force,v1=probe,xi=cost"
    code, _, err = run_cli(capsys, "fit", renamed, "--method", "oneshot", "--columns", mapping,
                           "--json", tmp_path / "a.json")
    assert code == 0, err
    code, _, err = run_cli(capsys, "fit", f16_csv, "--method", "oneshot", "--json", tmp_path / "b.json")
    a, b = (json.loads((tmp_path / f).read_text()) for f in ("a.json", "b.json"))
    np.testing.assert_allclose(a["S"], b["S"], rtol=1e-12)
    code, _, err = run_cli(capsys, "compare", renamed, "--methods", "oneshot", "--columns", mapping, "--quiet")
    assert code == 0, err
    for bad, match in (("t=nope", "'nope', which is not in the header"), ("t", "ours=theirs"),
                       ("z1=time", "not one of our column names")):
        code, _, err = run_cli(capsys, "fit", renamed, "--method", "oneshot", "--columns", bad)
        assert code == 2 and match in err, err
        assert_one_error_line(err)


def test_python_control_column_names_are_recognised(f16_csv, tmp_path, capsys):
    lines = f16_csv.read_text().splitlines()
    assert lines[0] == "trajectory,t,x1,x2,x3,u1,v1,xi"
    lines[0] = "trace,time,x[0],x[1],x[2],u[0],v1,xi"
    p = tmp_path / "pc.csv"
    p.write_text("\n".join(lines) + "\n")
    code, _, err = run_cli(capsys, "fit", p, "--method", "oneshot", "--json", tmp_path / "r.json")
    assert code == 0, err
    S = np.array(json.loads((tmp_path / "r.json").read_text())["S"])
    np.testing.assert_allclose(S, ioc.get_scenario("f16-nondiagonal").truth()["S"], rtol=1e-6, atol=1e-6)
