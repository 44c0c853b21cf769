"""`handover bench fuzz`: schemathesis against a real `handover serve` on loopback.

The server runs as users run it (uvicorn, SQLite, one trial process) in a temporary folder;
a small session is seeded over HTTP (the admin creates it, a rater joins, two trials are
simulated), then schemathesis loads /openapi.json and runs its coverage, fuzzing and
stateful phases with `CHECKS`, once with the admin's token on every operation and once
with the rater's on the operations a rater reaches (`RATER_ROUTES`). tests/api/test_fuzz.py
runs a bounded share of the same in-process on every CI run.

`cases` is the number of requests to reach. The coverage phase sends what the schema
dictates (about 1,360 requests for both tokens); of the rest, 90 % go to fuzzing (that many
examples per operation) and 10 % to stateful scenarios (about `STEPS_PER_SCENARIO` requests
each; a stateful request costs schemathesis about four times a fuzzed one). Hypothesis
sends fewer than the examples asked on operations with few distinct inputs, and the rater's
operations have no links for stateful scenarios, so fuzzing rounds with a new seed follow
until the requests actually sent reach `cases`. Every request is counted once, with the
response it got.

The server's limits are set so the admin's fuzzed sessions keep the simulation small
(`SERVER_SETTINGS`: at most 5 open sessions and 100 queued trials; bodies up to 4 KiB as in
the test); everything else is the default configuration.

The parts, one job each: bench/fuzz_run.py runs one schemathesis phase with one token and
counts what it sent and got (CHECKS, RATER_ROUTES, PHASES, TOKENS, Tally, run_phase);
bench/fuzz_log.py reads the server's log (errors, keep-alive); bench/fuzz_table.py prints
the table. This module keeps the server, its seeding, the plan and the figures
(:func:`run_benchmark`); the public names of those modules that callers read as
`bench.fuzz.X` are re-exported here (`__all__`).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import schemathesis

from bench.fuzz_log import ACCESS, _server_log
from bench.fuzz_run import (
    CHECK_NAMES,
    CHECKS,
    EXAMPLES_KEPT,
    PHASES,
    RATER_ROUTES,
    TOKENS,
    Tally,
    operations_in,
    run_phase,
)
from bench.fuzz_table import format_table
from bench.live_server import ADMIN, LiveServer

__all__ = [
    "ACCESS",
    "CHECKS",
    "CHECK_NAMES",
    "EXAMPLES_KEPT",
    "FUZZ_SHARE",
    "MAX_TOP_UPS",
    "PHASES",
    "RATER_ROUTES",
    "SEED_CONFIG",
    "SERVER_SETTINGS",
    "STEPS_PER_SCENARIO",
    "TOKENS",
    "Tally",
    "format_table",
    "operations_in",
    "run_benchmark",
    "run_phase",
]

SEED_CONFIG = {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5, "watch_gate": False}
SERVER_SETTINGS = {"MAX_BODY_BYTES": "4096", "MAX_OPEN_SESSIONS": "5", "MAX_QUEUED_TRIALS": "100"}
FUZZ_SHARE = 0.9  # of the requests left after coverage; the rest go to stateful scenarios
STEPS_PER_SCENARIO = 5  # requests in a stateful scenario, about (measured)
MAX_TOP_UPS = 6  # extra fuzzing rounds at most


def _seed_server(url: str, timeout_s: float = 300) -> dict[str, str]:
    """A session with two trials done and one rater; the rater's headers."""
    with httpx.Client(base_url=url, timeout=30) as client:
        r = client.post(
            "/api/sessions", headers=ADMIN, json={"name": "fuzz", "config": SEED_CONFIG}
        )
        r.raise_for_status()
        session = r.json()
        j = client.post(
            f"/api/sessions/{session['id']}/raters",
            json={"name": "fuzz-rater", "join_code": session["join_code"]},
        )
        j.raise_for_status()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            data = client.get(f"/api/sessions/{session['id']}/export", headers=ADMIN).json()
            if sum(t["state"] == "done" for t in data["trials"]) >= 2:
                return {"Authorization": f"Bearer {j.json()['token']}"}
            time.sleep(0.3)
    raise RuntimeError(f"fewer than 2 trials finished in {timeout_s} s")


def run_benchmark(cases: int = 20_000, seed: int = 0, workers: int = 1) -> dict[str, Any]:
    """Seed a real server, fuzz it until `cases` requests were sent, and say what it got."""
    if cases < 1:
        raise ValueError(f"cases must be at least 1, got {cases}")
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="handover-fuzz-") as root:
        server = LiveServer(Path(root), workers=workers, settings=SERVER_SETTINGS)
        server.start()
        try:
            rater = _seed_server(server.url)
            seeded_s = time.monotonic() - started
            headers = {"admin": ADMIN, "rater": rater}
            openapi = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
            n_admin, n_rater = operations_in(openapi)
            ops = {"admin": n_admin, "rater": n_rater}
            tally = Tally()
            plan: dict[str, Any] = {}

            def phase(name: str, examples: dict[str, int], round_seed: int) -> int:
                return sum(
                    run_phase(tally, server.url, headers[t], t, name, examples[t], round_seed)
                    for t in TOKENS
                    if examples[t] > 0
                )

            phase("coverage", {t: 1 for t in TOKENS}, seed)
            # Every phase runs, however small `cases`: at least one example per operation
            # and one stateful scenario per token.
            rest = max(cases - tally.total(), 0)
            per_op = max(1, math.ceil(FUZZ_SHARE * rest / (n_admin + n_rater)))
            plan["fuzzing_examples_per_operation"] = per_op
            phase("fuzzing", {t: per_op for t in TOKENS}, seed)
            stateful_requests = (1 - FUZZ_SHARE) * rest
            scenarios = {
                t: max(
                    1,
                    math.ceil(
                        stateful_requests * ops[t] / (n_admin + n_rater) / STEPS_PER_SCENARIO
                    ),
                )
                for t in TOKENS
            }
            plan["stateful_scenarios"] = scenarios
            phase("stateful", scenarios, seed)
            top_ups: list[int] = []
            while tally.total() < cases and len(top_ups) < MAX_TOP_UPS:
                deficit = cases - tally.total()
                examples = max(1, math.ceil(1.25 * deficit / (n_admin + n_rater)))
                top_ups.append(examples)
                if not phase("fuzzing", {t: examples for t in TOKENS}, seed + len(top_ups)):
                    break
            plan["fuzzing_top_up_examples_per_operation"] = top_ups
            fuzzing_s = time.monotonic() - started - seeded_s
            up = server.process is not None and server.process.poll() is None
            try:
                health: int | None = httpx.get(f"{server.url}/api/health", timeout=10).status_code
            except httpx.HTTPError:
                health = None
            # Read before the server stops: stopping it ends its trial processes, which
            # logs a refit's or trial's broken pool.
            log = _server_log(Path(root) / "server.log")
        finally:
            server.stop()
    violations = {name: tally.failed_checks[name] for name in CHECK_NAMES[1:]}
    five_xx = tally.by_class["5xx"]
    figures: dict[str, Any] = {
        "schemathesis_version": schemathesis.__version__,
        "trial_processes": workers,
        "target_cases": cases,
        "cases": tally.total(),
        "seed": seed,
        "checks": CHECK_NAMES,
        "operations": ops,
        "plan": plan,
        "sent": {p: {t: tally.sent[(p, t)] for t in TOKENS} for p in PHASES},
        "sent_by_token": {t: tally.total(t) for t in TOKENS},
        "responses_by_class": {k: tally.by_class[k] for k in ("2xx", "3xx", "4xx", "5xx", "none")},
        "responses_by_status": {str(k): v for k, v in sorted(tally.by_status.items())},
        "server_errors_5xx": five_xx,
        "not_a_server_error_failures": tally.failed_checks[CHECK_NAMES[0]],
        "violations_by_check": violations,
        "violations": sum(violations.values()),
        "failing_operations": [
            {"method": m, "path": p, "status": s, "check": c, "cases": n}
            for (m, p, s, c), n in sorted(tally.operations.items())
        ],
        "failure_examples": tally.examples,
        "schemathesis_errors": dict(tally.errors),
        "stop_reasons": dict(tally.stop_reasons),
        "skipped_phases": dict(tally.skipped),
        "connection_close_by_class": dict(tally.closed),
        "server_up_at_end": up,
        "health_status_at_end": health,
        "server_log": log,
        "seconds": {
            "seeding": seeded_s,
            "schemathesis": fuzzing_s,
            **{p: tally.seconds[p] for p in PHASES},
            "wall": time.monotonic() - started,
        },
    }
    figures["clean"] = (
        five_xx == 0
        and figures["violations"] == 0
        and figures["not_a_server_error_failures"] == 0
        and tally.by_class["none"] == 0
        and up
        and health == 200
    )
    return figures
