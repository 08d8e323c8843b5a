# Each target bootstraps .venv itself, so one command works on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: serve test bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

serve: $(STAMP)
	$(BIN)/waitr serve --demo

test: $(STAMP)
	$(BIN)/ruff check app tests bench migrations
	$(BIN)/python -m pytest

bench: $(STAMP)
	$(BIN)/python bench/bench_pipeline.py

lint: $(STAMP)
	$(BIN)/ruff check app tests bench migrations

clean:
	rm -rf $(VENV) var .pytest_cache
