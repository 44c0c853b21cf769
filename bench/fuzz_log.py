"""The fuzz bench's reading of the server's log (bench/fuzz.py): tracebacks, ERROR lines
and requests uvicorn could not parse, and keep-alive from uvicorn's access log (which
status ends a connection).
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import Any


def _server_log(path: Path) -> dict[str, Any]:
    """What the server's log says about errors: tracebacks (the first few kept), ERROR
    lines, requests uvicorn could not parse, and the requests it logged."""
    text = path.read_text(errors="replace") if path.exists() else ""
    lines = text.splitlines()
    tracebacks: list[str] = []
    for k, line in enumerate(lines):
        if line.startswith("Traceback"):
            end = k + 1
            while end < len(lines) and (lines[end].startswith((" ", "\t")) or not lines[end]):
                end += 1
            block = lines[max(0, k - 2) : end + 1]
            if len(tracebacks) < 5:
                tracebacks.append("\n".join(block)[-4000:])
    return {
        "tracebacks": sum(line.startswith("Traceback") for line in lines),
        "error_lines": sum(line.startswith("ERROR") for line in lines),
        "invalid_http_requests": sum("Invalid HTTP request" in line for line in lines),
        "traceback_texts": tracebacks,
        **_connections(lines),
    }


ACCESS = re.compile(r':(\d+) - "\S+ \S+ HTTP/1\.[01]" (\d{3})')


def _connections(lines: list[str]) -> dict[str, Any]:
    """Keep-alive from uvicorn's access log: a connection is a client port (a port the OS
    reuses later merges two, rarely). Per status: how often the connection carried another
    request after it, and how often it was the connection's last."""
    last: dict[str, str] = {}
    followed: Counter[str] = Counter()
    seen: Counter[str] = Counter()
    for line in lines:
        match = ACCESS.search(line)
        if match is None:
            continue
        port, status = match.groups()
        if port in last:
            followed[last[port]] += 1
        last[port] = status
        seen[status] += 1
    requests = sum(seen.values())
    return {
        "access_log_requests": requests,
        "connections": len(last),
        "last_on_connection_by_status": {k: seen[k] - followed[k] for k in sorted(seen)},
        "responses_by_status_logged": dict(sorted(seen.items())),
    }
