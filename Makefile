# Two commands on a fresh machine: `make demo` and `make test`.
# Another Python: `make test PYTHON=python3.13` (its own venv, .venv-3.13; or set VENV=...).
# Every install takes the exact versions of constraints.txt.
PYTHON ?= python3.11
ifeq ($(PYTHON),python3.11)
VENV   ?= .venv
else
VENV   ?= .venv-$(subst python,,$(notdir $(PYTHON)))
endif
BIN    := $(VENV)/bin
PIP    := $(BIN)/python -m pip install --quiet -c constraints.txt
STAMP  := $(VENV)/.installed
TSTAMP := $(VENV)/.installed-test

.PHONY: demo test bench clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys' >/dev/null 2>&1 || { echo "make: $(PYTHON) not found or does not run (set PYTHON=...)" >&2; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(PIP) -e .
	@touch $@

$(TSTAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(PIP) -e '.[test]'
	@touch $@ $(STAMP)

demo: $(STAMP)
	$(BIN)/ofdpath demo --out out/demo

test: $(TSTAMP)
	$(BIN)/python -m pytest -n 2 --dist loadfile --no-loadscope-reorder tests

bench: $(STAMP)
	$(PIP) -e '.[bench]'
	@for b in bench/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf out .pytest_cache
