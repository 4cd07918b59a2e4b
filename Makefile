# Each target bootstraps .venv on a machine that has only python3 and pip.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_CORE := $(VENV)/.stamp-core
STAMP_TEST := $(VENV)/.stamp-test

.PHONY: demo test lint clean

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
	$(BIN)/ruff check jaxdyn tests

test: $(STAMP_TEST) lint
	$(BIN)/python -m pytest -q

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
