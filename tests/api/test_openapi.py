"""The OpenAPI schema tells the truth: the committed docs/openapi.json is the app's, every
422 is declared as the body the app answers, the bearer scheme is on the operations that
take a token, and the paths the schema does not list answer what HTTP says."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.api.openapi import SCHEMA_FILE, schema_json
from app.main import create_app
from app.settings import Settings
from tests.api.conftest import ADMIN, ADMIN_TOKEN

ROOT = Path(__file__).resolve().parents[2]
REGENERATE = "make openapi (or: handover openapi --out docs/openapi.json)"


def _settings(tmp_path: Path) -> Settings:
    return Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}",
        data_dir=tmp_path / "data",
        admin_token=ADMIN_TOKEN,
    )


@pytest.fixture
def app(tmp_path: Path) -> FastAPI:
    """The app, built but not started (the schema needs no database)."""
    return create_app(_settings(tmp_path), run_orchestrator=False, migrate=False)


@pytest.fixture
def schema(app: FastAPI) -> dict[str, Any]:
    return app.openapi()


def _operations(schema: dict[str, Any]) -> Iterator[tuple[str, dict[str, Any]]]:
    for path, item in schema["paths"].items():
        for method, operation in item.items():
            yield f"{method.upper()} {path}", operation


def test_the_committed_schema_is_the_apps(app: FastAPI) -> None:
    committed = ROOT / SCHEMA_FILE
    assert committed.is_file(), f"{SCHEMA_FILE} is missing: run {REGENERATE}"
    assert committed.read_text(encoding="utf-8") == schema_json(app), (
        f"{SCHEMA_FILE} is not the app's schema: run {REGENERATE} and commit it"
    )


def test_every_422_is_the_body_the_app_answers(schema: dict[str, Any]) -> None:
    components = schema["components"]["schemas"]
    assert "HTTPValidationError" not in components and "ValidationError" not in components
    declared = 0
    for name, operation in _operations(schema):
        if "422" in operation["responses"]:
            declared += 1
            content = operation["responses"]["422"]["content"]["application/json"]
            assert content["schema"] == {"$ref": "#/components/schemas/ValidationErrorOut"}, name
        for status, response in operation["responses"].items():
            if int(status) >= 400 and status != "422":
                assert response["content"]["application/json"]["schema"] == {
                    "$ref": "#/components/schemas/ErrorOut"
                }, (name, status)
    assert declared > 20


def test_the_bearer_scheme_is_on_every_operation_that_takes_a_token(schema: dict[str, Any]) -> None:
    scheme = schema["components"]["securitySchemes"]["BearerToken"]
    assert (scheme["type"], scheme["scheme"]) == ("http", "bearer")
    public = {
        "GET /api/health",
        "GET /api/trials/{trial_id}/replay.viser",
        "GET /api/pairs/{trial_a}/{trial_b}/replay.viser",
        "GET /api/protocol-presets",
        "POST /api/login",  # the token is the body
        "POST /api/logout",
    }
    optional = {"GET /api/sessions", "POST /api/sessions/{session_id}/raters"}
    for name, operation in _operations(schema):
        if name in public:
            assert "security" not in operation, name
        elif name in optional:
            assert operation["security"] == [{"BearerToken": []}, {}], name
        else:
            assert operation["security"] == [{"BearerToken": []}], name
            assert "401" in operation["responses"], name


def test_next_is_a_union_tagged_by_kind(schema: dict[str, Any]) -> None:
    answer = schema["paths"]["/api/sessions/{session_id}/next"]["get"]["responses"]["200"]
    union = answer["content"]["application/json"]["schema"]
    assert union["discriminator"]["propertyName"] == "kind"
    assert set(union["discriminator"]["mapping"]) == {"rate", "compare", "wait"}


def test_files_are_declared_with_their_content_types(schema: dict[str, Any]) -> None:
    paths = schema["paths"]
    for path in (
        "/api/trials/{trial_id}/replay.viser",
        "/api/pairs/{trial_a}/{trial_b}/replay.viser",
    ):
        assert set(paths[path]["get"]["responses"]["200"]["content"]) == {
            "application/octet-stream"
        }
    export = paths["/api/sessions/{session_id}/export"]["get"]["responses"]["200"]
    assert set(export["content"]) == {"application/json", "application/zip"}
    body = paths["/api/sessions/import"]["post"]["requestBody"]
    assert body["content"]["application/json"]["schema"]["properties"]["format"]["const"]


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(_settings(tmp_path), run_orchestrator=False)) as client:
        yield client


def test_import_answers_405_to_other_methods_not_a_422(client: TestClient) -> None:
    for method in ("GET", "HEAD", "PUT", "PATCH", "DELETE", "OPTIONS"):
        r = client.request(method, "/api/sessions/import", headers=ADMIN)
        assert r.status_code == 405 and r.headers["allow"] == "POST", (method, r.text)
        assert method == "HEAD" or r.json() == {"detail": "Method Not Allowed"}
    r = client.get("/api/sessions/imports", headers=ADMIN)  # still a bad session id
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "session_id", r.text


def test_a_422_raised_by_a_route_names_its_field(client: TestClient) -> None:
    r = client.post("/api/sessions/import", headers=ADMIN, content=b"{")
    assert r.status_code == 422, r.text
    assert r.json()["errors"] == [
        {"field": "body", "message": r.json()["detail"].removeprefix("body: ")}
    ]
    r = client.get("/api/pairs/3/3/view", headers=ADMIN)
    assert r.status_code == 422, r.text
    assert r.json() == {
        "detail": "trial_a and trial_b must differ",
        "errors": [{"field": "request", "message": "trial_a and trial_b must differ"}],
    }
