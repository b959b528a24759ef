"""Fuzzed input: malformed CSV and system files end in exit 2 and one ``error:`` line.

Never a traceback, a hang or a NaN result. Inputs that once found a bug are kept in
``tests/corpus/`` and replayed as regression tests.
"""

import json
import math
import os
import string
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_error_line
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import ioc
from ioc.io import read_csv, read_system

CORPUS = Path(__file__).parent / "corpus"
FUZZ = settings(max_examples=int(os.environ.get("IOC_FUZZ_EXAMPLES", 60)), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])

HEADER = ["trajectory", "t", "x1", "x2", "u1", "v1", "xi"]


def _valid_rows(k=12):
    rows = []
    for i in range(k):
        t = 0.1 * i
        x1, x2 = math.exp(-t), math.cos(t)
        rows.append(["a", f"{t:.3f}", f"{x1:.6f}", f"{x2:.6f}", f"{-x1:.6f}", f"{0.1 * math.sin(3 * t):.6f}",
                     "" if i % 3 else f"{x1 * x1:.6f}"])
    return rows


def _text(header, rows):
    return "\n".join(",".join(r) for r in [header, *rows]) + "\n"


cells = st.one_of(
    st.sampled_from(["", "nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e-320", "0x10", "1,5", '"', "abc",
                     " ", "1e", "--1", "+", "1.2.3", "∞", "\t"]),
    st.text(alphabet=string.printable, max_size=6),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@st.composite
def malformed_csv(draw):
    header, rows = list(HEADER), _valid_rows()
    kind = draw(st.sampled_from(["cell", "truncate", "dup", "drop", "uv", "reorder_t", "extra", "header"]))
    if kind == "cell":
        r, c = draw(st.integers(0, len(rows) - 1)), draw(st.integers(1, len(header) - 1))
        rows[r][c] = draw(cells)
    elif kind == "truncate":
        r = draw(st.integers(0, len(rows) - 1))
        rows[r] = rows[r][: draw(st.integers(0, len(header) - 1))]
    elif kind == "dup":
        c = draw(st.integers(0, len(header) - 1))
        header.append(header[c])
        rows = [row + [row[c]] for row in rows]
    elif kind == "drop":
        c = draw(st.sampled_from([1, 2, 4]))  # t, x1 (gap before x2) or u1
        header.pop(c)
        rows = [row[:c] + row[c + 1:] for row in rows]
    elif kind == "uv":
        header.append("v2")
        rows = [row + ["0.5"] for row in rows]
    elif kind == "reorder_t":
        i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, len(rows) - 1))
        rows[i][1], rows[j][1] = rows[j][1], rows[i][1]
        if i == j:
            rows[i][1] = rows[i - 1][1] if i else rows[1][1]
    elif kind == "extra":
        header.append(draw(st.sampled_from(["y1", "x", "u0", "x01", "T", "comment"])))
        rows = [row + ["1"] for row in rows]
    else:
        header[draw(st.integers(0, len(header) - 1))] = draw(st.text(alphabet=string.printable, max_size=4))
    return _text(header, rows)


def _check_csv(text_or_bytes, tmp_path, capsys):
    """Read through the library and the CLI: an InputError / exit 2 or a fully finite dataset."""
    from ioc.apps.cli import main

    p = tmp_path / "fuzz.csv"
    (p.write_bytes if isinstance(text_or_bytes, bytes) else p.write_text)(text_or_bytes)
    try:
        ds = read_csv(p)
    except ioc.InputError as exc:
        assert str(exc) and "\n" not in str(exc).strip()
        code = main(["fit", str(p), "--method", "utility-ls", "--quiet"])
        _, err = capsys.readouterr()
        assert code == 2, err
        assert_one_error_line(err)
        return None
    for tr in ds:
        assert np.isfinite(tr.t).all() and np.isfinite(tr.X).all() and np.isfinite(tr.U).all()
        assert tr.xi is None or not np.isinf(tr.xi).any()
    return ds


@FUZZ
@given(text=malformed_csv())
def test_malformed_csv_is_an_input_error(text, tmp_path, capsys):
    _check_csv(text, tmp_path, capsys)


@FUZZ
@given(data=st.binary(max_size=300))
def test_binary_garbage_is_an_input_error(data, tmp_path, capsys):
    _check_csv(data, tmp_path, capsys)


@FUZZ
@given(text=st.text(max_size=200))
def test_random_text_is_an_input_error(text, tmp_path, capsys):
    _check_csv(text, tmp_path, capsys)


json_values = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=3)),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=2), inner,
                                                                                        max_size=3), max_leaves=12)


@FUZZ
@given(obj=st.one_of(json_values, st.fixed_dictionaries({"A": json_values, "B": json_values})))
def test_malformed_system_file_is_an_input_error(obj, tmp_path):
    p = tmp_path / "sys.json"
    p.write_text(json.dumps(obj))
    try:
        sys = read_system(p)
    except ioc.InputError as exc:
        assert str(exc)
    else:
        assert np.isfinite(sys.A).all() and np.isfinite(sys.B).all() and sys.B.shape[0] == sys.A.shape[0]


@FUZZ
@given(data=st.binary(max_size=200))
def test_binary_system_file_is_an_input_error(data, tmp_path):
    p = tmp_path / "sys.npz"
    p.write_bytes(b"PK" + data)
    with pytest.raises(ioc.InputError):
        read_system(p)


@pytest.mark.parametrize("path", sorted(CORPUS.glob("*")), ids=lambda p: p.name)
def test_corpus_regressions(path, tmp_path, capsys):
    """Inputs that once crashed the reader: each must now be a clean input error."""
    from ioc.apps.cli import main

    if path.suffix == ".json":
        with pytest.raises(ioc.InputError):
            read_system(path)
        return
    code = main(["fit", str(path), "--method", "utility-ls", "--quiet"])
    _, err = capsys.readouterr()
    assert code == 2, err
    assert_one_error_line(err)


EXTREMES = {  # (scale of x, of u, of xi): each once crashed a method or returned NaN (closing notes)
    "tiny_x": (1e-160, 1.0, 1.0), "huge_x": (1e160, 1.0, 1.0), "tiny_all": (1e-150, 1e-150, 1e-300),
    "huge_xi": (1.0, 1.0, 1e300), "zero_xi": (1.0, 1.0, 0.0),
}


@pytest.fixture(scope="module")
def extreme_files(tmp_path_factory):
    from ioc.io import write_csv, write_system

    out = tmp_path_factory.mktemp("extremes")
    sc = ioc.get_scenario("f16-nondiagonal")
    ds = sc.dataset()
    write_system(sc.system, out / "s.json")
    for name, (cx, cu, cxi) in EXTREMES.items():
        trajs = [ioc.Trajectory(tr.t, tr.X * cx, tr.U * cu, None if tr.V is None else tr.V * cu, tr.xi * cxi,
                                name=tr.name) for tr in ds]
        write_csv(ioc.Dataset(tuple(trajs)), out / f"{name}.csv")
    return out


@pytest.mark.parametrize("case", sorted(EXTREMES))
@pytest.mark.parametrize("method", ["oneshot", "hippocampal", "utility-ls", "sdp", "trajectory"])
def test_extreme_values_end_in_an_answer_or_one_clean_error(case, method, extreme_files, tmp_path, capsys):
    from ioc.apps.cli import main

    argv = ["fit", str(extreme_files / f"{case}.csv"), "--method", method, "--json", str(tmp_path / "r.json"),
            "--quiet", "--system", str(extreme_files / "s.json")]
    if method == "hippocampal":
        argv += ["--alpha", "auto"]
    code = main(argv)
    _, err = capsys.readouterr()
    assert code in (0, 2, 3, 4), err  # never 1, an internal error
    if code:
        assert_one_error_line(err)
    else:
        result = json.loads((tmp_path / "r.json").read_text())
        for key in ("S", "R", "K"):
            assert np.isfinite(np.array(result[key], float)).all()
