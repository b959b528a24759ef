"""``ioc compare``: every method on one dataset, refusals as rows, the report on disk."""

import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.apps.comparison import PAPER_ROW, compare
from ioc.io import write_csv
from ioc.methods import method_names

#: The rows of a full comparison: every method, the paper's α = 0.5 rule just before hippocampal.
ROW_LABELS = [label for name in method_names() for label in ((PAPER_ROW, name) if name == "hippocampal" else (name,))]


@pytest.fixture(scope="module")
def f16_report(tmp_path_factory):
    from ioc.apps.cli import main

    out = tmp_path_factory.mktemp("report")
    code = main(["compare", "f16-nondiagonal", "--out", str(out), "--quiet"])
    return code, out


def test_compare_writes_report_json_and_figures(f16_report, capsys):
    code, out = f16_report
    assert code == 0
    assert (out / "report.md").exists() and (out / "results.json").exists()
    assert len(list(out.glob("*.png"))) >= 3
    report = (out / "report.md").read_text()
    for name in method_names():
        assert f"## {name}" in report


def test_compare_rows_are_within_each_methods_tolerance(f16_report):
    _, out = f16_report
    rows = {r["method"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert set(rows) == set(ROW_LABELS)
    for name, row in rows.items():
        assert row["status"] == "ok", (name, row["reason"])
        assert row["S_error"] <= 1e-6 and row["R_error"] <= 1e-6, (name, row["S_error"], row["R_error"])
        assert row["gain_error"] <= 1e-6, name
        assert row["result"]["method"] == row["method_name"] == name.split(" (")[0]
        assert row["result"]["certificate"]["passed"] and row["certificate"].startswith("passed")


def test_refusals_are_rows_with_reasons():
    sc = ioc.get_scenario("f16-nondiagonal")
    pure = ioc.Dataset.of([sc.dataset()[0]])  # expert only: no probe, utility on expert samples only
    comp = compare(pure, system=sc.system, truth=sc.truth())
    rows = {r.method: r for r in comp.rows}
    assert set(rows) == set(ROW_LABELS)
    for name in ("oneshot", "hippocampal"):
        assert rows[name].status == "refused"
        assert "not persistently exciting" in rows[name].reason and "rank 6 of 9" in rows[name].reason
    assert rows["utility-ls"].status == "refused"
    assert rows["sdp"].status == "ok" and rows["sdp"].S_error <= 1e-6
    text = comp.table()
    line = next(ln for ln in text.splitlines() if ln.startswith("oneshot "))
    assert " refused " in line and "not persistently exciting" in line


def test_compare_csv_without_system_refuses_model_based_methods(tmp_path, capsys):
    sc = ioc.get_scenario("f16-diagonal")
    write_csv(sc.dataset(), tmp_path / "d.csv")
    code, out, err = run_cli(capsys, "compare", tmp_path / "d.csv", "--methods", "oneshot,sdp,utility-ls", "--quiet")
    assert code == 0, err
    lines = {ln.split()[0]: ln for ln in out.splitlines()[2:] if ln.strip()}
    assert "needs the system" in lines["sdp"]
    cells = lines["oneshot"].split()
    assert "refused" not in lines["oneshot"]
    assert cells[1:3] == ["—", "—"] and cells[4] == "—"  # no truth: no S, R errors; no system: no gain error


def test_compare_usage_errors(capsys, tmp_path):
    code, _, err = run_cli(capsys, "compare", "no-such-thing")
    assert code == 2
    assert_one_error_line(err)
    code, _, err = run_cli(capsys, "compare", "f16-diagonal", "--methods", "oneshot,bogus")
    assert code == 2 and "unknown method 'bogus'" in err


def test_gain_error_uses_the_forward_oracle():
    sc = ioc.get_scenario("f16-diagonal")
    comp = compare(sc.dataset(), ["oneshot"], system=sc.system, truth=sc.truth())
    row = comp.rows[0]
    assert row.gain_source == "lqr(S, R)"
    K = ioc.lqr(sc.system, row.result.S, row.result.R)[0]
    assert np.isclose(row.gain_error, ioc.gain_error(K, comp.K_expert))


# ---- issue 15: compare when nothing succeeds, and a compare that does not mislead ----------------

def _without_utility(dataset):
    return ioc.Dataset(tuple(ioc.Trajectory(tr.t, tr.X, tr.U, tr.V, None, tr.name) for tr in dataset),
                       dataset.system, dict(dataset.meta), dataset.dt)


def _with_zero_utility(dataset):
    return ioc.Dataset(tuple(ioc.Trajectory(tr.t, tr.X, tr.U, tr.V, np.zeros(tr.k), tr.name) for tr in dataset),
                       dataset.system, dict(dataset.meta), dataset.dt)


@pytest.fixture(scope="module")
def f16_files(tmp_path_factory):
    sc = ioc.get_scenario("f16-nondiagonal")
    d = tmp_path_factory.mktemp("f16")
    write_csv(sc.dataset(), d / "d.csv")
    write_csv(_without_utility(sc.dataset()), d / "noxi.csv")
    write_csv(_with_zero_utility(sc.dataset()), d / "zeroxi.csv")
    ioc.io.write_system(sc.system, d / "sys.json")
    ioc.io.write_json(sc.truth(), d / "truth.json")
    ioc.io.write_json(ioc.get_scenario("two-mass-mimo").truth(), d / "truth4.json")
    return d


@pytest.mark.parametrize("data, extra, code", [
    ("noxi.csv", [], 3),                                          # no utility: every method refuses
    ("zeroxi.csv", [], 2),                                        # utility all zero: an input error everywhere
    ("noxi.csv", ["--system", "sys.json", "--gain", "[[10,-20,30]]"], 3),  # a gain optimal for no cost, no utility
])
def test_compare_without_any_answer_writes_the_table_and_report(f16_files, tmp_path, capsys, data, extra, code):
    args = [a if not a.endswith(".json") else f16_files / a for a in extra]
    rc, out, err = run_cli(capsys, "compare", f16_files / data, *args, "--out", tmp_path / "rep", "--quiet")
    assert rc == code, err
    assert_one_error_line(err)
    assert "internal error" not in err and "no method gave an answer" in err
    rows = json.loads((tmp_path / "rep" / "results.json").read_text())["rows"]
    assert [r["method"] for r in rows] == ROW_LABELS
    report = (tmp_path / "rep" / "report.md").read_text()
    for r in rows:
        assert r["status"] in ("refused", "failed") and r["reason"]
        assert r["reason"] in report
        line = next(ln for ln in out.splitlines() if ln.startswith(r["method"] + " "))
        assert r["reason"] in line


def test_compare_library_with_no_answer_has_a_table_and_an_exit_code():
    sc = ioc.get_scenario("f16-nondiagonal")
    comp = compare(_without_utility(sc.dataset()), ["oneshot", "utility-ls"])
    assert comp.succeeded == [] and comp.exit_code() == 3
    text = comp.table()
    assert "oneshot" in text and "utility-ls" in text


def test_truth_of_another_size_is_an_input_error(f16_files, capsys):
    rc, _, err = run_cli(capsys, "compare", f16_files / "d.csv", "--truth", f16_files / "truth4.json", "--quiet")
    assert rc == 2
    assert_one_error_line(err)
    assert "4×4" in err and "3 states" in err
    with pytest.raises(ioc.InputError, match="truth's S is 4×4"):
        compare(ioc.get_scenario("f16-diagonal").dataset(), ["oneshot"], truth=ioc.get_scenario("cartpole-unstable")
                .truth())


def test_without_a_system_the_gain_error_does_not_apply():
    sc = ioc.get_scenario("f16-nondiagonal")
    comp = compare(ioc.Dataset(sc.dataset().trajectories), ["oneshot", "utility-ls"])  # no system
    for r in comp.rows:
        assert r.status == "ok"
        assert r.gain_error is None and "not applicable" in r.gain_source
    assert "0.00e+00" not in comp.table()


def test_without_a_truth_the_recovered_costs_are_shown(f16_files, tmp_path, capsys):
    rc, out, err = run_cli(capsys, "compare", f16_files / "d.csv", "--methods", "oneshot", "--out", tmp_path / "r",
                           "--quiet")
    assert rc == 0, err
    S = ioc.get_scenario("f16-nondiagonal").truth()["S"]
    row = " ".join(f"{v:g}." for v in S[0])  # numpy prints the integers of S as "5. 2. 1."
    assert row in out
    report = (tmp_path / "r" / "report.md").read_text()
    assert "Recovered costs" in report and row in report


def test_normalized_costs_are_compared_in_the_truths_scale():
    sc = ioc.get_scenario("f16-nondiagonal")
    truth = sc.truth()
    comp = compare(_without_utility(sc.dataset()), ["sdp"], system=sc.system, truth=truth,
                   options={"sdp": {"normalize": "trace"}})
    row = comp.rows[0]
    assert row.status == "ok", row.reason
    assert np.isclose(np.trace(row.result.R), 1.0)              # the method's own normalisation
    assert np.isclose(row.truth_scale, np.trace(truth["R"]))     # scaled to the truth's tr R = 2
    assert row.R_error < 1e-9
    assert np.isclose(row.S_error, np.linalg.norm(row.truth_scale * row.result.S - truth["S"])
                      / np.linalg.norm(truth["S"]))


def test_solvers_are_imported_before_the_first_method_is_timed():
    import subprocess
    import sys

    code = """
import sys, ioc, ioc.pipeline
seen = []
real = ioc.pipeline.fit
def spy(*a, **k):
    seen.append('cvxpy' in sys.modules and 'casadi' in sys.modules)
    return real(*a, **k)
ioc.pipeline.fit = spy
sc = ioc.get_scenario('f16-diagonal')
ioc.compare(sc.dataset(), ['trajectory'], system=sc.system)
print(seen[0])
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.strip() == "True", proc.stdout + proc.stderr


def test_text_table_keeps_its_columns_when_a_row_fails():
    sc = ioc.get_scenario("f16-nondiagonal")
    pure = ioc.Dataset.of([sc.dataset()[0]])
    text = compare(pure, ["oneshot", "sdp", "utility-ls"], system=sc.system, truth=sc.truth()).table()
    lines = text.splitlines()
    head = lines[0]
    starts = [head.index(h) for h in ("rel. err S", "rel. err R", "gain err", "converged", "iterations", "seconds")]
    for ln in lines[2:]:
        for c in starts:
            assert ln[c - 2:c] == "  " and ln[c] != " ", (c, ln)
