"""Inputs that once answered 500, or 400 naming nothing, get a 4xx that names the field."""

from __future__ import annotations

import pytest

from tests.api.conftest import ADMIN, Server

TOO_BIG = 2**63  # one past a signed 64-bit integer, the database's row id


@pytest.mark.parametrize(
    "method, url, body",
    [
        ("get", f"/api/trials/{TOO_BIG}/replay.viser", None),  # no token needed
        ("post", f"/api/sessions/{TOO_BIG}/raters", {"name": "a", "join_code": "x"}),
        ("get", f"/api/sessions/{TOO_BIG}/next", None),
        ("post", f"/api/sessions/{TOO_BIG}/undo", {"client_id": "u"}),
        ("get", f"/api/pairs/1/{TOO_BIG}/view", None),
        ("post", f"/api/trials/{TOO_BIG}/scores", {"score": 5, "client_id": "s"}),
    ],
)
def test_an_id_past_64_bits_is_a_422_naming_it(
    server: Server, method: str, url: str, body: dict[str, object] | None
) -> None:
    rater = server.join(server.create_session("ids"))  # rater routes refuse an admin first
    r = server.client.request(method, url, json=body, headers=rater)
    assert r.status_code == 422, r.text
    assert "less than or equal to 9223372036854775807" in r.json()["detail"]
    assert r.json()["errors"][0]["field"] in ("trial_id", "session_id", "trial_b")


def test_an_id_past_64_bits_in_a_body_is_a_422_naming_it(server: Server) -> None:
    session = server.create_session("ids")
    rater = server.join(session)
    r = server.client.post(
        f"/api/sessions/{session['id']}/preferences",
        headers=rater,
        json={"trial_a": 1, "trial_b": TOO_BIG, "choice": "a", "client_id": "p"},
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "trial_b", r.text
    r = server.client.post(
        f"/api/trials/{TOO_BIG - 1}/skips",
        headers=rater,
        json={"client_id": "k", "other_trial_id": TOO_BIG},
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "other_trial_id"


def test_a_signature_of_any_characters_is_refused_not_a_crash(server: Server) -> None:
    r = server.client.get("/api/pairs/1/2/replay.viser", params={"sig": "é" * 32})
    assert r.status_code == 403 and r.json()["detail"].startswith("sig:")


@pytest.mark.parametrize(
    "raw, reason",
    [
        (b'{"name": "\xff\xfe", "join_code": "x"}', "not valid UTF-8"),
        (b"[" * 2000 + b"]" * 2000, "nested too deeply"),  # under the 4 KiB limit
    ],
)
def test_a_body_that_cannot_be_parsed_is_a_422_naming_the_body(
    server: Server, raw: bytes, reason: str
) -> None:
    session = server.create_session("parse")
    r = server.client.post(
        f"/api/sessions/{session['id']}/raters",
        content=raw,
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422, r.text
    assert r.json()["errors"] == [{"field": "body", "message": r.json()["errors"][0]["message"]}]
    assert r.json()["detail"].startswith(f"body: {reason}")


def test_a_boolean_is_not_taken_for_an_integer(server: Server) -> None:
    r = server.client.post(
        "/api/sessions", headers=ADMIN, json={"name": "b", "config": {"seed": False}}
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "config.seed", r.text
    r = server.client.post(
        "/api/sessions", headers=ADMIN, json={"name": "b", "config": {"batch_size": True}}
    )
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "config.batch_size"
