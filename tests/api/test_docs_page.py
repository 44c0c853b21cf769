"""The API docs page (`/docs`, Swagger UI) is served whole by this server: its assets come
from frontend/vendor/swagger-ui (swagger-ui-dist 5.31.0), with its license, and its
Content-Security-Policy names no other host and allows no inline script but its own."""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.api.conftest import ADMIN_TOKEN

# A CSP source that names no host: a keyword, a hash, or a scheme of this page's own data.
HOSTLESS_SOURCE = re.compile(r"'(self|none|sha256-[A-Za-z0-9+/]+=*)'|data:|blob:")


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """The app, built but not started: its docs need no database."""
    root: Path = tmp_path_factory.mktemp("docs")
    settings = Settings(
        database_url=f"sqlite:///{root / 'h.db'}", data_dir=root / "data", admin_token=ADMIN_TOKEN
    )
    yield TestClient(create_app(settings, run_orchestrator=False, migrate=False))


class _Assets(HTMLParser):
    """The URLs a page loads: (tag, rel, url) of each script src and link href."""

    def __init__(self) -> None:
        super().__init__()
        self.found: list[tuple[str, str, str]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        url = a.get("src") if tag == "script" else a.get("href") if tag == "link" else None
        if url is not None:
            self.found.append((tag, a.get("rel") or "", url))


def _assets(page: str) -> list[tuple[str, str, str]]:
    parser = _Assets()
    parser.feed(page)
    return parser.found


def _policy(header: str) -> dict[str, list[str]]:
    return {
        name: sources
        for name, *sources in (part.split() for part in header.split(";") if part.strip())
    }


def test_docs_loads_swagger_ui_from_this_server_only(client: TestClient) -> None:
    r = client.get("/docs")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "SwaggerUIBundle(" in r.text
    assets = _assets(r.text)
    assert {(tag, rel) for tag, rel, _ in assets} == {
        ("script", ""),
        ("link", "stylesheet"),
        ("link", "shortcut icon"),
    }
    # every URL on the page is a path on this server: none names a host, not even in text
    assert all(url.startswith("/docs/assets/") for *_, url in assets), assets
    assert not re.findall(r"https?:|//[a-z]", r.text, re.IGNORECASE)
    expected = {"script": "javascript", "stylesheet": "text/css", "shortcut icon": "image/"}
    for tag, rel, url in assets:
        asset = client.get(url)
        assert asset.status_code == 200, url
        assert expected[rel or tag] in asset.headers["content-type"], (url, asset.headers)
        assert len(asset.content) > 500, url


def test_the_docs_policy_names_no_other_host_and_hashes_only_the_pages_own_script(
    client: TestClient,
) -> None:
    # each page with its one inline script; the assets with none
    pages = {"/docs": 1, "/docs/oauth2-redirect": 1, "/docs/assets/swagger-ui-bundle.js": 0}
    for path, n_inline in pages.items():
        r = client.get(path)
        assert r.status_code == 200, path
        policy = _policy(r.headers["content-security-policy"])
        for name, sources in policy.items():
            assert all(HOSTLESS_SOURCE.fullmatch(s) for s in sources), (path, name, sources)
        assert policy["style-src"] == ["'self'"] and policy["img-src"] == ["'self'", "data:"]
        inline = re.findall(r"<script>(.*?)</script>", r.text, re.DOTALL) if n_inline else []
        assert len(inline) == n_inline, path
        hashes = [
            f"'sha256-{base64.b64encode(hashlib.sha256(s.encode()).digest()).decode()}'"
            for s in inline
        ]
        assert policy["script-src"] == ["'self'", *hashes], path


def test_swagger_ui_ships_its_license_and_redoc_is_off(client: TestClient) -> None:
    r = client.get("/docs/LICENSE")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    assert "Apache License" in r.text and "Version 2.0, January 2004" in r.text
    assert "Copyright 2020-2021 SmartBear Software Inc." in r.text  # NOTICE
    assert client.get("/redoc").status_code == 404
    paths = client.get("/openapi.json").json()["paths"]
    assert not [p for p in paths if p.startswith(("/docs", "/redoc"))]
