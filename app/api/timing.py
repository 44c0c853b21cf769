"""ServerTiming: an ASGI middleware that tells how long the server spent on each request.

Every HTTP response gets a W3C `Server-Timing: app;dur=<ms>` header: the milliseconds from
the request reaching the application to its response headers being sent (browsers' network
panels show it, and the load benchmark separates the server's share of a latency from the
load generator's). A request slower than `slow_ms` is logged at WARNING with its method,
path and duration, so stalls under load can be found in the server's log.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

log = logging.getLogger("handover.server.timing")

SLOW_REQUEST_S = 1.0  # the default of Settings.slow_request_s


def server_timing_ms(headers: Any) -> float | None:
    """The `app` duration (ms) of a `Server-Timing` header in a response's headers
    (a mapping with case-insensitive `get`), or None when it carries none."""
    value = headers.get("server-timing")
    if not value:
        return None
    for metric in str(value).split(","):
        name, *params = (part.strip() for part in metric.split(";"))
        if name != "app":
            continue
        for param in params:
            key, _, number = param.partition("=")
            if key.strip() == "dur":
                return float(number)
    return None


class ServerTiming:
    """Adds `Server-Timing: app;dur=...` to every HTTP response; logs slow requests."""

    def __init__(self, app: Any, slow_s: float = SLOW_REQUEST_S) -> None:
        if not slow_s > 0:
            raise ValueError(f"slow_s must be positive, got {slow_s}")
        self.app = app
        self.slow_ms = slow_s * 1e3

    async def __call__(
        self,
        scope: dict[str, Any],
        receive: Callable[[], Awaitable[Any]],
        send: Callable[[Any], Awaitable[None]],
    ) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()

        async def timed_send(message: Any) -> None:
            if message["type"] == "http.response.start":
                duration_ms = (time.perf_counter() - start) * 1e3
                headers = list(message.get("headers") or [])
                headers.append((b"server-timing", f"app;dur={duration_ms:.2f}".encode()))
                message = {**message, "headers": headers}
                if duration_ms > self.slow_ms:
                    log.warning(
                        "slow request: %s %s took %.0f ms",
                        scope.get("method"),
                        scope.get("path"),
                        duration_ms,
                    )
            await send(message)

        await self.app(scope, receive, timed_send)
