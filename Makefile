# The workspace's commands. `make demo` and `make test` set up .venv first (idempotent).
SHELL := /bin/bash
VENV := .venv
ISO := scripts/isolated
PYTEST_ARGS ?=
# the suite's workers (pytest-xdist; each on a ROS domain of its own, conftest.py); 0: one process
TEST_WORKERS ?= 2

.PHONY: setup demo test bench bench-fresh lint colcon clean bags

setup:
	@scripts/setup.sh

demo: setup
	@$(ISO) $(VENV)/bin/pmsm demo

# Regenerate the reference bags of bags/ (lockstep Tests 1-3 x PID/FSTOPID + a chirp run).
bags: setup
	@$(ISO) $(VENV)/bin/pmsm make-bags bags --force

test: setup
	@$(ISO) $(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist worksteal --durations=20 $(PYTEST_ARGS)

bench: setup
	@$(ISO) $(VENV)/bin/python bench/run.py $(BENCH_ARGS)

# `make demo` in fresh clones from nothing (bench/bench_start.py): outside the private network
# namespace, as the set-ups download from PyPI; each demo isolates its own nodes
bench-fresh: setup
	@PMSM_BENCH_FRESH=1 $(VENV)/bin/python bench/run.py start

lint: setup
	@$(VENV)/bin/ruff check src test bench

colcon: setup
	@$(VENV)/bin/colcon build --base-paths src --build-base build --install-base install

clean:
	rm -rf build install log
