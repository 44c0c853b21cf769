"""`handover bench crash`: SIGKILL a real `handover serve` again and again, then count.

One SQLite database and data folder (a temporary directory) are kept across every restart.
`raters` raters answer whatever `/next` offers them (scores and preferences) as fast as the
server lets them, from one asyncio load generator (aiohttp) that runs through the whole
test, server up or down. Each answer carries a client-made `client_id`, the API's
idempotency key (unique per rater: a retry with the same id stores nothing new); an answer
whose request got no response (the server died under it) is sent again with the same id
once a server answers again, as the rating station does. Every 2xx is recorded with the ids
the server returned.

The server is killed `kills` times with SIGKILL to its process group (the uvicorn process
this module started, its trial and refit processes), the moments taken in turn:

- load: 1-4 s (drawn from `seed`) after the server's first acknowledged answer, at a
  moment with an answer in flight;
- startup: while the server starts, never having served: alternately 0.3-2.5 s after the
  spawn (the lock is held, the app is being imported) and right after uvicorn's "Waiting
  for application startup." (its lifespan: migrations, then the recovery of trials left
  running); the server log tells which phase the kill met;
- refit: 0-1.5 s (drawn) into a refit, as the session's status shows it (the batch's last
  answer starts one; a restarted server finds its batch complete and starts one): its
  process starting, the fit, or its storing. A refit over before the drawn moment is let
  be and the next one killed as soon as it is seen.

Then one more clean start, which must recover (the retried answers stored, the loop's next
refit done), a clean stop, and the database file is read directly (sqlite3, plain SQL):
every acknowledged answer must be there once under its key with the id and values it was
acknowledged with (lost: missing or different; duplicates: a key, a submission's answer
row or a rater's answer to one item stored twice). Answers stored that were never
acknowledged are allowed (a kill between the commit and the response) and counted.

The parts, one job each: bench/crash_load.py is the raters' load and the book of
acknowledged answers (Answer, Ack); bench/crash_server.py the server spawned and killed
(CrashServer, the start-up phase from its log); bench/crash_kills.py the kill moments, the
restarts and the recovery (Run, Kill); bench/crash_audit.py the audit of the database file
against what was acknowledged (`_stored`, `compare`). This module keeps the entry point
:func:`run_crash`, :func:`failed` and the table; the public names of those modules that
callers read as `bench.crash.X` are re-exported here (`__all__`).
"""

from __future__ import annotations

import asyncio
import os
import tempfile
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bench.crash_audit import _stored, compare
from bench.crash_kills import (
    MOMENTS,
    RECOVER_TIMEOUT_S,
    REFIT_TIMEOUT_S,
    SERVED_TIMEOUT_S,
    UP_TIMEOUT_S,
    Kill,
    Run,
)
from bench.crash_load import CHOICES, NETWORK_ERRORS, Ack, Answer, Load
from bench.crash_server import LIFESPAN_DONE, LIFESPAN_STARTS, CrashServer

__all__ = [
    "CHOICES",
    "LIFESPAN_DONE",
    "LIFESPAN_STARTS",
    "MOMENTS",
    "NETWORK_ERRORS",
    "RECOVER_TIMEOUT_S",
    "REFIT_TIMEOUT_S",
    "SERVED_TIMEOUT_S",
    "UP_TIMEOUT_S",
    "Ack",
    "Answer",
    "CrashServer",
    "Kill",
    "Load",
    "Run",
    "compare",
    "failed",
    "format_table",
    "run_crash",
]


def run_crash(
    kills: int = 6,
    raters: int = 32,
    workers: int = 2,
    batch_size: int = 4,
    seed: int = 0,
    retry: bool = True,
    verbose: bool = True,
) -> dict[str, Any]:
    """Kill a real server `kills` times (the moments in turn), restart it once more, and
    compare what it acknowledged with what its database holds (module docstring)."""
    if kills < 1 or raters < 1 or raters > 50:
        raise ValueError("kills must be at least 1 and raters 1 to 50")
    start, load_before = time.monotonic(), os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="handover-crash-") as tmp:
        root = Path(tmp)
        run = Run(
            root,
            kills=kills,
            raters=raters,
            workers=workers,
            batch_size=batch_size,
            seed=seed,
            retry=retry,
            verbose=verbose,
        )
        try:
            recovery = asyncio.run(run.run())
        finally:
            run.server.stop()
        result = compare(run.acks, _stored(root / "h.db", run.sid, run.rater_ids))
    acks = run.acks
    return {
        "kills": kills,
        "raters": raters,
        "workers": workers,
        "batch_size": batch_size,
        "seed": seed,
        "retry": retry,
        "wall_s": time.monotonic() - start,
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "kill_log": [asdict(k) for k in run.kills],
        "kills_by_moment": dict(Counter(k.moment for k in run.kills)),
        "startup_phases": dict(Counter(k.phase for k in run.kills if k.moment == "startup")),
        "kills_of_live_servers": sum(k.alive_before and k.killed_by_signal for k in run.kills),
        "leftover_processes": sum(k.leftover_processes for k in run.kills),
        "restarts": run.restarts,
        "restarts_failed": sum(not r["served"] for r in run.restarts),
        "recovery": recovery,
        "acknowledged_scores": sum(a.kind == "score" for a in acks),
        "acknowledged_preferences": sum(a.kind == "preference" for a in acks),
        "acknowledged_on_a_resend": sum(a.sends > 1 for a in acks),
        "resent_already_stored": sum(a.sends > 1 and a.status == 200 for a in acks),
        "resent_stored_then": sum(a.sends > 1 and a.status == 201 for a in acks),
        "unanswered_sends": run.unanswered_sends,
        "dropped_unanswered": len(run.dropped),
        "rejected": len(run.rejected),
        "rejected_answers": run.rejected[:20],
        "rater_errors": run.rater_errors,
        **result,
    }


def failed(figures: dict[str, Any]) -> bool:
    """Whether the run found a loss, a duplicate, a failed restart or a kill of no server."""
    return bool(
        figures["lost"]
        or figures["duplicates"]
        or figures["restarts_failed"]
        or figures["rater_errors"]
        or figures["kills_of_live_servers"] != figures["kills"]
        or figures["integrity_check"] != "ok"
        or not figures["policy_versions_in_order"]
        or not figures["trials_in_order"]
    )


def _yes(flag: bool) -> str:
    return "yes" if flag else "NO"


def format_table(figures: dict[str, Any]) -> str:
    by_moment = figures["kills_by_moment"]
    phases = ", ".join(f"{phase} {n}" for phase, n in sorted(figures["startup_phases"].items()))
    refits = sum(
        1
        for k in figures["kill_log"]
        if k["moment"] == "refit" and k["detail"].startswith("refit of")
    )
    recovery = figures["recovery"]
    lines = [
        f"crash test: {figures['kills']} SIGKILLs of a real `handover serve` (SQLite, "
        f"{figures['workers']} trial processes, loopback), {figures['raters']} raters "
        "answering /next throughout, one database across the restarts",
        "kill  moment   when                                   server up  acked by it  in flight",
    ]
    for k in figures["kill_log"]:
        lines.append(
            f"{k['number']:>4}  {k['moment']:<7}  {k['detail'][:37]:<37}  "
            f"{k['seconds_since_spawn']:>7.1f} s  {k['answers_acked_by_this_server']:>11}"
            + (
                f"  {k['answers_in_flight']:>9}"
                if k["moment"] != "startup"
                else f"  {'-':>9}  ({k['phase']})"
            )
        )
    restarts = figures["restarts"]
    lines += [
        f"kills by moment           load {by_moment.get('load', 0)}, start-up "
        f"{by_moment.get('startup', 0)} ({phases or '-'}), refit {by_moment.get('refit', 0)} "
        f"({refits} during a refit)",
        f"killed a live server      {figures['kills_of_live_servers']} of {figures['kills']} "
        f"(alive before, died of SIGKILL; {figures['leftover_processes']} processes left over)",
        f"acknowledged answers      {figures['acknowledged']} (scores "
        f"{figures['acknowledged_scores']}, preferences {figures['acknowledged_preferences']})",
        f"stored answers            {figures['stored']}",
        f"lost                      {figures['lost']}",
        f"duplicates                {figures['duplicates']}",
        f"stored, never acknowledged {figures['stored_unacknowledged']}",
        (
            f"no response, sent again   {figures['acknowledged_on_a_resend']} answers, same "
            f"client_id, acknowledged: {figures['resent_already_stored']} had been stored "
            f"(200), {figures['resent_stored_then']} stored then (201)"
            if figures["retry"]
            else f"no response, dropped     {figures['dropped_unanswered']} answers "
            "(--no-retry: not sent again)"
        ),
        f"rejected (4xx)            {figures['rejected']}"
        + (f"; raters that failed: {figures['rater_errors']}" if figures["rater_errors"] else ""),
        f"restarts                  {len(restarts)}, failed {figures['restarts_failed']}; "
        f"up in {min((r['up_s'] for r in restarts), default=0):.1f}-"
        f"{max((r['up_s'] for r in restarts), default=0):.1f} s",
        "after the last restart    "
        + ("every answer resent and a refit done: " if figures["retry"] else "a refit done: ")
        + f"{_yes(recovery['recovered'])} (policy version {recovery['policy_version_at_start']} "
        f"-> {recovery['policy_version_at_end']}); trials {recovery['trial_counts']}",
        f"database                  integrity {figures['integrity_check']}; "
        f"policy versions 0-{figures['policy_versions'] - 1} each once: "
        f"{_yes(figures['policy_versions_in_order'])}; trials 0-{figures['trials'] - 1} each "
        f"once: {_yes(figures['trials_in_order'])}",
        f"wall time                 {figures['wall_s']:.0f} s (machine load average "
        f"{figures['load_average_1min'][0]:.1f} at the start, "
        f"{figures['load_average_1min'][1]:.1f} at the end, on {os.cpu_count()} cores)",
    ]
    for lost in figures["lost_answers"][:10]:
        lines.append(f"LOST {lost}")
    return "\n".join(lines)
