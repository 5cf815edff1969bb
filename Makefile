# Two entry points (see README): `make demo` runs the main job, `make test` runs the test suite.
# Each one creates .venv and installs the project into it on first use.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	@# setuptools notes, as a warning, that an editable install finds the package through a path
	@# finder (planners/, viz/, scenes/ map into fastron_ompl): information, not a problem
	PYTHONWARNINGS='ignore:Editable installation:UserWarning' $(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

.PHONY: install demo test bench
install: $(STAMP)

demo: $(STAMP)
	$(BIN)/fastron-ompl run scenes/planar_2dof_crossing.yaml --html planar_2dof_crossing.html

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_model.py
