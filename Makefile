# PhenoMVS: `make run` and `make test` do all set-up on a fresh machine.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup run demo test test-fast lint bench clean

$(STAMP): pyproject.toml constraints.txt scripts/system-deps.sh
	scripts/system-deps.sh
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

## The main job: the whole service on this machine (SQLite, local storage, no broker server), until Ctrl-C.
run: setup
	$(VENV)/bin/phenomvs serve

## A digital-twin plant, measured, against its true traits (no service).
demo: setup
	$(VENV)/bin/phenomvs demo

## All tests (slow end-to-end ones included).
test: setup
	$(VENV)/bin/ruff check shared services tests bench
	$(PY) -m pytest

## Static checks: undefined and unused names, import order.
lint: setup
	$(VENV)/bin/ruff check shared services tests bench

## Everything but the slow tests.
test-fast: setup
	$(PY) -m pytest -m 'not slow'

## Time, memory and accuracy of every stage; writes bench/results/*.json and prints the tables of docs/benchmarks.md.
bench: setup
	$(PY) bench/run_bench.py
	$(PY) bench/bench_skeleton.py
	$(PY) bench/bench_tomatopgt.py
	$(PY) bench/bench_render.py
	$(PY) bench/bench_reconstruct.py
	$(PY) bench/bench_rig.py
	$(PY) bench/bench_fruit.py
	$(PY) bench/bench_api.py
	$(PY) bench/bench_uploads.py
	PHENOMVS_LOAD_REPORT=bench/results/load.json $(PY) -m pytest -n 0 -q -s -p no:cacheprovider tests/reliability/test_load.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info shared/*.egg-info services/*/*.egg-info
