# sandcal: the two set-up commands of the README.
#   make demo   - set up, then run ingest -> fit -> calibrate (fast preset) -> report on the bundled data
#   make test   - set up, then run the whole test suite (what CI runs)
VENV   ?= .venv
PYTHON ?= python3
BIN     = $(VENV)/bin

.PHONY: demo test setup browser bench clean-processed

$(BIN)/sandcal: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e ".[dev]"
	touch $@

setup: $(BIN)/sandcal

# Headless Chromium renders the HTML report in its test; Debian's package.
# Best effort: without it (no root, no apt) that one test is skipped with its reason.
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1 && \
	  (apt-get install -y -q chromium || (apt-get update -q && apt-get install -y -q chromium)) ; } || \
	  echo "chromium not installed: the report rendering test will be skipped"

demo: setup
	$(BIN)/sandcal demo

test: setup browser
	$(BIN)/python -m pytest -n auto --dist loadfile

bench: setup
	$(BIN)/python benchmarks/run.py

clean-processed:
	find processed -mindepth 1 ! -name README.md -delete
