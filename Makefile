# dynmap: every target installs what it needs into a local virtual environment.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test check lint typecheck pytest bench figures sample-bags clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

## demo: run the main job on a bundled sample log; prints where map.png is
demo: $(STAMP)
	$(BIN)/dynmap info sample_bags/doors.mcap
	$(BIN)/dynmap process sample_bags/doors.mcap -o out/demo --overwrite

## test: lint, type-check, then the whole test suite
test: check pytest

check: lint typecheck

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/python -m pytest

## bench: speed benchmarks; writes docs/benchmarks.md
bench: $(STAMP)
	$(BIN)/python benchmarks/run.py --output docs/benchmarks.md

## figures: process the samples and real logs; writes docs/scenarios.md and docs/images/
figures: $(STAMP)
	$(BIN)/python benchmarks/scenarios.py

## sample-bags: regenerate sample_bags/ byte for byte
sample-bags: $(STAMP)
	$(BIN)/python -m dynmap_cli.sim sample_bags

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache out
