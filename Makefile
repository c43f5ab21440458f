# `make test` and `make reproduce` each create .venv if it is missing, install the
# project editable with its dev extra (torch is installed once per venv), and run.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test reproduce bench lint clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): $(PY) setup.cfg pyproject.toml
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest

# --force: `make reproduce` regenerates its own runs/reproduce (knowledge bases from empty)
reproduce: $(STAMP)
	$(VENV)/bin/hmrcs reproduce --force

bench: $(STAMP)
	$(VENV)/bin/hmrcs bench env

lint: $(STAMP)
	$(PY) -m ruff check .

clean:
	rm -rf build dist *.egg-info .pytest_cache
