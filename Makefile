# Handover Lab. The README's two commands: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run demo test lint typecheck pytest bench openapi clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

# The rating server on http://127.0.0.1:8000: SQLite file handover.db and trial files in
# handover-data/ in this folder, migrations applied, a demo session in an empty database.
run: $(STAMP)
	$(BIN)/handover serve

demo: $(STAMP)
	$(BIN)/handover simulate --speed 0.2 --seed 0 --out demo/static
	$(BIN)/handover simulate --speed 1.0 --seed 0 --out demo/dynamic

lint: $(STAMP)
	$(BIN)/ruff check sim app bench tests migrations
	$(BIN)/ruff format --check sim app bench tests migrations

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/pytest -q

test: lint typecheck pytest

bench: $(STAMP)
	$(BIN)/handover bench sim --trials 12
	$(BIN)/handover bench outcomes --seeds 8
	$(BIN)/handover bench refit

# docs/openapi.json: the API's schema as /openapi.json answers it, rewritten after a change
# to a route or a model (tests/api/test_openapi.py fails while it is stale).
openapi: $(STAMP)
	$(BIN)/handover openapi --out docs/openapi.json

clean:
	rm -rf $(VENV) demo handover-data handover.db handover.db-wal handover.db-shm .pytest_cache .mypy_cache .ruff_cache \
		.hypothesis
