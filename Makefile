# Two commands do all the set-up on a fresh machine with only Python 3.10-3.13:
#   make demo   -> .venv, install, run the headless demo scenario, write out/demo.rrd, print summary
#   make test   -> .venv, install, run the whole test suite (slow integration tests included)
# Python 3.10-3.13: open3d 0.20 publishes no wheels for 3.14 and later. On 3.13 dm-control is
# installed without its labmaze dependency, which has no 3.13 wheels: the no-deps file's marker
# selects it there, and pip skips it elsewhere (see pyproject.toml).
# Without PYTHON=..., the first of these in that range is used: python3, then the versions
# whose whole dependency set pip resolves (3.12, 3.11), then 3.13 and 3.10.
PY_CHECK := import sys; v = sys.version_info[:2]; sys.exit(None if (3, 10) <= v < (3, 14) else "regassist needs Python 3.10-3.13, but %s is %s%s; pass PYTHON=/path/to/python3.12 (or 3.10, 3.11, 3.13)" % (sys.executable, sys.version.split()[0], " (open3d has no wheels for 3.14 and later)" if v >= (3, 14) else ""))
ifeq ($(origin PYTHON), undefined)
PYTHON := $(firstword $(foreach p,python3 python3.12 python3.11 python3.13 python3.10,$(shell $(p) -c '$(PY_CHECK)' >/dev/null 2>&1 && echo $(p))) python3)
endif
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
export OPENBLAS_NUM_THREADS ?= 1

.PHONY: install demo test test-fast lint bench clean

# A .venv without a working pip (venv failed, e.g. for want of Debian's python3-venv) is made anew.
$(STAMP): pyproject.toml requirements/dm-control-no-deps.txt
	@$(PYTHON) -c '$(PY_CHECK)'
	$(BIN)/python -m pip --version >/dev/null 2>&1 || $(PYTHON) -m venv --clear $(VENV)
	@$(BIN)/python -c '$(PY_CHECK)' || { echo "$(VENV) was made with that Python; remove it (rm -rf $(VENV)) and run make again" >&2; exit 1; }
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	$(BIN)/python -m pip install --quiet -e '.[ray]' || echo "warning: Ray is not available here; the Ray backend test will be skipped"
	$(BIN)/python -m pip install --quiet --no-deps -r requirements/dm-control-no-deps.txt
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
