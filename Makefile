# Two commands: `make demo` (closed-loop capture of the paper's scenario, recorded to bags/)
# and `make test`. Both create .venv on a fresh machine; both are idempotent.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
STAMP := $(VENV)/.installed
# DDS traffic stays on this machine, on a domain of our own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 57
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export MPLBACKEND := Agg
# Small matrices everywhere: one BLAS thread per process (the suite runs several processes).
export OPENBLAS_NUM_THREADS := 1
export OMP_NUM_THREADS := 1

.PHONY: venv demo test lint bench clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt constraints.txt setup.py setup.cfg Makefile
	test -x $(VENV)/bin/python || $(PY) -m venv $(VENV)
	$(VENV)/bin/python -m pip install -q --disable-pip-version-check -r requirements-dev.txt -c constraints.txt
	$(VENV)/bin/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation --use-pep517 -e .
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/capture-suite --config config/paper_table1.yaml --report

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q -p no:cacheprovider --timeout=600 --timeout-method=thread test/

lint: $(STAMP)
	$(VENV)/bin/ruff check .

bench: $(STAMP)
	for b in bench/bench_*.py; do $(VENV)/bin/python $$b || exit 1; done

clean:
	rm -rf build install log *.egg-info
