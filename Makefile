# Each target bootstraps .venv itself, so one command works on a fresh machine.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
NODE_STAMP := node_modules/.installed

.PHONY: serve test check bench lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# Node tools for the client tests (Comunica); skipped, and those tests skip, without npm.
$(NODE_STAMP): package.json package-lock.json
	if command -v npm >/dev/null; then npm ci --no-audit --no-fund --loglevel=error && touch $(NODE_STAMP); \
	else echo "npm not found: the Comunica tests will skip"; fi

serve: $(STAMP)
	$(BIN)/waitr serve --demo

# Every test, in TEST_WORKERS processes: a test file stays in one (its module fixtures are built
# once). --no-loadscope-reorder keeps the order tests/conftest.py gives (the longest files
# first); xdist would otherwise hand out the files with the most tests first.
TEST_WORKERS ?= 3
test: $(STAMP) $(NODE_STAMP)
	$(BIN)/ruff check app tests bench migrations
	$(BIN)/python -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder --durations=15

# The fast tier: lint, then every test but the slow and Docker ones, on the embedded store and
# SQLite only, in parallel workers (see the README's Tests).
check: $(STAMP) $(NODE_STAMP)
	$(BIN)/ruff check app tests bench migrations
	$(BIN)/python -m pytest --fast -q -n auto

bench: $(STAMP)
	$(BIN)/python bench/bench_pipeline.py

lint: $(STAMP)
	$(BIN)/ruff check app tests bench migrations

clean:
	rm -rf $(VENV) var .pytest_cache
