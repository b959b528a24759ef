"""What the docs claim about each method agrees with the method registry."""

import re
from pathlib import Path

import pytest

import ioc

DOCS = Path(__file__).resolve().parents[1] / "docs"


def method_table():
    """The rows of which-method.md's table: method -> {column: cell}."""
    lines = [ln for ln in (DOCS / "which-method.md").read_text().splitlines() if ln.startswith("| `")]
    header = next(ln for ln in (DOCS / "which-method.md").read_text().splitlines() if ln.startswith("| method"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    rows = {}
    for ln in lines:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        name = re.sub(r"`", "", cells[0])
        if name in ioc.method_names():
            rows[name] = dict(zip(cols, cells))
    return rows


@pytest.mark.parametrize("method", sorted(set(ioc.method_names()) & set(method_table())))
def test_which_method_table_states_the_time_domains_each_method_takes(method):
    cell = next(v for k, v in method_table()[method].items() if k.startswith("digital"))
    assert cell.split()[0].lower() == ("yes" if ioc.get_method(method).discrete else "no")
