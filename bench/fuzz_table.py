"""The fuzz bench's table (bench/fuzz.py): the figures of a run as `handover bench fuzz`
prints them (the plan, the requests sent per phase and token, the responses, the
failures with examples, the server's log and keep-alive, the result).
"""

from __future__ import annotations

from typing import Any

from bench.fuzz_run import PHASES, TOKENS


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
