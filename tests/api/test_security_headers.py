"""Every response carries the security headers; only viser's client may run any inline script
(Swagger UI's pages run their own, allowed by hash)."""

from __future__ import annotations

import pytest

from tests.api.conftest import Server


@pytest.mark.parametrize(
    "path",
    ["/api/health", "/api/sessions/1/next", "/ui/", "/nowhere", "/viewer/", "/docs", "/redoc"],
)
def test_every_response_says_what_the_browser_may_do(server: Server, path: str) -> None:
    r = server.client.get(path)
    assert r.headers["x-content-type-options"] == "nosniff"
    assert r.headers["x-frame-options"] == "SAMEORIGIN"
    assert r.headers["referrer-policy"] == "no-referrer"
    policy = dict(
        part.strip().split(" ", 1) for part in r.headers["content-security-policy"].split(";")
    )
    assert policy["frame-ancestors"] == "'self'" and policy["object-src"] == "'none'"
    inline_script = "'unsafe-inline'" in policy["script-src"]
    assert inline_script == (path == "/viewer/"), policy["script-src"]
