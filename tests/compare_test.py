"""``ioc compare``: every method on one dataset, refusals as rows, the report on disk."""

import json

import numpy as np
import pytest
from conftest import assert_one_error_line, run_cli

import ioc
from ioc.compare import compare
from ioc.io import write_csv
from ioc.methods import method_names


@pytest.fixture(scope="module")
def f16_report(tmp_path_factory):
    from ioc.cli import main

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
    assert set(rows) == set(method_names())
    for name, row in rows.items():
        assert row["status"] == "ok", (name, row["reason"])
        assert row["S_error"] <= 1e-6 and row["R_error"] <= 1e-6, (name, row["S_error"], row["R_error"])
        assert row["gain_error"] <= 1e-6, name
        assert row["result"]["method"] == name


def test_refusals_are_rows_with_reasons():
    sc = ioc.get_scenario("f16-nondiagonal")
    pure = ioc.Dataset.of([sc.dataset()[0]])  # expert only: no probe, utility on expert samples only
    comp = compare(pure, system=sc.system, truth=sc.truth())
    rows = {r.method: r for r in comp.rows}
    assert set(rows) == set(method_names())
    for name in ("oneshot", "hippocampal"):
        assert rows[name].status == "refused"
        assert "not persistently exciting" in rows[name].reason and "rank 6 of 9" in rows[name].reason
    assert rows["utility-ls"].status == "refused"
    assert rows["sdp"].status == "ok" and rows["sdp"].S_error <= 1e-6
    text = comp.table()
    assert "refused: " in text and "oneshot" in text


def test_compare_csv_without_system_refuses_model_based_methods(tmp_path, capsys):
    sc = ioc.get_scenario("f16-diagonal")
    write_csv(sc.dataset(), tmp_path / "d.csv")
    code, out, err = run_cli(capsys, "compare", tmp_path / "d.csv", "--methods", "oneshot,sdp,utility-ls", "--quiet")
    assert code == 0, err
    lines = {ln.split()[0]: ln for ln in out.splitlines()[2:] if ln.strip()}
    assert "needs the system" in lines["sdp"]
    assert "refused" not in lines["oneshot"] and "-" in lines["oneshot"]  # no truth: error columns are "-"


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
