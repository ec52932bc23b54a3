# imucap: the two commands of the README are `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test test-fast bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## the main job
demo: $(STAMP)
	$(VENV)/bin/imucap serve --demo

## the whole test suite
test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) benchmarks/orientation_accuracy.py
	$(PY) benchmarks/orientation_speed.py
	$(PY) benchmarks/displacement_footshoe.py
	$(PY) benchmarks/ingest_capacity.py
	$(PY) benchmarks/simulate_speed.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
