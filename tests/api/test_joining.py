"""Joining by code is bounded: wrong codes are rate-limited per address and per session, a
code makes at most max_raters raters, the server bounds open sessions and queued trials,
and the join code never reaches the access log."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.api.access_log import ACCESS_LOGGER, redact
from app.db import models
from app.main import create_app
from app.settings import Settings
from tests.api.conftest import ADMIN, ADMIN_TOKEN
from tests.factories import mark_done

SMALL = {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5}


def _client(tmp_path: Path, **settings: Any) -> Iterator[TestClient]:
    config = Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}",
        data_dir=tmp_path / "d",
        admin_token=ADMIN_TOKEN,
        **settings,
    )
    with TestClient(create_app(config, run_orchestrator=False)) as client:
        yield client


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    yield from _client(
        tmp_path,
        join_failures_per_minute_per_address=4,
        join_failures_per_minute_per_session=6,
        max_open_sessions=3,
        max_queued_trials=8,
    )


def _session(c: TestClient, **config: Any) -> dict[str, Any]:
    r = c.post("/api/sessions", json={"name": "j", "config": {**SMALL, **config}}, headers=ADMIN)
    assert r.status_code == 201, r.text
    return dict(r.json())


def _join(c: TestClient, session: dict[str, Any], code: str | None) -> Any:
    """Join by code from the client's address (a TestClient's `client=` sets it)."""
    body = {"name": "r"} if code is None else {"name": "r", "join_code": code}
    return c.post(f"/api/sessions/{session['id']}/raters", json=body)


def test_wrong_codes_are_limited_per_address_then_per_session(tmp_path: Path) -> None:
    for client in _client(
        tmp_path, join_failures_per_minute_per_address=4, join_failures_per_minute_per_session=6
    ):
        session = _session(client)
        statuses = [_join(client, session, "wrong").status_code for _ in range(3)]
        statuses.append(_join(client, session, None).status_code)  # no code counts too
        assert statuses == [403, 403, 403, 401]
        refused = _join(client, session, session["join_code"])  # even the right code now
        assert refused.status_code == 429, refused.text
        assert 1 <= int(refused.headers["Retry-After"]) <= 60
        assert "from this address" in refused.json()["detail"]
        other = _session(client)  # the address is limited for every session
        assert _join(client, other, other["join_code"]).status_code == 429
        admin = client.post(
            f"/api/sessions/{session['id']}/raters", json={"name": "a"}, headers=ADMIN
        )
        assert admin.status_code == 201  # the admin is never limited


def test_a_session_guessed_at_from_many_addresses_is_limited(tmp_path: Path) -> None:
    config = Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}",
        data_dir=tmp_path / "d",
        admin_token=ADMIN_TOKEN,
        join_failures_per_minute_per_address=100,
        join_failures_per_minute_per_session=3,
    )
    app = create_app(config, run_orchestrator=False)
    with (
        TestClient(app) as first,
        TestClient(app, client=("10.0.0.2", 5000)) as second,
        TestClient(app, client=("10.0.0.3", 5000)) as third,
    ):
        session = _session(first)
        for c in (first, second, first):
            assert _join(c, session, "wrong").status_code == 403
        refused = _join(second, session, session["join_code"])
        assert refused.status_code == 429 and "to this session" in refused.json()["detail"]
        # an address that guessed nothing is not locked out by the others' guesses
        assert _join(third, session, session["join_code"]).status_code == 201
        other = _session(first)
        assert _join(second, other, other["join_code"]).status_code == 201


def test_a_join_code_makes_at_most_max_raters(client: TestClient) -> None:
    session = _session(client, max_raters=2)
    assert [_join(client, session, session["join_code"]).status_code for _ in range(3)] == [
        201,
        201,
        409,
    ]
    r = _join(client, session, session["join_code"])
    assert "max_raters" in r.json()["detail"]
    assert (
        client.post(
            f"/api/sessions/{session['id']}/raters", json={"name": "a"}, headers=ADMIN
        ).status_code
        == 201
    )


def server_state(client: TestClient, session_id: int) -> str:
    return str(client.get(f"/api/sessions/{session_id}", headers=ADMIN).json()["state"])


def test_the_server_bounds_open_sessions_and_queued_trials(client: TestClient) -> None:
    two = {**SMALL, "n_initial_trials": 2, "max_trials": 2}
    first = _session(client)
    _session(client)  # 6 queued trials of 8
    r = client.post("/api/sessions", json={"name": "x", "config": SMALL}, headers=ADMIN)
    assert r.status_code == 409 and "max_queued_trials" in r.json()["detail"], r.text
    _session(client, **two)  # 8 of 8, and 3 open sessions of 3
    r = client.post("/api/sessions", json={"name": "x", "config": two}, headers=ADMIN)
    assert r.status_code == 409 and "max_open_sessions" in r.json()["detail"], r.text
    client.post(
        f"/api/sessions/{first['id']}/state", json={"state": "finished"}, headers=ADMIN
    )  # its queued trials never run
    r = client.post("/api/sessions", json={"name": "x", "config": two}, headers=ADMIN)
    assert r.status_code == 201, r.text
    r = client.post(
        f"/api/sessions/{first['id']}/state", json={"state": "active"}, headers=ADMIN
    )  # reopening is bounded as creating is
    assert r.status_code == 409 and "max_open_sessions" in r.json()["detail"], r.text
    assert server_state(client, first["id"]) == "finished"


def test_imported_trials_awaiting_re_simulation_count_as_queued(client: TestClient) -> None:
    session = _session(client)  # 3 queued trials of 8
    with client.app.state.make_db() as db:  # type: ignore[attr-defined]
        ids = db.scalars(select(models.Trial.id).where(models.Trial.session_id == session["id"]))
        mark_done(db, list(ids))
    sid = session["id"]
    client.post(f"/api/sessions/{sid}/state", json={"state": "finished"}, headers=ADMIN)
    exported = client.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    for _ in range(2):  # each import: 3 done trials whose files the pool re-simulates
        r = client.post("/api/sessions/import", json=exported, headers=ADMIN)
        assert r.status_code == 201, r.text
    r = client.post("/api/sessions/import", json=exported, headers=ADMIN)  # 9 of 8
    assert r.status_code == 409 and "6 imported ones wait" in r.json()["detail"], r.text


def test_the_join_code_never_reaches_the_access_log(client: TestClient) -> None:
    assert (
        redact("/ui/join.html?session=3&code=Ab-9_x") == "/ui/join.html?session=3&code=<redacted>"
    )
    assert redact("/x?join_code=abc&y=1") == "/x?join_code=<redacted>&y=1"
    from uvicorn.logging import AccessFormatter

    record = logging.LogRecord(
        ACCESS_LOGGER,
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", "/ui/join.html?session=1&code=SECRET", "1.1", 200),
        None,
    )
    logger = logging.getLogger(ACCESS_LOGGER)
    assert all(f.filter(record) for f in logger.filters)  # the app installed its filter
    assert logger.filters
    line = AccessFormatter(fmt="%(request_line)s", use_colors=False).format(record)
    assert "SECRET" not in line and "code=<redacted>" in line
