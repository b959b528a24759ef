"""Command line and file contracts (DESIGN §5)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.io import read_csv, read_system, read_truth, write_csv
from ioc.scenarios import PAPER_F16_NONDIAGONAL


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
    code = f"import sys, ioc.cli; ioc.cli.build_parser(); print(sorted(m for m in {heavy} if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.strip() == "[]", proc.stdout + proc.stderr
