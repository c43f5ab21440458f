# `make test` and `make reproduce` each create .venv if it is missing, install the
# project editable with its dev extra (torch is installed once per venv), and run.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: test reproduce bench lint layers docs clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

# id-marl-eval (the reader `hmrcs sweep export --marl-eval` is tested against) pins
# pandas==1.4.4, which has no wheel for Python >= 3.11: installed without its pins, with
# the two imports its reader needs.
$(STAMP): $(PY) setup.cfg pyproject.toml
	$(PY) -m pip install --quiet -e ".[dev]"
	$(PY) -m pip install --quiet --no-deps "id-marl-eval==0.0.4"
	$(PY) -m pip install --quiet colorama
	touch $(STAMP)

test: $(STAMP) layers docs
	$(PY) -m ruff check .
	$(PY) -m pytest

# The layers of .importlinter. The package's subpackages live in top-level folders (setup.cfg's
# package_dir), which import-linter cannot follow: it reads a tree of links laid out as the
# installed package (build/layers/hmrcs_marl/...), made afresh each time.
LAYERS := build/layers
layers: $(STAMP)
	rm -rf $(LAYERS) && mkdir -p $(LAYERS)/hmrcs_marl
	for f in hmrcs_marl/*; do ln -s "$$PWD/$$f" $(LAYERS)/hmrcs_marl/; done
	for d in agents envs human_models eval; do ln -s "$$PWD/$$d" $(LAYERS)/hmrcs_marl/$$d; done
	cd $(LAYERS) && PYTHONPATH=. $(CURDIR)/$(VENV)/bin/lint-imports --no-cache --config $(CURDIR)/.importlinter

# The docs site (mkdocs.yml): its API pages read the package through build/layers.
docs: layers
	$(VENV)/bin/mkdocs build --strict -d build/site

# --force: `make reproduce` regenerates its own runs/reproduce (knowledge bases from empty)
reproduce: $(STAMP)
	$(VENV)/bin/hmrcs reproduce --force

bench: $(STAMP)
	$(VENV)/bin/hmrcs bench env

lint: $(STAMP)
	$(PY) -m ruff check .

clean:
	rm -rf build dist *.egg-info .pytest_cache
