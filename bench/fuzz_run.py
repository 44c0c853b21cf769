"""The fuzz bench's schemathesis side (bench/fuzz.py): one run of one phase (coverage,
fuzzing or stateful) with one token against the server's /openapi.json, with `CHECKS` (the
rater's token on `RATER_ROUTES` only), and the :class:`Tally` that counts every request
once with the response it got, and every failed check once with an example to reproduce.
tests/api/test_fuzz.py runs the same CHECKS and RATER_ROUTES in-process.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import schemathesis
from schemathesis import checks
from schemathesis.engine import events, from_schema
from schemathesis.engine.recorder import ScenarioRecorder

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
PHASES = ("coverage", "fuzzing", "stateful")
TOKENS = ("admin", "rater")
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
