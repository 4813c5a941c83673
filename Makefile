# Two commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.ctoprl-installed
# Exact versions of everything `make setup` installs (see tools/lockfile.py).
LOCK   := constraints.txt
# The bench extra (SBX, JAX: the peer of bench/throughput.py), locked beside it.
BENCH_LOCK := bench/constraints.txt
# Where pip finds torch's CPU build when no local copy is at hand, e.g.
# `make setup TORCH_INDEX=https://download.pytorch.org/whl/cpu`.
TORCH_INDEX ?=
TORCH_FROM := $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX),)
# `make test-latest` / `make lock`: the newest release of every dependency but torch, kept
# at this CPU build (the newest torch on PyPI is a multi-GB CUDA build).
LATEST ?= .venv-latest
LATEST_TORCH ?= torch==2.13.0

.PHONY: setup demo test test-fast test-random test-latest lock lint bench bench-setup lock-bench clean

# Everything from the lock, torch first (a plain `torch` pulls a multi-GB CUDA build), the
# package built without build isolation so that its build backend is the locked one too;
# then a check that nothing outside the lock crept in.
$(STAMP): pyproject.toml $(LOCK)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q -c $(LOCK) pip setuptools
	$(PY) -m pip install -q -c $(LOCK) $(TORCH_FROM) torch
	$(PY) -m pip install -q -c $(LOCK) --no-build-isolation -e ".[dev,ray,video,wandb,dmc]"
	$(PY) tools/lockfile.py check $(PY) $(LOCK) $(BENCH_LOCK)
	touch $(STAMP)

setup: $(STAMP)

# A short real cTOP training on Hopper-v5 (a few minutes on 2 cores): prints the run folder,
# the final score and writes learning_curve.png and beta.png there.
demo: setup
	$(VENV)/bin/ctoprl train --algo ctop --env Hopper-v5 --seed 0 --total-steps 15000 \
		--random-steps 5000 --eval-every 2500 --eval-episodes 5 --out runs/demo --overwrite
	@echo "plots: runs/demo/learning_curve.png runs/demo/beta.png"

# The suite on PYTEST_WORKERS pytest-xdist workers (default: one per core, at most 4; every
# run a test makes is pinned to one thread, so the workers do not oversubscribe the cores;
# 0: in the pytest process alone), each test file on one worker (--dist loadfile: a module
# fixture is made once). A fixed order, the heaviest files first (tests/conftest.py's
# HEAVY_FIRST, so that the workers end together; pytest-randomly off; `make test-random`
# shuffles it, its seed printed at the top), and the 15 slowest tests at the end.
PYTEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)
PYTEST := $(PY) -m pytest -q -p no:randomly -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder

test: setup
	$(PYTEST) --durations=15

test-fast: setup
	$(PYTEST) -m "not slow"

# The whole suite in a random order (another order each time, its seed in the command
# line make prints; `make test-random SEED=N` repeats the order of seed N): no test may
# depend on another's side effects.
SEED ?= $(shell od -An -N2 -tu2 /dev/urandom | tr -d ' ')
test-random: setup
	$(PY) -m pytest -q -p randomly -n $(PYTEST_WORKERS) --dist loadfile \
		-p no:cacheprovider --randomly-seed=$(SEED) --durations=15

# The suite against the newest releases (no lock), in a venv of its own: an upstream
# release that breaks ctoprl shows here without breaking `make test`.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install -q --upgrade pip setuptools
	$(LATEST)/bin/python -m pip install -q $(TORCH_FROM) $(LATEST_TORCH)
	$(LATEST)/bin/python -m pip install -q -e ".[dev,ray,video,wandb,dmc]"
	$(LATEST)/bin/python -m pip list --format=freeze > $(LATEST)/versions.txt
	$(LATEST)/bin/python -m pytest -q -p no:cacheprovider -p no:randomly

# A new lock: frozen from the newest releases once the whole suite passes on them.
lock: test-latest
	$(LATEST)/bin/python tools/lockfile.py write $(LATEST)/bin/python $(LOCK)

lint: setup
	$(VENV)/bin/ruff check ctoprl tests bench tools

# The throughput benchmark with SBX measured in the same invocation, in both precisions
# (bf16 only where it is native: AMX or AVX512-BF16; elsewhere it is emulated, ~45x slower).
bench: bench-setup
	$(PY) bench/throughput.py --quick --precision f32
	@if $(PY) -c "import sys, ctoprl.hardware as h; sys.exit(not h.bf16_native('cpu'))"; then \
		$(PY) bench/throughput.py --quick --precision bf16; \
	else echo "bench: bf16 skipped, emulated here: $$($(PY) -c "import ctoprl.hardware as h; print(h.describe())")"; fi

bench-setup: setup
	$(PY) -m pip install -q -c $(LOCK) -c $(BENCH_LOCK) --no-build-isolation -e ".[bench]"
	$(PY) tools/lockfile.py check $(PY) $(LOCK) $(BENCH_LOCK)

# A new bench lock: the newest SBX and JAX that fit the main lock.
lock-bench: setup
	$(PY) -m pip install -q -c $(LOCK) --no-build-isolation -e ".[bench]"
	$(PY) tools/lockfile.py write $(PY) $(BENCH_LOCK) --beside $(LOCK)

clean:
	rm -rf $(VENV) $(LATEST) runs .pytest_cache
