"""The README's Python code blocks run as written, and the README starts with its two commands."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_readme_starts_with_the_two_commands():
    text = README.read_text()
    first = re.search(r"^```sh\n(.*?)^```", text, flags=re.S | re.M)
    assert first is not None and text.index("```") == first.start(), "the first code block must be the commands"
    commands = [line.split("#")[0].strip() for line in first.group(1).splitlines() if line.strip()]
    assert commands == ["make demo", "make test"]


def test_readme_has_python_blocks():
    assert python_blocks(README.read_text())


@pytest.mark.parametrize("index", range(len(python_blocks(README.read_text()))))
def test_readme_python_block_runs(index, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a block that writes files writes them here
    code = python_blocks(README.read_text())[index]
    exec(compile(code, f"README.md:python-block-{index}", "exec"), {"__name__": "__readme__"})
    assert capsys.readouterr().out  # every block shows something
