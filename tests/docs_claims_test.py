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


# ---- "design §N" cross-references are links, and the links resolve ------------------------------

LINKING = [DOCS / "which-method.md", DOCS / "trajectory.md", DOCS / "getting-started.md", DOCS / "design.md",
           *sorted((DOCS / "examples").glob("*.md")), DOCS.parent / "README.md"]


def prose(path):
    """The lines of a markdown file outside code (fences, indented blocks, inline code spans)."""
    fence = False
    for line in path.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
            continue
        if fence or line.startswith("    ") or line.startswith("#"):
            continue
        yield re.sub(r"`[^`]*`", "", line)


def design_slugs():
    """The anchors of design.md's headings, as myst makes them (``myst_heading_anchors``)."""
    from myst_parser.slugs import github_slugify

    fence, slugs = False, set()
    for line in (DOCS / "design.md").read_text().splitlines():
        if line.lstrip().startswith("```"):
            fence = not fence
        elif not fence and re.match(r"^#{1,3} ", line):
            slugs.add(github_slugify(line.lstrip("#").strip()))
    return slugs


@pytest.mark.parametrize("path", LINKING, ids=lambda p: p.name)
def test_design_section_references_are_links(path):
    plain = [line for line in prose(path)
             if re.search(r"(?<!\[)(?:docs/)?design(?:\.md)? §\d", re.sub(r"\[[^\]]*\]\([^)]*\)", "", line))]
    assert not plain, plain


@pytest.mark.parametrize("path", LINKING, ids=lambda p: p.name)
def test_links_to_design_sections_resolve(path):
    pytest.importorskip("myst_parser")
    slugs = design_slugs()
    own = path.name == "design.md"
    targets = [m.group(1) for line in prose(path) for m in re.finditer(
        r"\]\((?:[./]*(?:docs/)?design\.md)?#([^)]+)\)" if own else r"\]\([./]*(?:docs/)?design\.md#([^)]+)\)", line)]
    assert all(t in slugs for t in targets), sorted(set(targets) - slugs)
