"""The join code never reaches the server's log: uvicorn's access log writes every request
line, and a rater's join link (`/ui/join.html?session=3&code=...`) carries the code in its
query. `JoinCodeRedaction` replaces the code's value with `<redacted>` in each access log
record before any handler formats it."""

from __future__ import annotations

import logging
import re

ACCESS_LOGGER = "uvicorn.access"
_CODE = re.compile(r"((?:^|[?&])(?:join_)?code=)[^&#\s]*")


def redact(path: str) -> str:
    """`path` with the value of every `code=` / `join_code=` query parameter hidden."""
    return _CODE.sub(r"\1<redacted>", path)


class JoinCodeRedaction(logging.Filter):
    """Redacts the request path of uvicorn's access records (args: client, method, path,
    HTTP version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple) and len(args) >= 3 and isinstance(args[2], str):
            record.args = (*args[:2], redact(args[2]), *args[3:])
        return True


def install() -> None:
    """Add the filter to uvicorn's access logger, once per process."""
    logger = logging.getLogger(ACCESS_LOGGER)
    if not any(isinstance(f, JoinCodeRedaction) for f in logger.filters):
        logger.addFilter(JoinCodeRedaction())
