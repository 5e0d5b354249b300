# The whole set-up is `make demo` then `make test`: the venv is created on first use.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all test-timed lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/skylight demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2

# everything but the wall-clock assertions (those need a quiet machine: test-timed)
test-all: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 -m 'not timed'

# the tests that assert wall-clock time, one at a time, printing their figures
test-timed: $(STAMP)
	$(BIN)/python -m pytest -q -s -p no:xdist -m timed

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	$(BIN)/mypy

clean:
	rm -rf $(VENV) .pytest_cache out
