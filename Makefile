# The whole set-up is `make demo` then `make test`: the venv is created on first use and filled
# from uv.lock, so every machine installs exactly the versions CI passed with.
PY ?= python3.11
UV_VERSION := 0.13.15
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# uv uses the venv made here with $(PY), never a Python it would download.
export UV_PYTHON_DOWNLOADS := never
export UV_PROJECT_ENVIRONMENT := $(VENV)

.PHONY: demo test test-all test-timed lint lock bench clean

$(STAMP): pyproject.toml uv.lock
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	test -x $(BIN)/uv || $(BIN)/python -m pip install -q uv==$(UV_VERSION)
	$(BIN)/uv sync --locked --all-extras --compile-bytecode --python $(BIN)/python
	touch $(STAMP)

# Bytecode for the project's own modules. uv (unlike pip) writes none at install unless asked
# (--compile-bytecode above, for the dependencies), and where PYTHONDONTWRITEBYTECODE is set,
# as on this project's CI machines, Python writes none at import either: every process of a
# mission (runner, scheduler, rover, re-optimisation worker) then compiled trimesh, scipy and
# the project from source at each start, 3 CPU seconds of a scheduler's 4.6 s import. Only
# files changed since the last run are compiled again.
.PHONY: bytecode
bytecode: $(STAMP)
	$(BIN)/python -m compileall -q -j 0 planner services schemas ground >/dev/null

# Upgrade every pin to today's releases within pyproject.toml's ranges; then run `make lint
# test` and commit uv.lock with what changed.
lock: $(STAMP)
	$(BIN)/uv lock --upgrade --python $(BIN)/python

demo: bytecode
	$(BIN)/skylight demo

test: bytecode
	$(BIN)/python -m pytest -q -n 2

# everything but the wall-clock assertions (those need a quiet machine: test-timed)
test-all: bytecode
	$(BIN)/python -m pytest -q -n 2 -m 'not timed'

# the tests that assert wall-clock time, one at a time, printing their figures
test-timed: bytecode
	$(BIN)/python -m pytest -q -s -p no:xdist -m timed

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy

clean:
	rm -rf $(VENV) .pytest_cache out
