# pe_jax: every target installs what it needs first (a fresh clone works).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Parallel test workers (2 cores here); override with `make test WORKERS=1`.
WORKERS ?= 2
SMOKE ?=
SWEEP_ARGS ?=
SWEEP_WORKERS ?= auto

.PHONY: install test test-all lint format sweep figures bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -n $(WORKERS) --dist loadgroup -q --durations=15

test-all: $(STAMP)
	$(PY) -m pytest -n $(WORKERS) --dist loadgroup -q

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP)
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

sweep: $(STAMP)
	$(PY) -m experiments.sweep $(if $(SMOKE),--smoke,) --workers $(SWEEP_WORKERS) $(SWEEP_ARGS)

figures: $(STAMP)
	$(PY) -m experiments.plot

bench: $(STAMP)
	$(PY) -m benchmarks.bench

clean:
	rm -rf .pytest_cache **/__pycache__
