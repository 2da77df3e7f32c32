# Every target bootstraps .venv on a fresh machine by itself.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast check bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m fleet.demo --run-dir runs/demo

# Every test, on two workers; the tests that fly a fleet of processes run one after another on one
# of them (xdist_group "fleet"), everything else shares the other.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# The unit and in-process layers only (no process-level test, no long scenario): under a minute.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python -m bench.run --out bench/results.json

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
