"""ServerTiming: the Server-Timing header on every response, and one WARNING line per
request slower than the `slow_request_s` setting."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import pytest
from pydantic import ValidationError

from app.api.timing import ServerTiming, server_timing_ms
from app.main import create_app
from app.settings import Settings
from tests.asyncs import run as run_async


def _app(delay_s: float) -> Any:
    async def app(scope: dict[str, Any], receive: Any, send: Any) -> None:
        await asyncio.sleep(delay_s)
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    return app


def _call(middleware: ServerTiming, path: str) -> list[dict[str, Any]]:
    sent: list[dict[str, Any]] = []

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b""}

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    run_async(middleware({"type": "http", "method": "GET", "path": path}, receive, send))
    return sent


def test_only_requests_above_the_threshold_are_logged_each_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="handover.server.timing")
    _call(ServerTiming(_app(0.0), slow_s=0.2), "/fast")
    _call(ServerTiming(_app(0.05), slow_s=0.2), "/also-fast")
    sent = _call(ServerTiming(_app(0.25), slow_s=0.2), "/slow")
    records = [r.getMessage() for r in caplog.records]
    assert len(records) == 1 and records[0].startswith("slow request: GET /slow took ")
    timing = server_timing_ms({k.decode(): v.decode() for k, v in sent[0]["headers"]})
    assert timing is not None and timing >= 250.0


def test_the_threshold_comes_from_the_settings() -> None:
    app = create_app(Settings(slow_request_s=2.5), migrate=False, run_orchestrator=False)
    (timing,) = [m for m in app.user_middleware if m.cls is ServerTiming]
    assert timing.kwargs == {"slow_s": 2.5}
    assert Settings().slow_request_s == 1.0
    with pytest.raises(ValidationError, match="slow_request_s"):
        Settings(slow_request_s=0)
    with pytest.raises(ValueError, match="slow_s must be positive"):
        ServerTiming(_app(0.0), slow_s=0.0)


def test_the_public_url_is_an_http_url_kept_without_its_trailing_slash() -> None:
    assert Settings().public_url is None
    assert Settings(public_url="https://lab.example.org/rate/").public_url == (
        "https://lab.example.org/rate"
    )
    for bad in ("lab.example.org", "ftp://lab.example.org", "http://", "http://h/?a=1"):
        with pytest.raises(ValidationError, match="public_url"):
            Settings(public_url=bad)
