"""Run a coroutine to completion from a synchronous test, on a thread of its own.

Playwright's sync API keeps an event loop running in the main thread of an xdist worker
for as long as a browser test module's fixtures live, and the worker runs tests of other
modules in between; `asyncio.run` in that thread then refuses ("cannot be called from a
running event loop"). A fresh thread has no running loop, whatever ran before.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


def run(coro: Coroutine[Any, Any, T]) -> T:
    """`asyncio.run(coro)` on a new thread; its result, or its exception raised here."""
    out: dict[str, Any] = {}

    def target() -> None:
        try:
            out["value"] = asyncio.run(coro)
        except BaseException as exc:  # handed to the caller's thread as it is
            out["error"] = exc

    thread = threading.Thread(target=target, name="test-asyncio")
    thread.start()
    thread.join()
    if "error" in out:
        raise out["error"]
    return out["value"]  # type: ignore[no-any-return]
