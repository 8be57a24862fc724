# dynmap: every target installs what it needs into a local virtual environment.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: demo test check browser lint typecheck pytest bench figures accuracy robustness realmaps sample-bags clean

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
test: check browser pytest

## browser: Debian's chromium for the report test. As root with apt-get it is installed (apt-get
## install chromium, about 130 packages; the log is kept in .venv/browser-install.log); elsewhere
## the browser test is skipped with the reason. Under CI (CI=true) a browser that is missing and
## cannot be installed fails the run.
browser: $(STAMP)
	@if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then \
	  echo "browser: $$(command -v chromium || command -v chromium-browser)"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "browser: installing Debian's chromium (apt-get install chromium); log in $(VENV)/browser-install.log"; \
	  if { apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium; } >$(VENV)/browser-install.log 2>&1 \
	     && command -v chromium >/dev/null 2>&1; then echo "browser: installed $$(command -v chromium)"; \
	  else echo "browser: chromium could not be installed, see $(VENV)/browser-install.log"; \
	       [ "$${CI:-}" != true ] || exit 1; fi; \
	else \
	  echo "browser: chromium is missing and cannot be installed here (needs root and apt-get): the browser test is skipped"; \
	  [ "$${CI:-}" != true ] || exit 1; \
	fi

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
	$(BIN)/python -m benchmarks.run --output docs/benchmarks.md

## figures: process the samples and real logs; writes docs/scenarios.md and docs/images/
figures: $(STAMP)
	$(BIN)/python -m benchmarks.scenarios

## accuracy: both estimators against the ground truth of simulated scenarios; writes docs/accuracy.md
accuracy: $(STAMP)
	$(BIN)/python -m benchmarks.accuracy

## robustness: every file of ../shared/data through info and process -> docs/robustness.md
robustness: $(STAMP)
	$(BIN)/python -m benchmarks.robustness

## realmaps: the nav2 export against the textbook grid on every real CARMEN log -> docs/realmaps.md
realmaps: $(STAMP)
	$(BIN)/python -m benchmarks.realmaps

## sample-bags: regenerate sample_bags/ byte for byte
sample-bags: $(STAMP)
	$(BIN)/python -m dynmap_cli.sim sample_bags

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache out
