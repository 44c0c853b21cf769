"""The OpenAPI schema as a file. docs/openapi.json is `schema_json` of the app, committed so
that a change to the API shows in review: `make openapi` (`handover openapi --out
docs/openapi.json`) writes it, and tests/api/test_openapi.py fails while it is stale."""

from __future__ import annotations

import json

from fastapi import FastAPI

SCHEMA_FILE = "docs/openapi.json"  # from the repository's root


def schema_json(app: FastAPI) -> str:
    """The app's schema as text that changes only when the schema does: keys sorted, a
    two-space indent, a final newline."""
    return json.dumps(app.openapi(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"
