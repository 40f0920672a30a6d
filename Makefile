# Two commands do all set-up from a fresh clone:
#   make run    the service on the built-in simulated rig (http://127.0.0.1:8000)
#   make test   installs what the tests need and runs them all
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
HOST   ?= 127.0.0.1
PORT   ?= 8000

.PHONY: run test test-fast coverage lint system-deps sim-trigger fake-ueye clean

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "rigsync needs Python >= 3.11, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# Reinstall only when the project's metadata changes.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	@touch $@

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@touch $@ $(VENV)/.installed

run: $(VENV)/.installed
	$(BIN)/rigsync serve --host $(HOST) --port $(PORT)

# As root with apt (CI), the Debian packages of the hardware-simulation tests are
# installed first; elsewhere those tests skip with a reason (and fail under CI=true).
system-deps:
	@scripts/system-deps.sh

# Parallel workers (pytest-xdist): one per core and one more, since many tests
# wait on a subprocess starting or a stream's next pair while another could use
# the core (on 2 cores: 570 s with 3 workers against 600-630 s with 2). A module
# with a module fixture stays on one worker (tests/conftest.py). Each worker runs
# OpenCV and BLAS on one thread, since workers that each spread over every core
# only fight for them. Tests that need the package index run under CI=true or
# RIGSYNC_TEST_NETWORK=1 (CI sets CI=true).
TEST_WORKERS ?= $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 1 )))
PYTEST := OPENCV_FOR_THREADS_NUM=1 OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 \
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadgroup

test: $(VENV)/.installed-test system-deps
	$(BIN)/ruff check .
	$(PYTEST)

# The unit tier: no subprocess, server, browser, simulator or slow pipeline (a minute).
test-fast: $(VENV)/.installed-test
	$(PYTEST) -m "not integration and not slow"

# Line coverage of the whole suite (pytest-cov), as a table and coverage.json.
coverage: $(VENV)/.installed-test system-deps
	$(PYTEST) --cov=rigsync --cov-report=term:skip-covered --cov-report=json

# The real trigger firmware in simavr, its UART on a pseudo-terminal linked at
# $(TRIGGER_PORT): a trigger board with no board (needs the Debian packages of
# `make system-deps`). Point a rig at it with `trigger: {port: $(TRIGGER_PORT)}`.
TRIGGER_PORT ?= /tmp/rigsync-trigger
sim-trigger:
	$(MAKE) -C firmware/arduino_trigger
	firmware/arduino_trigger/build/trigger_sim firmware/arduino_trigger/build/arduino_trigger.elf --link $(TRIGGER_PORT)

# The fake IDS uEye SDK (C): build/fake-ueye/libueye_api.so, the library the uEye
# driver loads with RIGSYNC_UEYE_LIB=build/fake-ueye/libueye_api.so (the tests build it too).
fake-ueye:
	$(MAKE) -C drivers/ueye/fake BUILD=$(CURDIR)/build/fake-ueye

lint: $(VENV)/.installed-test
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	scripts/typecheck.sh

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache *.egg-info
