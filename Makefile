# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ctoprl-installed

.PHONY: setup demo test test-fast lint bench clean

# torch first, pinned: a CPU build is cached locally and a plain `torch` pulls a multi-GB
# CUDA build. Then the package with its dev and Ray extras.
$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev,ray]"
	touch $(STAMP)

setup: $(STAMP)

# A short real cTOP training on Hopper-v5 (a few minutes on 2 cores): prints the run folder,
# the final score and writes learning_curve.png and beta.png there.
demo: setup
	$(VENV)/bin/ctoprl train --algo ctop --env Hopper-v5 --seed 0 --total-steps 15000 \
		--random-steps 5000 --eval-every 2500 --eval-episodes 5 --out runs/demo --overwrite
	@echo "plots: runs/demo/learning_curve.png runs/demo/beta.png"

test: setup
	$(PY) -m pytest -q --durations=15

test-fast: setup
	$(PY) -m pytest -q -m "not slow"

lint: setup
	$(VENV)/bin/ruff check ctoprl tests bench

bench: setup
	$(PY) bench/throughput.py --quick

clean:
	rm -rf $(VENV) runs .pytest_cache
