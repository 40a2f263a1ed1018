# hoi: two commands on a fresh machine.
#   make demo   install everything (venv, Python packages, system library) and run `hoi demo`
#   make test   install everything and run ruff + the test suite
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.hoi-installed
# Two cores: keep BLAS/OpenMP/numba/torch from oversubscribing them.
export OMP_NUM_THREADS ?= 1
export OPENBLAS_NUM_THREADS ?= 1
export MKL_NUM_THREADS ?= 1
export NUMBA_NUM_THREADS ?= 2
export MPLBACKEND ?= Agg

.PHONY: install demo test lint bench clean

$(STAMP): pyproject.toml
	@bash scripts/system-deps.sh
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first, pinned to the CPU build on disk, so nothing pulls a CUDA build.
	$(PY) -m pip install -q "torch==2.13.0"
	$(PY) -m pip install -q -e ".[dev]"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/hoi demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -p no:cacheprovider

bench: $(STAMP)
	$(PY) benchmarks/hhmm_speed.py
	$(PY) benchmarks/activity_accuracy.py
	$(PY) benchmarks/tracking.py
	$(PY) benchmarks/retarget.py

clean:
	rm -rf $(VENV) hoi-demo .pytest_cache .ruff_cache
