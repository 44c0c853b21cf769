"""Browser tests: Playwright driving Debian's headless Chromium against a real
`handover serve` on loopback with a fresh database (bench.live_server.LiveServer).

They skip, saying why, where Chromium or the Playwright package is missing (`.ci/run`
installs Chromium; Playwright comes with the test extra). Screenshots of every page go to
tests/browser/artifacts/ (not committed).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from bench.live_server import ADMIN, ADMIN_TOKEN, LiveServer

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
SMALL = {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5}
# As root, without a sandbox; no background traffic to hosts this machine cannot reach.
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
]


class Live:
    """The live server and a few API helpers for setting up what the pages then show."""

    def __init__(self, server: LiveServer) -> None:
        self.server = server
        self.url = server.url
        self.http = httpx.Client(base_url=server.url, timeout=30)

    def create_session(self, name: str, **config: Any) -> dict[str, Any]:
        r = self.http.post(
            "/api/sessions", json={"name": name, "config": {**SMALL, **config}}, headers=ADMIN
        )
        assert r.status_code == 201, r.text
        return dict(r.json())

    def get(self, path: str) -> Any:
        r = self.http.get(path, headers=ADMIN)
        assert r.status_code == 200, r.text
        return r.json()

    def join_link(self, session: dict[str, Any]) -> str:
        return f"{self.url}/ui/join.html?session={session['id']}&code={session['join_code']}"

    def pause(self, session: dict[str, Any]) -> None:
        self.http.post(
            f"/api/sessions/{session['id']}/state", json={"state": "paused"}, headers=ADMIN
        )


def wait_until(condition: Callable[[], Any], timeout_s: float = 60.0, what: str = "") -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"not in {timeout_s} s: {what}")


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    if not CHROMIUM.is_file():
        pytest.skip(
            "Debian's Chromium is not installed (/usr/bin/chromium): "
            "apt-get install chromium chromium-driver, as .ci/run does"
        )
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="the Python package playwright (test extra) is missing"
    )
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_FLAGS
        )
        yield chromium
        chromium.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, browser: Any) -> Iterator[Live]:
    # Holds of 60 s: a rater who leaves the page frees its item within the tests' waits.
    server = LiveServer(tmp_path_factory.mktemp("browser-server"), settings={"HOLD_SECONDS": "60"})
    server.start()
    try:
        yield Live(server)
    finally:
        server.stop()


@pytest.fixture
def new_page(browser: Any) -> Iterator[Callable[..., Any]]:
    """Pages in a fresh browser context (own localStorage); errors on the page fail the test."""
    contexts: list[Any] = []
    errors: list[str] = []

    def make(width: int = 1280, height: int = 800, admin_at: str | None = None) -> Any:
        """`admin_at`: the server's URL, to log in there as the admin first (the cookie that
        the home page's log-in sets, and the flag it keeps)."""
        context = browser.new_context(
            viewport={"width": width, "height": height}, accept_downloads=True
        )
        if admin_at is not None:
            login = context.request.post(f"{admin_at}/api/login", data={"token": ADMIN_TOKEN})
            assert login.status == 200, login.text()
            context.add_init_script("localStorage.setItem('handover.admin', 'cookie');")
        contexts.append(context)
        page = context.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.set_default_timeout(120_000)  # software WebGL on a loaded machine: slow pages
        return page

    yield make
    for context in contexts:
        context.close()
    assert not errors, f"errors on the page: {errors}"


def shot(page: Any, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    # software WebGL on a loaded machine can take many seconds to give the next frame
    page.screenshot(path=str(path), full_page=True, timeout=120_000)
    return path


def client_clock(page: Any) -> float | None:
    """The time viser's own client shows in the replay on screen (None while loading): its
    playback slider's value, hidden from the rater (the page is the one clock)."""
    return page.evaluate("""() => {
        const frame = document.querySelector('.replay iframe');
        const doc = frame && frame.contentDocument;
        const slider = doc && doc.querySelector('[role=slider][aria-valuenow]');
        return slider ? parseFloat(slider.getAttribute('aria-valuenow')) : null; }""")


def page_clock(page: Any) -> float | None:
    """The station's own clock (s), None while the replay loads."""
    value = page.get_attribute("#replay-state", "data-time")
    loaded = page.get_attribute("#replay-state", "data-loaded") == "1"
    return float(value) if loaded and value else None
