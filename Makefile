# Handover Lab. The README's two commands: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run demo test lint typecheck pytest bench openapi lock wheelhouse clean

# The environment comes from the lock file (exact versions, hashes checked), then the
# project itself on top, without its dependencies and built with the locked setuptools
# (docs/development.md#the-lock-files). pip never removes what a newer lock dropped:
# `make clean` first then.
$(STAMP): pyproject.toml requirements/dev.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet --require-hashes -r requirements/dev.txt
	$(BIN)/pip install --quiet --no-deps --no-build-isolation -e .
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

# requirements/*.txt from pyproject.toml's ranges and requirements/constraints.txt, keeping
# every version already locked that still fits (`uv pip compile --upgrade` moves them on).
# app.txt: what the image installs; build.txt: what building the wheel needs; dev.txt: both,
# the benchmarks' and Ray's extras and the dev tools, in one resolution.
LOCK := $(BIN)/uv pip compile --universal --python-version 3.11 --generate-hashes --quiet \
	-c requirements/constraints.txt --custom-compile-command 'make lock'
lock: $(STAMP)
	$(LOCK) pyproject.toml --extra postgresql -o requirements/app.txt
	$(LOCK) requirements/build.in -o requirements/build.txt
	$(LOCK) pyproject.toml requirements/build.in --extra postgresql --extra bench --extra ray \
		--group pyproject.toml:dev -o requirements/dev.txt

# The image's locked wheels, for an offline `docker build` / `podman build` (docs/deployment.md).
wheelhouse:
	$(PYTHON) -m pip download --quiet --require-hashes --no-deps --only-binary=:all: \
		--dest wheelhouse -r requirements/app.txt -r requirements/build.txt

clean:
	rm -rf $(VENV) demo handover-data handover.db handover.db-wal handover.db-shm .pytest_cache .mypy_cache .ruff_cache \
		.hypothesis wheelhouse/*.whl
