"""The pages' tokens as httpOnly cookies (app/api/cookies.py): set by a cookie join or a
log-in, used only when a request names them, refused from another site's page, and never
answered in a body or to a script."""

from __future__ import annotations

from collections.abc import Iterator
from http.cookies import SimpleCookie
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.api.conftest import ADMIN, ADMIN_TOKEN

SMALL = {"n_initial_trials": 2, "batch_size": 2, "max_trials": 4}
CALLER = "X-Handover-Caller"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    config = Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}",
        data_dir=tmp_path / "d",
        admin_token=ADMIN_TOKEN,
    )
    with TestClient(create_app(config, run_orchestrator=False)) as c:
        yield c


def _session(c: TestClient) -> dict[str, Any]:
    r = c.post("/api/sessions", json={"name": "c", "config": SMALL}, headers=ADMIN)
    assert r.status_code == 201, r.text
    return dict(r.json())


def _cookie_join(c: TestClient, session: dict[str, Any], **headers: str) -> Any:
    body = {"name": "r", "join_code": session["join_code"], "cookie": True}
    return c.post(f"/api/sessions/{session['id']}/raters", json=body, headers=headers)


def _set_cookie(response: Any) -> SimpleCookie:
    jar: SimpleCookie = SimpleCookie()
    for header in response.headers.get_list("set-cookie"):
        jar.load(header)
    return jar


def _raters(c: TestClient, session_id: int) -> list[dict[str, Any]]:
    r = c.get(f"/api/sessions/{session_id}/raters", headers=ADMIN)
    assert r.status_code == 200, r.text
    return list(r.json())


def test_a_cookie_join_keeps_the_token_out_of_the_body_and_out_of_scripts(
    client: TestClient,
) -> None:
    session = _session(client)
    r = _cookie_join(client, session)
    assert r.status_code == 201, r.text
    assert r.json()["token"] is None
    morsel = _set_cookie(r)[f"handover_rater_{session['id']}"]
    assert len(morsel.value) >= 20
    assert morsel["httponly"] and morsel["samesite"] == "strict" and morsel["path"] == "/api"
    assert int(morsel["max-age"]) == 90 * 24 * 3600
    assert not morsel["secure"]  # plain http on loopback; https sets it

    me = client.get("/api/me", headers={CALLER: f"rater:{session['id']}"})
    assert me.status_code == 200, me.text
    assert me.json()["id"] == r.json()["id"]
    # the cookie is never used unless the request names it (a plain link or form cannot)
    assert client.get("/api/me").status_code == 401
    # a bearer token join still answers the token, for API clients
    plain = client.post(
        f"/api/sessions/{session['id']}/raters",
        json={"name": "api", "join_code": session["join_code"]},
    )
    assert plain.status_code == 201 and plain.json()["token"]
    assert not plain.headers.get_list("set-cookie")


@pytest.mark.parametrize(
    "headers",
    [{"Origin": "http://evil.example"}, {"Sec-Fetch-Site": "cross-site"}],
    ids=["origin", "sec-fetch-site"],
)
def test_another_sites_page_can_neither_join_nor_act_with_the_cookie(
    client: TestClient, headers: dict[str, str]
) -> None:
    session = _session(client)
    refused = _cookie_join(client, session, **headers)
    assert refused.status_code == 403, refused.text
    assert not refused.headers.get_list("set-cookie")
    assert _raters(client, session["id"]) == []  # refused before anything was made

    assert _cookie_join(client, session).status_code == 201
    named = {CALLER: f"rater:{session['id']}"}
    undo = f"/api/sessions/{session['id']}/undo"
    cross = client.post(undo, headers={**named, **headers})
    assert cross.status_code == 403, cross.text
    assert "cookie-authenticated POST" in cross.json()["detail"]
    same = client.post(
        undo, headers={**named, "Origin": "http://testserver", "Sec-Fetch-Site": "same-origin"}
    )
    assert same.status_code not in (401, 403), same.text  # past authentication: nothing to undo
    # reading is not a state change: a GET with the cookie passes the same headers
    assert client.get("/api/me", headers={**named, **headers}).status_code == 200


def test_a_cookie_answers_only_for_whom_its_name_says(client: TestClient) -> None:
    first, second = _session(client), _session(client)
    r = _cookie_join(client, first)
    token = _set_cookie(r)[f"handover_rater_{first['id']}"].value
    client.cookies.set(f"handover_rater_{second['id']}", token, path="/api")
    client.cookies.set("handover_admin", token, path="/api")
    for caller in (f"rater:{second['id']}", "admin"):
        wrong = client.get("/api/me", headers={CALLER: caller})
        assert wrong.status_code == 401 and "another caller's token" in wrong.json()["detail"]
    missing = client.get("/api/me", headers={CALLER: "rater:12345"})
    assert missing.status_code == 401 and "no cookie" in missing.json()["detail"]
    for bad in ("root", "rater:0", "rater:x", "rater:9223372036854775808"):
        r = client.get("/api/me", headers={CALLER: bad})
        assert r.status_code == 401 and CALLER in r.json()["detail"], bad
    # a bearer token wins over any cookie the request names
    both = client.get("/api/me", headers={**ADMIN, CALLER: f"rater:{first['id']}"})
    assert both.status_code == 403  # the admin has no /api/me


def test_login_and_logout(client: TestClient) -> None:
    session = _session(client)
    unknown = client.post("/api/login", json={"token": "not-a-token"})
    assert unknown.status_code == 401 and not unknown.headers.get_list("set-cookie")
    assert (
        client.get(f"/api/sessions/{session['id']}/trials", headers={CALLER: "admin"}).status_code
        == 401
    )

    admin = client.post("/api/login", json={"token": ADMIN_TOKEN})
    assert admin.status_code == 200 and admin.json() == {"caller": "admin", "rater": None}
    morsel = _set_cookie(admin)["handover_admin"]
    assert morsel["httponly"] and int(morsel["max-age"]) == 12 * 3600
    trials = client.get(f"/api/sessions/{session['id']}/trials", headers={CALLER: "admin"})
    assert trials.status_code == 200 and len(trials.json()) == SMALL["n_initial_trials"]

    token = client.post(
        f"/api/sessions/{session['id']}/raters", json={"name": "moved"}, headers=ADMIN
    ).json()["token"]
    rater = client.post("/api/login", json={"token": token})
    assert rater.json()["caller"] == "rater" and rater.json()["rater"]["name"] == "moved"
    assert f"handover_rater_{session['id']}" in _set_cookie(rater)

    cross = client.post(
        "/api/logout", json={"caller": "admin"}, headers={"Origin": "http://x.example"}
    )
    assert cross.status_code == 403
    out = client.post("/api/logout", json={"caller": "admin"})
    assert out.status_code == 204
    cleared = _set_cookie(out)["handover_admin"]
    assert cleared.value == "" and int(cleared["max-age"]) == 0
    after = client.get(f"/api/sessions/{session['id']}/trials", headers={CALLER: "admin"})
    assert after.status_code == 401 and "no cookie for the admin" in after.json()["detail"]
    # the rater's cookie is another cookie: still there
    assert client.get("/api/me", headers={CALLER: f"rater:{session['id']}"}).status_code == 200
    for bad in ("root", "rater:9223372036854775808"):
        refused = client.post("/api/logout", json={"caller": bad})
        assert refused.status_code == 422 and "caller" in refused.text, bad


def _app(tmp_path: Path, **settings: Any) -> Any:
    config = Settings(
        database_url=f"sqlite:///{tmp_path / 'h.db'}",
        data_dir=tmp_path / "d",
        admin_token=ADMIN_TOKEN,
        **settings,
    )
    return create_app(config, run_orchestrator=False)


@pytest.mark.parametrize("how", ["https request", "https PUBLIC_URL"])
def test_over_https_the_cookies_are_secure_host_prefixed_and_on_the_whole_origin(
    tmp_path: Path, how: str
) -> None:
    if how == "https request":
        app, base = _app(tmp_path), "https://testserver"
    else:  # a TLS proxy in front: the server itself sees plain http
        app, base = _app(tmp_path, public_url="https://lab.example.org"), "http://testserver"
    with TestClient(app, base_url=base) as c:
        session = _session(c)
        r = _cookie_join(c, session)
        assert r.status_code == 201, r.text
        jar = _set_cookie(r)
        assert f"handover_rater_{session['id']}" not in jar
        morsel = jar[f"__Host-handover_rater_{session['id']}"]
        assert morsel["secure"] and morsel["path"] == "/" and not morsel["domain"]
        if how == "https request":  # the client keeps Secure cookies over https only
            me = c.get("/api/me", headers={CALLER: f"rater:{session['id']}"})
            assert me.status_code == 200, me.text
        # a plain-named cookie (as a sibling subdomain could set) is not read over https
        c.cookies.clear()
        c.cookies.set(f"handover_rater_{session['id']}", "planted", path="/api")
        planted = c.get("/api/me", headers={CALLER: f"rater:{session['id']}"})
        assert planted.status_code == 401 and "no cookie" in planted.json()["detail"]


def test_same_origin_is_judged_without_case_or_default_ports_and_by_public_url(
    tmp_path: Path,
) -> None:
    with TestClient(_app(tmp_path, public_url="https://lab.example.org:8443")) as c:
        session = _session(c)
        allowed = [
            {},  # no browser headers at all: not a cross-site page
            {"Host": "Lab.Example.ORG", "Origin": "http://lab.example.org:80"},
            {"Host": "127.0.0.1:8000", "Origin": "https://lab.example.org:8443"},  # the proxy's
            {"Sec-Fetch-Site": "same-origin", "Origin": "https://unrelated.example"},
        ]
        for k, headers in enumerate(allowed):
            r = _cookie_join(c, session, **headers)
            assert r.status_code == 201, (k, r.text)
        refused = [
            {"Origin": "https://lab.example.org"},  # the public URL's host on another port
            {"Host": "lab.example.org", "Origin": "https://lab.example.org.evil.example"},
            {"Sec-Fetch-Site": "same-site", "Origin": "http://testserver"},
        ]
        for k, headers in enumerate(refused):
            r = _cookie_join(c, session, **headers)
            assert r.status_code == 403, (k, r.text)
        assert len(_raters(c, session["id"])) == len(allowed)


def test_the_station_asking_who_it_is_renews_the_raters_cookie(client: TestClient) -> None:
    session = _session(client)
    token = _set_cookie(_cookie_join(client, session))[f"handover_rater_{session['id']}"].value
    r = client.get("/api/me", headers={CALLER: f"rater:{session['id']}"})
    renewed = _set_cookie(r)[f"handover_rater_{session['id']}"]
    assert renewed.value == token and int(renewed["max-age"]) == 90 * 24 * 3600
    bearer = client.get("/api/me", headers={"Authorization": f"Bearer {token}"})
    assert bearer.status_code == 200 and not bearer.headers.get_list("set-cookie")
