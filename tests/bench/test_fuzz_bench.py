"""`handover bench fuzz`: a short run against a real server adds up, finds nothing, and
leaves the server answering."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.fuzz import PHASES, TOKENS
from bench.fuzz_log import _connections


@pytest.mark.slow
def test_a_short_run_counts_every_request_once_and_finds_nothing(tmp_path: Path) -> None:
    out = tmp_path / "fuzz.json"
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "bench", "fuzz", "--cases", "300", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    figures = json.loads(out.read_text())
    sent = figures["sent"]
    assert figures["cases"] >= 300
    assert figures["cases"] == sum(sent[p][t] for p in PHASES for t in TOKENS)
    assert figures["cases"] == sum(figures["responses_by_class"].values())
    assert all(sent[p]["admin"] > 0 for p in PHASES)
    assert sent["coverage"]["rater"] > 0 and sent["fuzzing"]["rater"] > 0
    assert isinstance(figures["server_errors_5xx"], int) and figures["server_errors_5xx"] == 0
    assert isinstance(figures["violations"], int) and figures["violations"] == 0
    assert figures["failing_operations"] == []
    assert figures["server_up_at_end"] and figures["health_status_at_end"] == 200
    # The server saw at least what schemathesis counted (and the seeding besides).
    assert figures["server_log"]["access_log_requests"] > figures["cases"]
    assert figures["clean"]
    assert "\n5xx: 0 " in proc.stdout and "\nschema violations: 0 " in proc.stdout
    assert proc.stdout.rstrip().endswith("result: clean")


def test_connections_are_told_apart_by_client_port() -> None:
    lines = [
        'INFO:     127.0.0.1:5000 - "GET /api/me HTTP/1.1" 401 Unauthorized',
        'INFO:     127.0.0.1:5000 - "GET /api/me HTTP/1.1" 200 OK',
        'INFO:     127.0.0.1:5001 - "POST /api/sessions HTTP/1.1" 413 Content Too Large',
        "WARNING:  Invalid HTTP request received.",
    ]
    seen = _connections(lines)
    assert seen["connections"] == 2 and seen["access_log_requests"] == 3
    assert seen["last_on_connection_by_status"] == {"200": 1, "401": 0, "413": 1}
