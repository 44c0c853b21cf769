"""The table `handover bench server` prints from bench/server_load.py's figures."""

from __future__ import annotations

import statistics
from typing import Any


def format_table(figures: dict[str, Any]) -> str:
    cap = figures["capacity"]
    rates = cap.get("runs_submissions_per_s", [cap["submissions_per_s"]])
    runs = (
        f"; the middle of {len(rates)} runs, whose median is "
        f"{statistics.median(rates):.0f}/s, range {min(rates):.0f}-{max(rates):.0f}"
        if len(rates) > 1
        else ""
    )
    lines = [
        "rating server, uvicorn + SQLite on loopback, load generator on the same machine",
        f"capacity  ({cap['clients']} closed-loop raters, {cap['client_library']}, "
        f"{cap['seconds']:.0f} s): "
        f"{cap['submissions_per_s']:.0f} submissions/s (target >= 500), "
        f"p50 {cap['p50_ms']:.1f} ms, p99 {cap['p99_ms']:.1f} ms, errors {cap['errors']}" + runs,
    ]
    if "server_cpu_ms_per_answer" in cap:
        lines.append(
            f"  CPU per answer: server {cap['server_cpu_ms_per_answer']:.2f} ms, "
            f"load generator {cap['client_cpu_ms_per_answer']:.2f} ms"
        )
    if "study_load" not in figures:
        return "\n".join(lines)
    study, turn = figures["study_load"], figures["turnaround"]
    runs_next = study.get("runs_next_p99_ms", [])
    lines.append(
        f"study load ({study['raters']} raters, one answer every "
        f"{study['period_s']:.0f} s, {study['seconds']:.0f} s"
        + (f"; the run of median 'next' p99 of {len(runs_next)}" if len(runs_next) > 1 else "")
        + "):"
    )
    for name in ("next", "answer"):
        p, own = study[name], study.get(f"{name}_server", {"n": 0})
        if p["n"]:
            lines.append(
                f"  {name:<7} n={p['n']:<5} p50 {p['p50_ms']:.1f} ms  "
                f"p95 {p['p95_ms']:.1f} ms  p99 {p['p99_ms']:.1f} ms (target < 25)"
            )
        if own["n"]:
            lines.append(
                f"    in the server (Server-Timing): p50 {own['p50_ms']:.1f} ms  "
                f"p95 {own['p95_ms']:.1f} ms  p99 {own['p99_ms']:.1f} ms"
            )
    if len(runs_next) > 1:

        def listed(values: list[float | None]) -> str:
            return ", ".join("-" if v is None else f"{v:.1f}" for v in values)

        lines.append(
            f"  every run's p99: next {listed(runs_next)} ms; answer "
            f"{listed(study['runs_answer_p99_ms'])} ms"
        )
    lines.append(
        f"batch turnaround (last answer -> next batch's first trial done): "
        f"median {turn['median_s']:.2f} s over {turn['repeats']} batches "
        f"({', '.join(f'{s:.2f}' for s in turn['seconds'])})"
    )
    return "\n".join(lines)
