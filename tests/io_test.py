"""The data readers (ioc.io): fast path, exact error locations, strict numbers, gzip, Parquet, several files."""

import gzip
import json
import re
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ioc
from ioc.data.formats.text import NUMBER as _NUMBER_TEXT
from ioc.io import read_csv, write_csv

NUMBER = re.compile(_NUMBER_TEXT)

HEAD = "trajectory,t,x1,x2,u1,xi\n"
ROWS = ["a,0,1,2,3,", "a,0.1,1.5,2,3,0.25", "a,0.2,1,2.5,3,", "a,0.3,1,2,3.5,1"]


def _write(tmp_path, text, name="d.csv"):
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


def _error(p) -> str:
    with pytest.raises(ioc.InputError) as exc:
        read_csv(p)
    return str(exc.value)


def _careful(p):
    """The same file through the careful (pure Python) reader: records, each checked, as the reference."""
    from ioc.data.formats.arrow import read_header
    from ioc.data.formats.tables import Columns, trajectories
    from ioc.data.formats.text import check_record, open_bytes, records, strip_cell

    name = str(p)
    _, lay = read_header(p, name)
    pos, tpos = [lay.pos[c] for c in lay.numeric], lay.pos.get("trajectory")
    values, tids = [], []
    with open_bytes(p, name) as raw:
        for rec in records(raw, name, skip=1):
            cells = check_record(rec, name, lay, len(lay.names))
            values.append([float(cells[j][0].strip(" \t") or "nan") for j in pos])
            if tpos is not None:
                tids.append(strip_cell(cells[tpos][0]))
    codes, ids = None, []
    if tpos is not None:
        ids = list(dict.fromkeys(tids))
        index = {t: i for i, t in enumerate(ids)}
        codes = np.array([index[t] for t in tids], dtype=np.intp)
    return trajectories(Columns(name, lay, np.array(values, dtype=float), codes, ids, lambda r: f"row {r}"), "0")


def test_fast_path_agrees_with_the_careful_reader(tmp_path):
    ds = ioc.get_scenario("two-mass-mimo").dataset(noise=0.01)
    p = tmp_path / "d.csv"
    write_csv(ds, p)
    # Comments, blank and whitespace lines and CRLF ends are dropped the same way by both readers.
    lines = p.read_text().splitlines()
    mixed = [lines[0], "# a comment", ""] + [ln + ("\r" if i % 2 else "") for i, ln in enumerate(lines[1:])]
    mixed[10:10] = ["  # indented comment", " \t ", ""]
    p.write_text("\n".join(mixed) + "\n")
    fast, slow = read_csv(p), _careful(p)
    assert len(fast) == len(ds) == len(slow)
    for a, b, c in zip(ds, fast, slow):
        for f in ("t", "X", "U", "V", "xi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            np.testing.assert_array_equal(getattr(a, f), getattr(c, f))
        assert a.name == b.name == c.name


@pytest.mark.parametrize("cell, hint", [
    ("1_0", "digit separators"), ("\uff11", "ASCII digits"), ("\u0661", "ASCII digits"), ("nan", "non-finite"),
    ("NaN", "non-finite"), ("inf", "non-finite"), ("-Infinity", "non-finite"), ("1e400", "non-finite"),
    ("0x10", "hexadecimal"), ("1,5", "decimal point"), ("1d5", "exponent"), ("", "empty value"),
    ("  ", "empty value"), ("1.2.3", "not a number"), ("--1", "not a number"),
])
def test_strict_number_grammar_names_line_and_column(cell, hint, tmp_path):
    rows = list(ROWS)
    rows[2] = f'a,0.2,1,"{cell}",3,' if "," in cell else f"a,0.2,1,{cell},3,"
    msg = _error(_write(tmp_path, "# comment\n" + HEAD + "\n".join(rows) + "\n"))
    assert "line 5, column 'x2'" in msg, msg
    assert hint in msg, msg


@pytest.mark.parametrize("cell", ["1", "+1", "-1.5", "1.", ".5", "-.5e-3", "1E+5", " 2 ", "\t3"])
def test_plain_decimals_are_numbers(cell, tmp_path):
    rows = list(ROWS)
    rows[2] = f"a,0.2,1,{cell},3,"
    assert read_csv(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))[0].X[2, 1] == float(cell)


def test_xi_empty_is_not_measured_and_nan_is_an_error(tmp_path):
    tr = read_csv(_write(tmp_path, HEAD + "\n".join(ROWS) + "\n"))[0]
    assert tr.utility_mask.tolist() == [False, True, False, True]
    rows = list(ROWS)
    rows[2] = "a,0.2,1,2,3,  "  # spaces only: still empty (the careful reader reads it)
    assert read_csv(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))[0].utility_mask.tolist() == [
        False, True, False, True]
    rows[2] = "a,0.2,1,2,3,nan"
    msg = _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    assert "line 4, column 'xi'" in msg and "leave the cell empty" in msg, msg
    rows[2] = "a,0.2,1,2,3,-inf"
    assert "line 4, column 'xi': non-finite" in _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))


def test_first_bad_cell_in_file_order_is_reported(tmp_path):
    rows = list(ROWS)
    rows[1] = "a,0.1,1,2,abc,"
    rows[2] = "a,0.2,nan,2,3,"
    rows[3] = "a,0.3,1,2,3,inf"
    assert "line 3, column 'u1': 'abc' is not a number" in _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    rows[1] = ROWS[1]
    assert "line 4, column 'x1': non-finite ('nan')" in _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))


def test_trajectory_ids_are_stripped(tmp_path):
    rows = [" a ,0,1,2,3,", "a,0.1,1,2,3,", "\ta,0.2,1,2,3,", "b ,0,1,2,3,", " b,0.1,1,2,3,", "b,0.2,1,2,3,"]
    ds = read_csv(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    assert [tr.name for tr in ds] == ["a", "b"] and [tr.k for tr in ds] == [3, 3]


def test_rows_of_a_trajectory_need_not_be_contiguous(tmp_path):
    rows = ["a,0,1,2,3,", "b,0,5,2,3,", "a,0.1,2,2,3,", "b,0.1,6,2,3,", "a,0.2,3,2,3,", "b,0.2,7,2,3,"]
    ds = read_csv(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    assert [tr.name for tr in ds] == ["a", "b"]
    np.testing.assert_array_equal(ds[1].X[:, 0], [5, 6, 7])
    rows[4] = "a,0.05,3,2,3,"
    msg = _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    assert "line 6: t is not strictly increasing within trajectory 'a'" in msg, msg


def test_u2028_in_a_comment_does_not_split_the_line(tmp_path):
    text = "# note\u2028t,x1,x2,u1 is not a header\n" + HEAD + "\n".join(ROWS[:3]) + "\n# x\u2028y\na,0.3,1,bad,3,\n"
    msg = _error(_write(tmp_path, text))
    assert "line 7, column 'x2': 'bad' is not a number" in msg, msg
    ds = read_csv(_write(tmp_path, text.replace("bad", "2")))
    assert ds[0].k == 4


def test_line_numbers_after_a_quoted_cell_with_a_newline(tmp_path):
    rows = ['"run\n1",0,1,2,3,', '"run\n1",0.1,1,2,3,', '"run\n1",0.2,1,2,3,', '"run\n1",0.3,1,2,x,']
    msg = _error(_write(tmp_path, HEAD + "# c\n" + "\n".join(rows) + "\n"))
    assert "line 10, column 'u1': 'x' is not a number" in msg, msg  # the record spans lines 9-10
    rows[3] = '"run\n1",0.3,1,nan,3,'
    msg = _error(_write(tmp_path, HEAD + "# c\n" + "\n".join(rows) + "\n"))
    assert "line 10, column 'x2': non-finite" in msg, msg
    rows[3] = '"run\n1",0.3,1,2,3,'
    ds = read_csv(_write(tmp_path, HEAD + "# c\n" + "\n".join(rows) + "\n"))
    assert [tr.name for tr in ds] == ["run\n1"] and ds[0].k == 4


def test_ragged_row_and_open_quote_are_located(tmp_path):
    rows = list(ROWS)
    rows[2] = "a,0.2,1,2"
    assert "line 5 has 4 cells, the header has 6" in _error(_write(tmp_path, HEAD + "#\n" + "\n".join(rows) + "\n"))
    assert "line 5: a quoted cell is never closed" in _error(
        _write(tmp_path, HEAD + "\n".join(ROWS[:3]) + '\n"a,0.3,1,2,3,\n'))


@pytest.mark.parametrize("delim, word", [(";", "';'"), ("\t", "'\\t'")])
def test_header_with_another_delimiter_names_it(delim, word, tmp_path):
    text = delim.join(["t", "x1", "u1"]) + "\n" + delim.join(["0", "1", "2"]) + "\n"
    msg = _error(_write(tmp_path, text))
    assert f"columns must be separated by commas; the header looks {word}-separated" in msg, msg


@pytest.mark.parametrize("name, hint", [("trajectry", "trajectory"), ("x0", "x1"), ("X1", "x1"), ("x_2", "x2")])
def test_unknown_column_suggests_a_name(name, hint, tmp_path):
    # a near-miss of a role is refused, not ignored: ignoring it would change n or m without a word
    msg = _error(_write(tmp_path, f"{name},t,x1,u1\n0,0,1,2\n"))
    assert f"unknown column {name!r}" in msg and f"did you mean {hint!r}?" in msg, msg


def test_a_role_given_twice_is_refused(tmp_path):
    # python-control's 'time' beside our 't': which is the time is not ours to guess
    msg = _error(_write(tmp_path, "time,t,x1,u1\n0,0,1,2\n"))
    assert "'t'" in msg and "'time'" in msg and "both" in msg, msg


def test_python_control_to_pandas_names(tmp_path):
    ct = pytest.importorskip("control")
    pytest.importorskip("pandas")
    sysd = ct.ss([[0, 1], [-2, -0.5]], [[0], [1]], [[1, 0]], [[0]])
    t = np.linspace(0, 5, 51)
    resp = ct.forced_response(sysd, t, np.sin(t), X0=[1, 0], return_x=True)
    p = tmp_path / "pc.csv"
    resp.to_pandas().to_csv(p, index=False)
    assert p.read_text().splitlines()[0] == "time,u[0],y[0],x[0],x[1]"
    tr = read_csv(p)[0]
    assert (tr.n, tr.m) == (2, 1)
    np.testing.assert_allclose(tr.X, resp.states.T)
    np.testing.assert_allclose(tr.U[:, 0], np.sin(t))


def test_gzip_csv(tmp_path):
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    write_csv(ds, tmp_path / "d.csv.gz")
    assert (tmp_path / "d.csv.gz").read_bytes()[:2] == b"\x1f\x8b"
    back = read_csv(tmp_path / "d.csv.gz")
    for a, b in zip(ds, back):
        np.testing.assert_array_equal(a.X, b.X)
        np.testing.assert_array_equal(a.xi, b.xi)
    text = gzip.decompress((tmp_path / "d.csv.gz").read_bytes()).decode().splitlines()
    text[3] = text[3].replace(text[3].split(",")[2], "nan", 1)
    (tmp_path / "bad.csv.gz").write_bytes(gzip.compress(("\n".join(text) + "\n").encode()))
    assert "line 4, column 'x1': non-finite" in _error(tmp_path / "bad.csv.gz")
    (tmp_path / "trunc.csv.gz").write_bytes((tmp_path / "d.csv.gz").read_bytes()[:200])
    assert "gzip" in _error(tmp_path / "trunc.csv.gz")


def _parquet(path, columns):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table(columns), path)
    return path


def test_parquet_reads_like_the_csv(tmp_path):
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    write_csv(ds, tmp_path / "d.csv")
    import pyarrow.csv as pacsv

    table = pacsv.read_csv(tmp_path / "d.csv", convert_options=pacsv.ConvertOptions(
        column_types={"trajectory": "string"}))
    import pyarrow.parquet as pq

    pq.write_table(table, tmp_path / "d.parquet")
    back = read_csv(tmp_path / "d.parquet")
    for a, b in zip(ds, back):
        for f in ("t", "X", "U", "V", "xi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
        assert a.name == b.name


@pytest.mark.parametrize("kind", ["string", "integer"])
def test_parquet_trajectory_ids_across_row_groups(kind, tmp_path):
    # String ids are read dictionary-encoded per batch (a batch's dictionary is its own): stripped,
    # merged across batches in order of first appearance; integer ids are read as their text.
    import pyarrow as pa
    import pyarrow.parquet as pq

    import ioc.data.formats.batches as batches

    k = 3 * batches.BATCH_ROWS + 17
    rng = np.random.default_rng(1)
    which = np.where(np.arange(k) < 5, 1, rng.integers(0, 3, k))  # trajectory 1 first
    raw = np.array([" 7", "8 ", "9"])[which] if kind == "string" else np.array([7, 8, 9])[which]
    t = np.arange(k, dtype=float)
    x = rng.standard_normal(k)
    pq.write_table(pa.table({"trajectory": raw, "t": t, "x1": x, "u1": -x}), tmp_path / "ids.parquet",
                   row_group_size=batches.BATCH_ROWS // 3)
    ds = read_csv(tmp_path / "ids.parquet")
    assert [tr.name for tr in ds] == ["8", "7", "9"][:len(ds)] and len(ds) == 3
    for tr, j in zip(ds, (1, 0, 2)):
        np.testing.assert_array_equal(tr.t, t[which == j])
        np.testing.assert_array_equal(tr.X[:, 0], x[which == j])


def test_parquet_checks_name_row_and_column(tmp_path):
    k = 5
    base = {"t": np.arange(k) * 0.1, "x1": np.ones(k), "u1": np.ones(k), "xi": [None, 1.0, None, 2.0, None]}
    tr = read_csv(_parquet(tmp_path / "ok.parquet", base))[0]
    assert tr.utility_mask.tolist() == [False, True, False, True, False]
    bad = dict(base, x1=[1.0, 1.0, np.nan, 1.0, 1.0])
    assert "row 3, column 'x1': non-finite" in _error(_parquet(tmp_path / "nan.parquet", bad))
    bad = dict(base, u1=[1.0, None, 1.0, 1.0, 1.0])
    assert "row 2, column 'u1': empty value" in _error(_parquet(tmp_path / "null.parquet", bad))
    bad = dict(base, xi=[None, np.nan, None, 2.0, None])
    assert "row 2, column 'xi'" in _error(_parquet(tmp_path / "xinan.parquet", bad))
    bad = dict(base, x1=["1"] * k)
    assert "column 'x1' holds string, not numbers" in _error(_parquet(tmp_path / "str.parquet", bad))
    with pytest.warns(ioc.DataWarning, match="'y'"):  # a column that names no role: ignored, with a note
        assert read_csv(_parquet(tmp_path / "unk.parquet", dict(base, y=np.ones(k)))).n == 1


def test_directory_and_glob_read_as_one_dataset(tmp_path):
    d = tmp_path / "runs"
    d.mkdir()
    for name, x in (("r1", 1.0), ("r2", 2.0)):
        (d / f"{name}.csv").write_text("t,x1,u1\n" + "".join(f"{0.1 * i},{x},{i}\n" for i in range(4)))
    _parquet(d / "r3.parquet", {"t": np.arange(4) * 0.1, "x1": np.full(4, 3.0), "u1": np.arange(4.0)})
    (d / "notes.txt").write_text("not data")
    ds = read_csv(d)
    assert [tr.name for tr in ds] == ["r1", "r2", "r3"]
    assert [tr.X[0, 0] for tr in ds] == [1.0, 2.0, 3.0]
    assert [tr.name for tr in read_csv(d / "r[12].csv")] == ["r1", "r2"]
    (d / "r4.csv").write_text("trajectory,t,x1,u1\n" + "".join(f"r1,{0.1 * i},4,{i}\n" for i in range(4)))
    msg = _error(d)
    assert "r4.csv: trajectory 'r1' is also in" in msg and "r1.csv" in msg, msg
    assert "no file matches" in _error(tmp_path / "nothing*.csv")
    (tmp_path / "empty").mkdir()
    assert "holds no data files" in _error(tmp_path / "empty")


def test_large_files_report_progress(tmp_path, monkeypatch):
    import ioc.data.formats.csv as iocsv

    seen = []

    class Recorder:
        enabled = True  # as on a terminal

        def __init__(self, total, desc="", enabled=None, stream=None):
            seen.append(("total", total))

        def update(self, i, note=""):
            seen.append(("update", i))

        def close(self):
            seen.append(("close",))

    monkeypatch.setattr(iocsv, "Progress", Recorder)  # where the reader looks it up
    p = _write(tmp_path, HEAD + "\n".join(ROWS) + "\n")
    read_csv(p)
    assert seen == []  # small file: no bar
    monkeypatch.setattr(iocsv, "PROGRESS_BYTES", 10)
    read_csv(p)
    assert seen[0][0] == "total" and seen[-1] == ("close",) and any(s[0] == "update" for s in seen)


def test_import_ioc_does_not_import_pyarrow():
    code = "import sys, ioc; print('pyarrow' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.strip() == "False", proc.stdout + proc.stderr


@pytest.mark.parametrize("comment", ["# a,0.15,1,2,3,", "  #,0.15,1,2,3,4", "#a,b,c,d,e,f,g,h", "# only text"])
def test_comment_lines_with_any_number_of_cells_are_skipped(comment, tmp_path):
    rows = list(ROWS)
    rows.insert(2, comment)
    tr = read_csv(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))[0]
    np.testing.assert_array_equal(tr.t, [0, 0.1, 0.2, 0.3])
    rows[4] = "a,0.2,1,2,3,oops"
    assert "line 6, column 'xi': 'oops' is not a number" in _error(_write(tmp_path, HEAD + "\n".join(rows) + "\n"))
    text = "t,x1,u1\n0,1,2\n" + comment.replace("a,", "").replace(",,", ",") + "\n0.1,1,2\n0.2,1,2\n0.3,1,x\n"
    assert "line 6, column 'u1': 'x' is not a number" in _error(_write(tmp_path, text))
    # as many cells as the header and numbers after the '#': still a comment
    text = "t,x1,u1\n0,1,2\n#0.05,1,2\n0.1,1,2\n0.2,1,2\n"
    np.testing.assert_array_equal(read_csv(_write(tmp_path, text))[0].t, [0, 0.1, 0.2])


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cell=st.text(alphabet="0123456789.+-eE_ \tnaifNIFxd\u00a0\u0660", min_size=1, max_size=7))
def test_a_cell_is_read_exactly_when_it_is_a_plain_decimal(cell, tmp_path):
    p = _write(tmp_path, "t,x1,u1\n0,1,2\n0.1," + cell + ",2\n0.2,1,2\n")
    plain = NUMBER.fullmatch(cell.strip(" \t")) is not None
    if plain and np.isfinite(float(cell)):
        assert read_csv(p)[0].X[1, 0] == float(cell)
    else:
        assert "line 3, column 'x1'" in _error(p)


def test_cli_fits_a_directory_a_glob_and_parquet(tmp_path, capsys):
    from conftest import run_cli

    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    d = tmp_path / "runs"
    d.mkdir()
    for tr in ds:
        write_csv(ioc.Dataset((tr,)), d / f"{tr.name}.csv.gz")
    whole = tmp_path / "whole.csv"
    write_csv(ds, whole)
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    pq.write_table(pacsv.read_csv(whole, convert_options=pacsv.ConvertOptions(column_types={"trajectory": "string"})),
                   tmp_path / "whole.parquet")
    outs = []
    for source in (whole, d, d / "*.csv.gz", tmp_path / "whole.parquet"):
        code, out, err = run_cli(capsys, "fit", source, "--method", "oneshot", "--quiet", "--json", tmp_path / "r.json")
        assert code == 0, err
        outs.append(np.array(json.loads((tmp_path / "r.json").read_text())["S"]))
    for S in outs[1:]:
        np.testing.assert_allclose(S, outs[0], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("block", [7, 64, 1 << 22])
def test_skipping_records_in_blocks_finds_the_same_lines(block, tmp_path, monkeypatch):
    import ioc.data.formats.text as text

    lines = ["t,x1,u1"]
    for i in range(60):
        lines.append(f"{0.1 * i:.1f},{i},2")
        if i % 7 == 0:
            lines.append("  # comment, with a comma")
        if i % 11 == 0:
            lines.append(" \t")
    body = "\r\n".join(lines[:30]) + "\r\n" + "\r".join(lines[30:50]) + "\r" + "\n".join(lines[50:]) + "\n"
    body += '"0.5",1,2\n7,"multi\nline",2\n8,1,2\n'  # quotes late: the line-by-line reader resumes
    p = _write(tmp_path, body)
    with text.open_bytes(p, "d") as raw:
        every = [(r.lineno, r.text) for r in text.records(raw, "d")]
    monkeypatch.setattr(text, "FILTER_BLOCK", block)
    for k in range(len(every)):
        with text.open_bytes(p, "d") as raw:
            rec = next(text.records(raw, "d", skip=k))
        assert (rec.lineno, rec.text) == every[k], k


def test_a_bad_cell_deep_in_a_large_file_is_located(tmp_path):
    rows = [f"{0.001 * i:.3f},{i % 97}.25,{i % 13}.5" for i in range(260_000)]  # > one 4 MiB block
    rows.insert(50_000, "# a comment")
    rows[200_000] = rows[200_000].replace(".5", ".5x")
    msg = _error(_write(tmp_path, "t,x1,u1\n" + "\n".join(rows) + "\n"))
    assert "line 200002, column 'u1'" in msg and "is not a number" in msg, msg


def test_common_files_take_the_pyarrow_path_alone(tmp_path, monkeypatch):
    import ioc.data.formats.batches as batches

    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    write_csv(ds, tmp_path / "d.csv")
    write_csv(ds, tmp_path / "d.csv.gz")
    lines = (tmp_path / "d.csv").read_text().splitlines()
    lines[5:5] = ["# a comment", "", "   ", "# another, with, commas"]
    (tmp_path / "c.csv").write_bytes(b"\xef\xbb\xbf# first line\n" + "\r\n".join(lines).encode() + b"\r\n")

    def fail(*args, **kwargs):
        raise AssertionError("a slow chunk was read")

    monkeypatch.setattr(batches, "_slow_batches", fail)
    monkeypatch.setattr(batches, "_xi_floats", fail)
    for name in ("d.csv", "d.csv.gz", "c.csv"):
        back = read_csv(tmp_path / name)
        for a, b in zip(ds, back):
            np.testing.assert_array_equal(a.X, b.X)
            np.testing.assert_array_equal(a.xi, b.xi)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_reader_renames_columns_itself(tmp_path, suffix):
    """columns= renames in the reader (CSV and Parquet); messages name the file's column and ours."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = np.linspace(0, 1, 11)
    cols = {"time": t, "theta": np.cos(t), "force": np.sin(t)}
    path = tmp_path / f"d{suffix}"
    if suffix == ".csv":
        rows = (f"{float(a)!r},{float(b)!r},{float(c)!r}" for a, b, c in zip(*cols.values()))
        path.write_text("time,theta,force\n" + "\n".join(rows) + "\n")
    else:
        pq.write_table(pa.table(cols), path)
    ds = ioc.io.read_csv(path, columns="t=time,x1=theta,u1=force")
    np.testing.assert_array_equal(ds.trajectories[0].X[:, 0], np.cos(t))
    np.testing.assert_array_equal(ds.trajectories[0].t, t)
    with pytest.raises(ioc.InputError, match="'nope', which is not in the header"):
        ioc.io.read_csv(path, columns="t=time,x1=nope,u1=force")


def _watch_concatenate(monkeypatch, batches) -> list:
    """The number of arrays of every ``np.concatenate`` the batched reader makes, as it makes them."""
    calls, real = [], np.concatenate

    def watch(arrays, *args, **kwargs):
        calls.append(len(arrays))
        return real(arrays, *args, **kwargs)

    monkeypatch.setattr(batches.np, "concatenate", watch)
    return calls


def test_batched_pass_grows_its_buffer_and_keeps_ids_across_batches(tmp_path, monkeypatch):
    # The one-pass reader sizes its buffer from the first lines: long first lines and short later
    # ones make the estimate short, so the buffer must grow; small batches put each id in many
    # batches, interleaved, so the ids must keep their order of first appearance across batches.
    import ioc.data.formats.batches as batches

    long, k = 4000, 64000
    rng = np.random.default_rng(0)
    t = np.arange(k, dtype=float)
    X = rng.integers(-9, 10, (k, 2)).astype(float)
    U = rng.integers(-9, 10, (k, 1)).astype(float)
    X[:long] = rng.standard_normal((long, 2))  # 17 significant digits: the first 256 KB are long lines
    ids = np.where(np.arange(k) % 7 < 4, "b", "a")  # "b" first, then interleaved in every batch
    rows = [f"{ids[i]},{i},{float(X[i, 0])!r},{float(X[i, 1])!r},{float(U[i, 0])!r}," for i in range(k)]
    p = _write(tmp_path, "trajectory,t,x1,x2,u1,xi\n" + "\n".join(rows) + "\n")
    monkeypatch.setattr(batches, "_slow_batches", lambda *a: pytest.fail("a slow chunk was read"))
    real = np.concatenate
    grown = _watch_concatenate(monkeypatch, batches)
    got = batches.gather(p, "d.csv")
    assert got is not None and grown, "the short estimate should have made the buffer grow"
    lay, data, codes, names = got
    assert names == ["b", "a"]
    np.testing.assert_array_equal(data[:, 0], t)
    np.testing.assert_array_equal(np.array(names)[codes], ids)
    monkeypatch.setattr(batches.np, "concatenate", real)
    ds = read_csv(p)
    for name, tr in zip(["b", "a"], ds):
        sel = ids == name
        assert tr.name == name
        np.testing.assert_array_equal(tr.t, t[sel])
        np.testing.assert_array_equal(tr.X, X[sel])
        np.testing.assert_array_equal(tr.U, U[sel])
        assert not tr.X.flags.writeable


@pytest.fixture
def split_reads(monkeypatch):
    """The batched CSV reader cuts any file over 2 KB into up to four byte ranges, one thread each (cores idle)."""
    import ioc.data.formats.batches as batches

    monkeypatch.setattr(batches, "SPLIT_BYTES", 2000)
    monkeypatch.setattr(batches, "MAX_SPANS", 4)
    monkeypatch.setattr(batches, "reading_threads", lambda: 4)
    return batches


def _interleaved(k=2000, seed=0):
    rng = np.random.default_rng(seed)
    ids = np.where(np.arange(k) % 5 < 2, "b", "a")  # "b" first, both in every range
    X = rng.standard_normal((k, 2))
    U = rng.standard_normal((k, 1))
    xi = np.where(np.arange(k) % 3 == 0, np.nan, rng.random(k))
    lines = ["trajectory,t,x1,x2,u1,xi"]
    for i in range(k):
        if i % 97 == 0:
            lines += ["# a comment, with, commas", "", " \t "]
        cell = "" if np.isnan(xi[i]) else repr(float(xi[i]))
        end = "\r" if i % 2 else ""
        lines.append(f"{ids[i]},{i},{float(X[i, 0])!r},{float(X[i, 1])!r},{float(U[i, 0])!r},{cell}{end}")
    return "\n".join(lines) + "\n", ids


def test_byte_ranges_read_in_parallel_equal_one_pass(tmp_path, split_reads):
    # Cut at line ends into four ranges: the rows, the ids in order of first appearance, the
    # comments, blank lines and CRLF ends come out exactly as from one pass and the careful reader.
    text, ids = _interleaved()
    p = _write(tmp_path, text)
    plan = split_reads._csv_plan(p, "d.csv", None)
    spans = plan.spans(4)
    assert len(spans) == 4 and spans[0][0] == plan.start and spans[-1][1] == plan.size
    raw = p.read_bytes()
    assert all(raw[a - 1:a] == b"\n" for a, _ in spans[1:])  # every cut just after a line end
    got = split_reads.gather(p, "d.csv")
    assert got is not None
    lay, data, codes, names = got
    assert names == ["b", "a"]
    np.testing.assert_array_equal(np.array(names)[codes], ids)
    np.testing.assert_array_equal(data[:, 0], np.arange(ids.size))
    split = read_csv(p)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(split_reads, "SPLIT_BYTES", 1 << 40)
        whole = read_csv(p)
    slow = _careful(p)
    for a, b, c in zip(split, whole, slow):
        assert a.name == b.name == c.name
        for f in ("t", "X", "U", "V", "xi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
            np.testing.assert_array_equal(getattr(a, f), getattr(c, f))


def test_byte_ranges_keep_exact_error_locations_and_quoted_cells(tmp_path, split_reads):
    # A bad cell in the last range is named by its physical line, as without ranges; quoted
    # cells (which the ranges do not unquote) go to the whole-file reader, with its answer.
    text, _ = _interleaved()
    lines = text.split("\n")
    bad = len(lines) - 5
    cells = lines[bad].split(",")
    cells[3] = "1.5x"
    lines[bad] = ",".join(cells)
    p = _write(tmp_path, "\n".join(lines))
    msg = _error(p)
    assert f"line {bad + 1}" in msg and "x2" in msg
    quoted = text.replace("\nb,", '\n"b",', 3).replace("\na,", "\na,", 1)
    q = _write(tmp_path, quoted, "q.csv")
    fast, slow = read_csv(q), _careful(q)
    assert [tr.name for tr in fast] == [tr.name for tr in slow]
    for a, c in zip(fast, slow):
        np.testing.assert_array_equal(a.X, c.X)


def test_a_range_that_outgrows_its_slot_is_joined_by_a_copy(tmp_path, split_reads, monkeypatch):
    # The ranges' slots are sized from the rows hint (from the first lines): a short one makes a
    # range outgrow its slot, and the ranges are then joined by one concatenation.
    text, ids = _interleaved(6000)
    head, body = text.split("\n", 1)
    p = _write(tmp_path, head + "\n" + "\n".join(f"b,{-i - 1},0,0,0," for i in range(400)) + "\n" + body)
    real = split_reads._csv_plan

    def short(*args):
        plan = real(*args)
        plan.rows_hint = 10
        return plan

    monkeypatch.setattr(split_reads, "_csv_plan", short)
    joined = _watch_concatenate(monkeypatch, split_reads)
    got = split_reads.gather(p, "d.csv")
    assert 4 in joined, "the four ranges should have been joined by a concatenation"
    assert got is not None and got[1].shape[0] == 400 + ids.size
    np.testing.assert_array_equal(got[1][400:, 0], np.arange(ids.size))
    np.testing.assert_array_equal(np.array(got[3])[got[2][400:]], ids)



def test_a_busy_machine_reads_a_large_csv_in_one_pass(tmp_path, monkeypatch):
    # Byte ranges on threads only where cores are idle beside the reader's (parallel.capacity): on a busy
    # machine the ranges' threads would only take turns on its cores. The same rows either way.
    import ioc.data.formats.batches as batches

    monkeypatch.setattr(batches, "SPLIT_BYTES", 2000)
    monkeypatch.setattr(batches, "MAX_SPANS", 4)
    ranges, real = [], batches._parallel

    def parallel(plan, spans, progress):
        ranges.append(len(spans))
        return real(plan, spans, progress)

    monkeypatch.setattr(batches, "_parallel", parallel)
    p = _write(tmp_path, _interleaved()[0])
    got = {}
    for cores in (1.0, 1.5, 2.0):
        monkeypatch.setattr(batches, "capacity", lambda cores=cores: cores)
        ranges.clear()
        got[cores] = batches.gather(p, "d.csv")
        assert ranges == ([] if cores < 2 else [2]), (cores, ranges)
    for cores in (1.5, 2.0):
        assert got[cores][0] == got[1.0][0] and got[cores][3] == got[1.0][3]
        np.testing.assert_array_equal(got[cores][1], got[1.0][1])
        np.testing.assert_array_equal(got[cores][2], got[1.0][2])


def _long_rows(k, spaces=()):
    """``k`` data rows of trajectories ``a`` then ``b`` (about 60 bytes each), ``xi`` empty in every third.

    An empty ``xi`` cell of a row in ``spaces`` is written as spaces and a tab instead.
    """
    rows = [f"{'a' if i < k // 3 else 'b'},{0.001 * i!r},{i % 97}.25,{i % 89}.5,{-i},"
            + ("  \t " if i % 3 and i in spaces else "" if i % 3 else repr(0.5 * i)) for i in range(k)]
    t, xi = 0.001 * np.arange(k), np.where(np.arange(k) % 3 > 0, np.nan, 0.5 * np.arange(k))
    return rows, t, xi


def _count_slow(monkeypatch):
    """The rows read in slow chunks, a list per chunk, as :func:`batches._slow_batches` yields them."""
    import ioc.data.formats.batches as batches

    chunks, real = [], batches._slow_batches

    def counted(plan, filt):
        chunks.append(0)
        for item in real(plan, filt):
            chunks[-1] += item[1].num_rows
            yield item

    monkeypatch.setattr(batches, "_slow_batches", counted)
    return chunks


@pytest.mark.parametrize("case", ["xi of spaces", "comment with the header's cells"])
@pytest.mark.parametrize("suffix", [".csv", ".csv.gz"])
def test_one_batch_pyarrow_refuses_is_read_slowly_and_the_rest_fast(tmp_path, monkeypatch, case, suffix):
    """A cell of spaces in xi, or a comment pyarrow takes for a row, deep in a file of many batches.

    The whole-file and the streamed reader read it exactly; only about one pyarrow block around
    it goes through the slow chunk (line filter, xi as text), the rest through the fast pass.
    """
    import ioc.data.formats.batches as batches_module
    from ioc.data.formats import read_batches

    k = 120_000  # about 4 MB: four 1 MiB batches
    rows, t, xi = _long_rows(k, spaces={80_002} if case == "xi of spaces" else ())
    if case != "xi of spaces":
        rows.insert(80_000, "# note, with, as many, cells, as the, header")
    text = ("trajectory,t,x1,x2,u1,xi\n" + "\n".join(rows) + "\n").encode()
    chunk_rows = 1.5 * batches_module.CHUNK_BYTES * k / len(text)  # the slow chunk: about a pyarrow block
    p = tmp_path / f"d{suffix}"
    p.write_bytes(gzip.compress(text) if suffix.endswith(".gz") else text)
    chunks = _count_slow(monkeypatch)
    ds = read_csv(p)
    assert [tr.name for tr in ds] == ["a", "b"]
    np.testing.assert_array_equal(np.concatenate([tr.t for tr in ds]), t)
    np.testing.assert_array_equal(np.concatenate([tr.xi for tr in ds]), xi)
    np.testing.assert_array_equal(np.concatenate([tr.U[:, 0] for tr in ds]), -np.arange(k))
    assert len(chunks) == 1 and 0 < chunks[0] < chunk_rows, (chunks, chunk_rows)
    batches = list(read_batches(p, p.name, "0"))
    data = np.concatenate([b.data for b in batches])
    np.testing.assert_array_equal(data[:, 0], t)
    np.testing.assert_array_equal(data[:, -1], xi)
    assert list(np.concatenate([np.array(b.ids)[b.codes] for b in batches])) == ["a"] * (k // 3) + ["b"] * (k - k // 3)
    assert len(chunks) == 2 and 0 < chunks[1] < chunk_rows, (chunks, chunk_rows)


def test_a_file_whose_every_batch_holds_a_cell_of_spaces_takes_a_few_slow_chunks(tmp_path, monkeypatch):
    """Every empty xi cell written as spaces: each slow chunk that follows one is twice as long."""
    import ioc.data.formats.batches as batches

    monkeypatch.setattr(batches, "CHUNK_BYTES", 1 << 16)
    k = 20_000  # about 1.2 MB: 64 KiB, then 128, 256, 512 KiB... cover it in 5 chunks
    rows, t, xi = _long_rows(k, spaces=range(k))
    p = _write(tmp_path, "trajectory,t,x1,x2,u1,xi\n" + "\n".join(rows) + "\n")
    chunks = _count_slow(monkeypatch)
    ds = read_csv(p)
    np.testing.assert_array_equal(np.concatenate([tr.t for tr in ds]), t)
    np.testing.assert_array_equal(np.concatenate([tr.xi for tr in ds]), xi)
    assert sum(chunks) == k and len(chunks) <= 6, chunks


@pytest.mark.parametrize("where, cell, column, hint, suffix", [
    *((where, cell, column, hint, suffix) for suffix in (".csv", ".csv.gz") for where, cell, column, hint in [
        ("in the chunk", "1_0", "x2", "digit separators"),
        ("in the chunk", "1_0", "xi", "digit separators"),
        ("in the chunk", "\u0661", "xi", "ASCII digits"),
        ("in the chunk", "(1+2j)", "xi", "complex values"),
        ("in the chunk", "nan", "xi", "leave the cell empty"),
        ("in the chunk", "inf", "xi", "non-finite"),
        ("in the chunk", " ", "u1", "empty value"),
    ]),
    ("after the chunk", "1.5x", "x1", "not a number", ".csv"),
    ("after the chunk", "1_0", "xi", "digit separators", ".csv.gz"),
])
def test_a_bad_cell_near_or_after_a_slow_chunk_is_located_exactly(tmp_path, monkeypatch, where, cell, column, hint,
                                                                  suffix):
    """The strict grammar and exact locations hold in a slow chunk (xi as text) and in the fast pass after one."""
    from ioc.data.formats import read_batches

    k = 70_000  # about 2 MB: the first chunk ends near row 35000
    rows, _, _ = _long_rows(k, spaces={1_001})
    bad = 1_010 if where == "in the chunk" else 65_000
    cells = rows[bad].split(",")
    cells[{"x1": 2, "x2": 3, "u1": 4, "xi": 5}[column]] = cell
    rows[bad] = ",".join(cells)
    rows.insert(500, "# a comment")
    line = 1 + 1 + bad + 1  # the header, the comment before, 1-based
    text = ("trajectory,t,x1,x2,u1,xi\n" + "\n".join(rows) + "\n").encode()
    p = tmp_path / f"d{suffix}"
    p.write_bytes(gzip.compress(text) if suffix.endswith(".gz") else text)
    for read in (read_csv, lambda q: list(read_batches(q, str(q), "0"))):
        chunks = _count_slow(monkeypatch)
        with pytest.raises(ioc.InputError) as exc:
            read(p)
        msg = str(exc.value)
        assert f"line {line}, column '{column}'" in msg and hint in msg, msg
        # after the chunk: the fast pass goes on, and the batch it refuses is read in a second chunk
        assert len(chunks) == (2 if where == "after the chunk" else 1) and chunks[0] < 60_000, chunks


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cell=st.text(alphabet="0123456789.+-eE_ \tnaifNIFxdj()\u00a0\u0660", min_size=1, max_size=7))
def test_an_xi_cell_of_a_slow_chunk_is_read_exactly_when_it_is_empty_or_a_plain_decimal(cell, tmp_path):
    """xi read as text (a batch with a cell of spaces) keeps the grammar of the fast pass."""
    if "," in cell:
        return
    p = _write(tmp_path, "t,x1,u1,xi\n0,1,2,   \n0.1,1,2," + cell + "\n0.2,1,2,1\n")
    s = cell.strip(" \t")
    if not s:
        assert np.isnan(read_csv(p)[0].xi[1])
    elif NUMBER.fullmatch(s) is not None and np.isfinite(float(s)):
        assert read_csv(p)[0].xi[1] == float(s)
    else:
        assert "line 3, column 'xi'" in _error(p)


def test_csv_files_are_read_without_pyarrow_compute(tmp_path):
    """Neither pyarrow.compute (slow to import) nor pandas: a common file, whole or streamed, or a slow chunk."""
    ds = ioc.get_scenario("f16-nondiagonal").dataset()
    write_csv(ds, tmp_path / "d.csv")
    write_csv(ds, tmp_path / "d.csv.gz")
    lines = (tmp_path / "d.csv").read_text().splitlines()
    lines[10] = lines[10].rsplit(",", 1)[0] + ",  "
    (tmp_path / "spaces.csv").write_text("\n".join(lines) + "\n")
    code = ("import sys, ioc; from ioc.data.formats import read_batches; "
            f"ioc.read_csv({str(tmp_path / 'd.csv')!r}); list(read_batches({str(tmp_path / 'd.csv.gz')!r}, 'd', '0')); "
            "print('pyarrow.compute' in sys.modules); "
            f"ioc.read_csv({str(tmp_path / 'spaces.csv')!r}); "
            "print('pyarrow.compute' in sys.modules, 'pandas' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.stdout.split() == ["False", "False", "False"], proc.stdout + proc.stderr


@pytest.mark.parametrize("gz", [False, True])
def test_line_filter_stops_at_a_record_boundary_and_the_careful_reader_resumes_there(tmp_path, gz):
    """LineFilter's stop: whole records up to it (quoted line breaks, comments, CR ends); the rest from its offset."""
    import ioc.data.formats.text as text

    lines = ["t,x1,u1"]
    for i in range(400):
        lines.append(f'{i},"{i}\n.5",2' if i % 9 == 0 else f"{i},{i}.5,2")
        if i % 7 == 0:
            lines.append("  # comment, with, cells")
    body = "\ufeff" + "\r\n".join(lines[:150]) + "\r\n" + "\r".join(lines[150:250]) + "\r" + "\n".join(lines[250:])
    data = body.encode("utf-8")
    p = _write(tmp_path, gzip.compress(data) if gz else data, "d.csv.gz" if gz else "d.csv")
    with text.open_bytes(p, "d") as raw:
        every = [(r.lineno, r.text) for r in text.records(raw, "d")][1:]
    header, _ = ioc.data.formats.arrow.read_header(p, "d")
    for stop in (header.end + 1, 300, 1000, 2500, 4000, 10**6):
        with text.open_bytes(p, "d") as raw:
            filt = text.LineFilter(raw, "d", header.end, 2, stop=stop)
            out = filt.read()
        assert filt.stopped == (filt.offset < len(data) - 3)
        assert not filt.stopped or filt.offset >= stop
        q = _write(tmp_path, out, "part.csv")
        with text.open_bytes(q, "q") as raw:
            head = [r.text for r in text.records(raw, "q")]
        assert b"#" not in out
        with text.open_bytes(p, "d") as raw:
            rest = [(r.lineno, r.text) for r in text.records(raw, "d", at=(filt.offset, filt.lineno))]
        assert head + [r[1] for r in rest] == [r[1] for r in every], stop
        assert rest == every[len(head):], stop


@pytest.mark.parametrize("gz", [False, True])
def test_slow_chunks_end_outside_quoted_cells_and_an_open_one_is_located(tmp_path, monkeypatch, gz):
    """Small chunks whose stops fall inside quoted cells with line breaks: the same data as the careful reader.

    The file starts with a byte-order mark, which the chunks' byte offsets do not count.
    """
    import ioc.data.formats.batches as batches
    import ioc.data.formats.text as text

    monkeypatch.setattr(batches, "CHUNK_BYTES", 50)
    monkeypatch.setattr(text, "FILTER_MIN", 16)
    rows = []
    for i in range(300):
        name = '"run\n' + str(i // 100) + '"' if i % 2 else f"r{i // 100}"
        xi = "   " if i % 3 else repr(0.25 * i)
        rows.append(f"{name},{0.1 * (i // 2)!r},{i}.5,{-i},{i % 7},{xi}")
        if i % 13 == 0:
            rows.append("# a, comment, with, as many, cells, as that")
    data = ("\ufeff" + HEAD + "\n".join(rows) + "\n").encode()
    p = _write(tmp_path, gzip.compress(data) if gz else data, "d.csv.gz" if gz else "d.csv")
    chunks = _count_slow(monkeypatch)
    fast, slow = read_csv(p), _careful(p)
    assert len(chunks) > 3
    assert [tr.name for tr in fast] == [tr.name for tr in slow]
    for a, c in zip(fast, slow):
        for f in ("t", "X", "U", "xi"):
            np.testing.assert_array_equal(getattr(a, f), getattr(c, f))
    text = HEAD + "\n".join(rows) + "\n"
    line = text.count("\n") + 1
    text += '"r9,99,1,2,3,   \n' + "9,9,9,9,9,9\n" * 3000  # a quoted cell opened and never closed
    assert f"line {line}: a quoted cell is never closed" in _error(_write(tmp_path, text, "open.csv"))
