# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv and install
# the pinned requirements into it first (nothing by hand).
SHELL := /bin/bash
# The venv's interpreter: the distribution's python3.11 when it has one with venv support
# (Debian and Ubuntu build it with PGO and LTO and link it statically: the replay runs ≈ 10 %
# faster on it than on a default source build such as pyenv's, which links a shared
# libpython without either), else python3 from PATH.  `make PYTHON=...` chooses another.
SYS_PYTHON := $(shell /usr/bin/python3.11 -c 'import ensurepip, sys; print(sys.executable)' 2>/dev/null)
PYTHON ?= $(if $(SYS_PYTHON),$(SYS_PYTHON),python3)
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.wpm-installed
# mypy --strict on the whole product (the pure core and the I/O and ROS layers alike).
CORE := wheel_power_manager msg_adapters
PYTEST_ARGS ?=

.PHONY: venv demo test lint unit vcan bench clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt setup.py
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check --upgrade pip
	$(PY) -m pip install -q --disable-pip-version-check -r requirements-dev.txt
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	@# compile the numba kernels once, at install, into their on-disk cache
	$(PY) -c 'import wheel_power_manager.pipeline, wheel_power_manager.sim, wheel_power_manager.replay.engine, wheel_power_manager.io.bag_replay'
	@touch $@

demo: venv
	$(VENV)/bin/wpm demo

lint: venv
	$(VENV)/bin/ruff check wheel_power_manager msg_adapters test bench
	$(VENV)/bin/mypy $(CORE)

unit: venv
	@# a kernel module may have changed since install: compile before the timed tests do
	$(PY) -c 'import wheel_power_manager.pipeline, wheel_power_manager.sim, wheel_power_manager.replay.engine, wheel_power_manager.io.bag_replay'
	$(VENV)/bin/pytest -q -p no:cacheprovider $(PYTEST_ARGS) test

vcan: venv
	bash tools/vcan_qemu/run.sh

test: lint unit vcan

bench: venv
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b --quick || exit 1; done

clean:
	rm -rf $(VENV) build install log out .pytest_cache .mypy_cache .ruff_cache
