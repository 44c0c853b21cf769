"""The crash bench's audit (bench/crash.py): the database file read directly
(:func:`_stored`) and compared with what the servers acknowledged (:func:`compare`).

Every acknowledged answer must be there once under its key with the id and values it was
acknowledged with (lost: missing or different); duplicates are a key, a submission's
answer row or a rater's answer to one item stored twice; answers stored that were never
acknowledged are counted; the session's policy versions and trial indices must each be
there once, in order, and SQLite's integrity check pass.
"""

from __future__ import annotations

import contextlib
import sqlite3
from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bench.crash_load import Ack


def _stored(db_path: Path, session_id: int, rater_ids: list[int]) -> dict[str, Any]:
    """Every answer of the raters in the database (submissions and their answer rows),
    the session's policy versions and trials, SQLite's integrity check.

    Read with the standard library's sqlite3 and plain SQL on the tables the migrations
    make, as an outside auditor of the database file would: a benchmark drives the server
    from outside and does not import its internals (tests/architecture/test_layers.py)."""
    raters = ",".join("?" * len(rater_ids))
    with contextlib.closing(sqlite3.connect(db_path)) as raw:

        def rows(sql: str, *params: Any) -> list[tuple[Any, ...]]:
            return raw.execute(sql, params).fetchall()

        submissions = rows(
            f"SELECT id, rater_id, client_id, kind FROM submissions WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        scores = rows(
            "SELECT id, submission_id, rater_id, trial_id, score FROM scores "
            f"WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        preferences = rows(
            "SELECT id, submission_id, rater_id, trial_a_id, trial_b_id, choice "
            f"FROM preferences WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        versions = [
            v
            for (v,) in rows("SELECT version FROM policy_versions WHERE session_id = ?", session_id)
        ]
        trials = rows("SELECT index_in_session, state FROM trials WHERE session_id = ?", session_id)
        integrity = raw.execute("PRAGMA integrity_check").fetchone()[0]
    return {
        "submissions": submissions,
        "scores": scores,
        "preferences": preferences,
        "integrity": integrity,
        "versions": sorted(versions),
        "trials": trials,
    }


def compare(acks: list[Ack], stored: dict[str, Any]) -> dict[str, Any]:
    """Acknowledged answers against the database: lost, duplicates, never acknowledged."""
    by_key: dict[tuple[int, str], list[int]] = {}
    kind_of: dict[int, str] = {}
    for sub_id, rater_id, client_id, kind in stored["submissions"]:
        by_key.setdefault((rater_id, client_id), []).append(sub_id)
        kind_of[sub_id] = kind
    rows: dict[int, list[tuple[str, int, int, int | None, int | None, str | None]]] = {}
    items: Counter[tuple[int, str, int, int | None]] = Counter()
    for row_id, sub_id, rater_id, trial_id, score in stored["scores"]:
        rows.setdefault(sub_id, []).append(("score", row_id, trial_id, None, score, None))
        items[(rater_id, "score", trial_id, None)] += 1
    for row_id, sub_id, rater_id, trial_a, trial_b, choice in stored["preferences"]:
        rows.setdefault(sub_id, []).append(("preference", row_id, trial_a, trial_b, None, choice))
        items[(rater_id, "preference", trial_a, trial_b)] += 1
    answered = {key for key, subs in by_key.items() if any(s in rows for s in subs)}
    acked: dict[tuple[int, str], Ack] = {}
    twice_acked = 0
    for ack in acks:
        key = (ack.rater_id, ack.client_id)
        twice_acked += key in acked
        acked[key] = ack
    lost: list[dict[str, Any]] = []
    for key, ack in acked.items():
        subs = by_key.get(key, [])
        found = [r for s in subs for r in rows.get(s, [])]
        expected = (ack.kind, ack.id, ack.trial_id, ack.other_trial_id, ack.score, ack.choice)
        if expected not in found:
            lost.append({**asdict(ack), "stored_as": [list(r) for r in found]})
    duplicate_keys = sum(len(subs) - 1 for subs in by_key.values() if len(subs) > 1)
    duplicate_rows = sum(len(r) - 1 for r in rows.values() if len(r) > 1)
    duplicate_items = sum(n - 1 for n in items.values() if n > 1)
    answerless = [s for subs in by_key.values() for s in subs if s not in rows]
    return {
        "acknowledged": len(acked),
        "acknowledged_twice": twice_acked,
        "stored": len(answered),
        "stored_scores": len(stored["scores"]),
        "stored_preferences": len(stored["preferences"]),
        "lost": len(lost),
        "lost_answers": lost[:50],
        "duplicates": duplicate_keys + duplicate_rows + duplicate_items,
        "duplicate_keys": duplicate_keys,
        "duplicate_rows": duplicate_rows,
        "duplicate_items": duplicate_items,
        "stored_unacknowledged": len(answered - set(acked)),
        "submissions_without_answer_row": len(answerless),
        "integrity_check": stored["integrity"],
        **_session_check(stored),
    }


def _session_check(stored: dict[str, Any]) -> dict[str, Any]:
    """The session's policy versions 0..k and trial indices 0..n-1, each once (a refit or
    a batch made twice, or skipped, by a restart would break it)."""
    versions: list[int] = stored["versions"]
    indices = sorted(index for index, _ in stored["trials"])
    return {
        "policy_versions": len(versions),
        "policy_versions_in_order": versions == list(range(len(versions))),
        "trials": len(indices),
        "trials_in_order": indices == list(range(len(indices))),
        "trial_states": dict(Counter(state for _, state in stored["trials"])),
    }
