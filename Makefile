# make demo | make test | make bench | make docs — each creates .venv once and installs the package into it.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DOCSTAMP := $(VENV)/.installed-docs

.PHONY: demo test test-ordered bench lint docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Reinstall only when the package metadata changes.
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test,distributed]"
	# An editable install leaves the sources uncompiled; with PYTHONDONTWRITEBYTECODE set every
	# command would compile them again at start-up (about 0.3 s).
	$(BIN)/python -m compileall -q ioc
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python examples/paper_figures.py report
	$(BIN)/ioc compare f16-nondiagonal --out report
	@echo "report written to report/report.md (figures: report/*.png)"

lint: $(STAMP)
	$(BIN)/ruff check .

# In an order drawn afresh each run (pytest-randomly prints the seed; -p randomly --randomly-seed=N
# repeats it), on a worker process per core up to four (pytest-xdist; -n 0 runs it in this one);
# test-ordered runs the suite in file order in one process.
test: $(STAMP) lint
	$(BIN)/python -m pytest -q -p randomly -n auto --maxprocesses=4

test-ordered: $(STAMP)
	$(BIN)/python -m pytest -q -p no:randomly -n 0

# The documentation tools (the "docs" extra), once; then the HTML site, warnings as errors.
$(DOCSTAMP): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	touch $(DOCSTAMP)

docs: $(DOCSTAMP)
	$(BIN)/python -m sphinx -b html -W --keep-going -q docs docs/_build/html
	@echo "documentation written to docs/_build/html/index.html"

bench: $(STAMP)
	$(BIN)/python comparisons/bench.py --out results/bench

clean:
	rm -rf $(VENV) report .pytest_cache docs/_build docs/_generated
