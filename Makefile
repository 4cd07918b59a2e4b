# Each target bootstraps .venv on a machine that has only python3 and pip.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_CORE := $(VENV)/.stamp-core
STAMP_TEST := $(VENV)/.stamp-test
STAMP_BENCH := $(VENV)/.stamp-bench

.PHONY: demo test test-fast lint bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP_CORE): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[mujoco]"
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[mujoco,test,examples]"
	touch $(STAMP_CORE) $@

demo: $(STAMP_CORE)
	$(BIN)/python -m jaxdyn demo

lint: $(STAMP_TEST)
	$(BIN)/ruff check jaxdyn tests benchmarks examples

# Two workers (the CI machine has 2 cores); each test module stays on one worker, the corpus'
# robots spread over both. Compiled kernels are shared by the tests of a worker and, through
# JAX's persistent compilation cache in .cache/jax, by both workers and later runs
# (tests/conftest.py; docs/testing.md has the times, `python tests/suite_times.py` measures).
PYTEST_WORKERS ?= 2

# Everything (what CI runs; not needed to use the library): about 35 minutes on 2 cores from a
# fresh clone (docs/testing.md has the times), about 16 once the compilation cache holds a run's
# executables.
test: $(STAMP_TEST) lint
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup --durations=15

# The developers' loop: every test file in both dtypes, each robot sweep on its sample robots,
# no example-robot-data corpus, no tests marked slow: 18 minutes on 2 cores from a fresh clone,
# about 4 minutes once the compilation cache holds a run's executables.
test-fast: $(STAMP_TEST) lint
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup --durations=15 \
		-m "not slow" --ignore=tests/test_corpus.py

$(STAMP_BENCH): pyproject.toml $(STAMP_TEST)
	$(BIN)/python -m pip install -q -e ".[mujoco,test,examples,bench]"
	touch $@

# The CPU benchmark against Pinocchio, MJX, frax and jaxsim (benchmarks/results/cpu.json, .png,
# docs/performance.md table), then the contact dynamics against Pinocchio (contacts_cpu.json).
bench: $(STAMP_BENCH)
	$(BIN)/python -m benchmarks.run --readme cpu --mjx-batches 4096 --mjx-max-batch 256 --mjx-dtypes float32 --derivatives-max-batch 4096
	$(BIN)/python -m benchmarks.contacts --docs contacts

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .cache
