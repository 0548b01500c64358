# sphere-track: everything a fresh machine with Python 3.11 and make needs.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: run test test-fast install clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip 'setuptools>=77' wheel
	$(BIN)/python -m pip install --quiet -e '.[test,bench]'
	# byte-compiled once here: where PYTHONDONTWRITEBYTECODE is set (some CI images, this
	# project's dev VM) no process ever writes them, and each would compile the sources again
	# (~0.1 s of every sphere-track process)
	$(BIN)/python -m compileall -q sphere_track cli conf
	touch $(STAMP)

install: $(STAMP)

run: $(STAMP)  ## the default experiment; prints the indicators
	$(BIN)/sphere-track run

# Workers for the suite (pytest-xdist). Twice the 2 cores: with the suite's CPU down to ~265 s, its
# wall-clock waits (real-time emulator runs, the SLURM queue, Ctrl-C tests) decide the rest, and 4
# workers overlap them with work (151 s against 178 s with 3, 150 s with 5; tests/README.md).
# loadgroup keeps the tests sharing a costly module fixture on one worker (tests/conftest.py:
# SHARED_FIXTURES).
TEST_WORKERS ?= 4

# The suite starts ~200 sphere-track processes: with PYTHONDONTWRITEBYTECODE set (some CI images
# set it) each one would compile the package's sources afresh (~0.15 s), so it is unset here.
test: $(STAMP)  ## the whole test suite
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -rA -n $(TEST_WORKERS) --dist loadgroup  # -rA: one line per test at the end, so a CI log shows what ran

# The quick loop while changing code: every test but the end-to-end modules (conftest.E2E: SLURM,
# Chromium, real-time robot links, the sweeps, the wheel, bench). Not what CI runs: `make test`.
test-fast: $(STAMP)  ## the suite without its end-to-end modules
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup -m "not e2e"

clean:
	rm -rf $(VENV) build *.egg-info
