"""A real app on a real SQLite file with a real process pool, shared by a module's tests."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.databases import BACKENDS, database_url

ADMIN_TOKEN = "test-admin-token"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
SMALL = {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5, "watch_gate": False}


@dataclass
class Server:
    client: TestClient
    settings: Settings

    @property
    def is_sqlite(self) -> bool:
        return self.settings.database_url.startswith("sqlite")

    def create_session(self, name: str = "s", **config: Any) -> dict[str, Any]:
        r = self.client.post(
            "/api/sessions", json={"name": name, "config": {**SMALL, **config}}, headers=ADMIN
        )
        assert r.status_code == 201, r.text
        return dict(r.json())

    def join(self, session: dict[str, Any], name: str = "rater") -> dict[str, str]:
        r = self.client.post(
            f"/api/sessions/{session['id']}/raters",
            json={"name": name, "join_code": session["join_code"]},
        )
        assert r.status_code == 201, r.text
        return {"Authorization": f"Bearer {r.json()['token']}"}

    def wait_until(self, condition: Callable[[], Any], timeout_s: float = 90.0) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = condition()
            if value:
                return value
            time.sleep(0.2)
        raise AssertionError("condition not met in time")

    def status(self, session_id: int) -> dict[str, Any]:
        r = self.client.get(f"/api/sessions/{session_id}", headers=ADMIN)
        assert r.status_code == 200, r.text
        return dict(r.json())

    def next_task(self, session_id: int, rater: dict[str, str]) -> dict[str, Any]:
        """The rater's next item, waiting out "simulating" and "refitting"."""

        def ready() -> dict[str, Any] | None:
            body = self.client.get(f"/api/sessions/{session_id}/next", headers=rater).json()
            return None if body["kind"] == "wait" else dict(body)

        return dict(self.wait_until(ready))


@pytest.fixture(scope="module", params=BACKENDS)
def server(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Server]:
    """The app on a real SQLite file, and again on a real PostgreSQL database when one is
    configured (tests.databases)."""
    root: Path = tmp_path_factory.mktemp("server")
    with database_url(request.param, root) as url:
        settings = Settings(
            database_url=url,
            data_dir=root / "data",
            admin_token=ADMIN_TOKEN,
            worker_processes=1,
            max_body_bytes=4096,
        )
        with TestClient(create_app(settings)) as client:
            yield Server(client, settings)
