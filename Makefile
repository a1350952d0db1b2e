# Two commands do all the set-up on a fresh machine with only Python >= 3.10:
#   make demo   -> .venv, install, run the headless demo scenario, write out/demo.rrd, print summary
#   make test   -> .venv, install, run the whole test suite (slow integration tests included)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: install demo test test-fast lint bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 10), "regassist needs Python >= 3.10, found " + sys.version.split()[0]'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pip install --quiet -e '.[ray]' || echo "warning: Ray is not available here; the Ray backend test will be skipped"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/regassist lab --obstacle-speed 0.2 --resolution 320x240 --save out/demo.rrd

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/realtime.py
	$(BIN)/python benchmarks/lab.py

clean:
	rm -rf out .pytest_cache
