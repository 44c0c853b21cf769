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
"""

from __future__ import annotations

import math
import re
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import schemathesis
from schemathesis import checks
from schemathesis.engine import events, from_schema
from schemathesis.engine.recorder import ScenarioRecorder

from bench.live_server import ADMIN, LiveServer

CHECKS = [
    checks.not_a_server_error,
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_headers_conformance,
    checks.response_schema_conformance,
]
CHECK_NAMES = [check.__name__ for check in CHECKS]
# The operations a rater's token reaches (the admin's answers 403 on them).
RATER_ROUTES = (
    r"^/api/(me|trials/\{trial_id\}/(scores|skips)|sessions/\{session_id\}/"
    r"(next|preferences|undo))$"
)
SEED_CONFIG = {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5, "watch_gate": False}
SERVER_SETTINGS = {"MAX_BODY_BYTES": "4096", "MAX_OPEN_SESSIONS": "5", "MAX_QUEUED_TRIALS": "100"}
PHASES = ("coverage", "fuzzing", "stateful")
TOKENS = ("admin", "rater")
FUZZ_SHARE = 0.9  # of the requests left after coverage; the rest go to stateful scenarios
STEPS_PER_SCENARIO = 5  # requests in a stateful scenario, about (measured)
MAX_TOP_UPS = 6  # extra fuzzing rounds at most
EXAMPLES_KEPT = 20  # failing requests kept with their reproduction (curl)


@dataclass
class Tally:
    """What the runs sent and got, added up over phases and tokens."""

    sent: Counter[tuple[str, str]] = field(default_factory=Counter)  # (phase, token)
    by_class: Counter[str] = field(default_factory=Counter)  # "2xx" .. "5xx", "none"
    by_status: Counter[int] = field(default_factory=Counter)
    closed: Counter[str] = field(default_factory=Counter)  # `Connection: close`, by class
    failed_checks: Counter[str] = field(default_factory=Counter)
    operations: Counter[tuple[str, str, str, str]] = field(default_factory=Counter)
    examples: list[dict[str, Any]] = field(default_factory=list)
    errors: Counter[str] = field(default_factory=Counter)  # schemathesis's own errors
    stop_reasons: Counter[str] = field(default_factory=Counter)
    skipped: Counter[str] = field(default_factory=Counter)  # phase/token: why
    seconds: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PHASES, 0.0))
    seen: set[str] = field(default_factory=set)  # case ids already counted
    seen_failures: set[tuple[str, str]] = field(default_factory=set)  # (case id, check)

    def total(self, token: str | None = None) -> int:
        return sum(n for (_, t), n in self.sent.items() if token in (None, t))

    def add(self, phase: str, token: str, recorder: ScenarioRecorder) -> int:
        """Count a scenario's requests and failed checks; the number of new requests."""
        new = 0
        for case_id, interaction in recorder.interactions.items():
            if case_id in self.seen:
                continue
            self.seen.add(case_id)
            new += 1
            response = interaction.response
            if response is None:
                self.by_class["none"] += 1
                continue
            status_class = f"{response.status_code // 100}xx"
            self.by_class[status_class] += 1
            self.by_status[response.status_code] += 1
            if "close" in ",".join(response.headers.get("connection", [])).lower():
                self.closed[status_class] += 1
        self.sent[(phase, token)] += new
        for case_id, nodes in recorder.checks.items():
            for node in nodes:
                if node.status.value != "failure":
                    continue
                self._failure(phase, token, recorder, case_id, node.name, node.failure_info)
        return new

    def _failure(
        self,
        phase: str,
        token: str,
        recorder: ScenarioRecorder,
        case_id: str,
        check: str,
        info: Any,
    ) -> None:
        key = (case_id, check)
        if key in self.seen_failures:
            return
        self.seen_failures.add(key)
        self.failed_checks[check] += 1
        node = recorder.cases.get(case_id)
        interaction = recorder.interactions.get(case_id)
        method = node.value.method if node is not None else "?"
        path = node.value.path if node is not None else recorder.label
        status = (
            str(interaction.response.status_code)
            if interaction is not None and interaction.response is not None
            else "none"
        )
        self.operations[(str(method).upper(), path, status, check)] += 1
        if len(self.examples) < EXAMPLES_KEPT and info is not None:
            self.examples.append(
                {
                    "phase": phase,
                    "token": token,
                    "check": check,
                    "method": str(method).upper(),
                    "path": path,
                    "status": status,
                    "title": info.failure.title,
                    "message": info.failure.message[:2000],
                    "curl": info.code_sample,
                }
            )


def operations_in(openapi: dict[str, Any]) -> tuple[int, int]:
    """The schema's operations: all of them, and those a rater reaches."""
    methods = {"get", "put", "post", "delete", "patch", "head", "options", "trace"}
    ops = [(p, m) for p, item in openapi["paths"].items() for m in item if m in methods]
    return len(ops), sum(1 for p, _ in ops if re.match(RATER_ROUTES, p))


def _events(
    url: str, headers: dict[str, str], phase: str, examples: int, seed: int, rater: bool
) -> Iterator[events.EngineEvent]:
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    schema.config.update(headers=headers)
    schema.config.seed = seed
    schema.config.generation.update(max_examples=examples, database="none")
    schema.config.phases.update(phases=[phase])
    schema.config.checks.update(included_check_names=CHECK_NAMES)
    chosen = schema.include(path_regex=RATER_ROUTES) if rater else schema
    yield from from_schema(chosen).execute()


def run_phase(
    tally: Tally,
    url: str,
    headers: dict[str, str],
    token: str,
    phase: str,
    examples: int,
    seed: int,
) -> int:
    """One schemathesis run of one phase with one token; the requests it sent."""
    started = time.monotonic()
    sent = 0
    for event in _events(url, headers, phase, examples, seed, rater=token == "rater"):
        if isinstance(event, events.ScenarioFinished):
            sent += tally.add(phase, token, event.recorder)
        elif isinstance(event, events.NonFatalError):
            tally.errors[f"{phase}/{token}: {event.label}: {event.info.title}"] += 1
        elif isinstance(event, events.FatalError):
            tally.errors[f"{phase}/{token}: fatal: {event.exception!r}"[:300]] += 1
        elif isinstance(event, events.PhaseFinished) and event.phase.name.value == phase:
            reason = event.phase.skip_reason
            if event.status.value == "skip" and reason is not None:
                tally.skipped[f"{phase}/{token}: {reason.value}"] += 1
        elif isinstance(event, events.EngineFinished):
            tally.stop_reasons[str(event.stop_reason.value)] += 1
    tally.seconds[phase] += time.monotonic() - started
    return sent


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


def format_table(figures: dict[str, Any]) -> str:
    sent, by_token = figures["sent"], figures["sent_by_token"]
    plan = figures["plan"]
    seconds = figures["seconds"]
    scenarios = plan.get("stateful_scenarios", {})
    top_ups = plan.get("fuzzing_top_up_examples_per_operation", [])
    lines = [
        f"schemathesis {figures['schemathesis_version']} against `handover serve` on loopback "
        f"(uvicorn + SQLite, {_plural(figures['trial_processes'], 'trial process')}), "
        f"seed {figures['seed']}",
        f"target {figures['target_cases']} requests; checks: {', '.join(figures['checks'])}",
        f"plan: coverage as the schema dictates; fuzzing "
        f"{plan.get('fuzzing_examples_per_operation', 0)} examples per operation (admin "
        f"{figures['operations']['admin']} operations, rater {figures['operations']['rater']})"
        + (
            f", then {_plural(len(top_ups), 'top-up round')} of {', '.join(map(str, top_ups))}"
            if top_ups
            else ""
        )
        + "; stateful "
        + ", ".join(f"{scenarios.get(t, 0)} scenarios ({t})" for t in TOKENS),
        "",
        f"{'requests sent':<14}{'admin':>8}{'rater':>8}{'total':>8}{'seconds':>9}",
    ]
    for p in PHASES:
        row = sent[p]
        lines.append(
            f"{p:<14}{row['admin']:>8}{row['rater']:>8}{row['admin'] + row['rater']:>8}"
            f"{seconds[p]:>9.0f}"
        )
    lines.append(
        f"{'total':<14}{by_token['admin']:>8}{by_token['rater']:>8}{figures['cases']:>8}"
        f"{seconds['schemathesis']:>9.0f}"
    )
    classes = figures["responses_by_class"]
    statuses = ", ".join(f"{k} {v}" for k, v in figures["responses_by_status"].items())
    lines += [
        "",
        "responses: "
        + ", ".join(f"{k} {v}" for k, v in classes.items() if k != "none")
        + f", no response {classes['none']}",
        f"  by status: {statuses}",
        f"5xx: {figures['server_errors_5xx']} (not_a_server_error failures "
        f"{figures['not_a_server_error_failures']})",
        f"schema violations: {figures['violations']} ("
        + ", ".join(f"{k} {v}" for k, v in figures["violations_by_check"].items())
        + ")",
    ]
    failing = figures["failing_operations"]
    if failing:
        lines.append("operations with failures (method, path, status, check: cases):")
        lines += [
            f"  {f['method']} {f['path']} {f['status']} {f['check']}: {f['cases']}" for f in failing
        ]
    else:
        lines.append("operations with failures: none")
    for example in figures["failure_examples"][:5]:
        message = example["message"].splitlines()[0] if example["message"] else ""
        lines += [
            f"  e.g. [{example['phase']}/{example['token']}] {example['check']}: "
            f"{example['title']}: {message}",
            f"    {example['curl']}",
        ]
    if figures["schemathesis_errors"]:
        lines.append("schemathesis errors (not counted as failures):")
        lines += [f"  {k} x{n}" for k, n in sorted(figures["schemathesis_errors"].items())]
    if figures["skipped_phases"]:
        # not_applicable: the operations have no links between them to chain.
        lines.append("skipped: " + ", ".join(sorted(figures["skipped_phases"])))
    log = figures["server_log"]
    closed = figures["connection_close_by_class"]
    runs = sum(figures["stop_reasons"].values())
    lines += [
        f"server: {'up' if figures['server_up_at_end'] else 'DOWN'} at the end "
        f"(GET /api/health {figures['health_status_at_end']}); its log: "
        f"{log['tracebacks']} tracebacks, {log['error_lines']} ERROR lines, "
        f"{log['access_log_requests']} requests logged (seeding included), "
        f"{log['invalid_http_requests']} it could not parse (schemathesis probes with one "
        f"per run: {runs} runs)",
        f"keep-alive (uvicorn's access log, a connection per client port): "
        f"{log['connections']} connections for {log['access_log_requests']} requests; "
        + _closing_statuses(log)
        + "; 'Connection: close' on "
        + (
            ", ".join(f"{v} {k} responses" for k, v in sorted(closed.items()))
            if closed
            else "no response"
        ),
        f"wall time: {seconds['wall']:.0f} s (seeding {seconds['seeding']:.0f} s, "
        f"schemathesis {seconds['schemathesis']:.0f} s); stop reasons: "
        + ", ".join(f"{k} x{n}" for k, n in figures["stop_reasons"].items()),
        "result: " + ("clean" if figures["clean"] else "FAILURES FOUND"),
    ]
    for text in log["traceback_texts"]:
        lines += ["server traceback:", text]
    return "\n".join(lines)


def _closing_statuses(log: dict[str, Any]) -> str:
    """The statuses after which the connection (nearly) always carried nothing more."""
    last, seen = log["last_on_connection_by_status"], log["responses_by_status_logged"]
    closing = [
        f"{status} ({last[status]} of {n})"
        for status, n in seen.items()
        if n >= 3 and last[status] >= 0.9 * n
    ]
    if closing:
        return "the last request on its connection nearly always after " + ", ".join(closing)
    return "no status ends its connection (at most 90 % of its responses were the last)"


def _plural(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}{'es' if noun.endswith('s') else 's'}"
