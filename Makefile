# Two commands for a newcomer: `make run` (set up, run the default job) and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# Only installed when the venv has no torch yet; any torch >= 2.2 works.
TORCH_SPEC ?= -r requirements/torch-cpu.txt

.PHONY: setup run lint test test-slow bench clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml requirements/torch-cpu.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e ".[test,watch,tb]"
	touch $@

run: setup
	$(VENV)/bin/fedmarl run

lint: setup
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

test: setup
	$(PY) -m pytest -q --durations=15

test-slow: setup
	$(PY) -m pytest -q -m slow

clean:
	rm -rf $(VENV) runs .pytest_cache

bench: setup
	$(PY) -m pip install -q -e ".[test,watch,bench]"
	$(PY) benchmarks/bench_sim.py
