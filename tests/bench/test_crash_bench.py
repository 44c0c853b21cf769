"""`handover bench crash`: SIGKILLs of a real server lose and duplicate no acknowledged
answer; and the comparison it ends with does see a loss and a duplicate."""

from __future__ import annotations

from typing import Any

import pytest

from bench.crash import Ack, compare, failed, format_table, run_crash


def _ack(rater_id: int, client_id: str, row_id: int, trial: int, score: int) -> Ack:
    return Ack(
        rater_id=rater_id,
        client_id=client_id,
        kind="score",
        id=row_id,
        status=201,
        trial_id=trial,
        other_trial_id=None,
        score=score,
        choice=None,
        epoch=1,
        sends=1,
    )


def _database(submissions: list[Any], scores: list[Any]) -> dict[str, Any]:
    return {
        "submissions": submissions,
        "scores": scores,
        "preferences": [],
        "integrity": "ok",
        "versions": [0, 1],
        "trials": [(0, "done"), (1, "done")],
    }


def test_the_comparison_counts_lost_duplicate_and_unacknowledged_answers() -> None:
    acks = [_ack(1, "a", 10, 5, 3), _ack(1, "b", 11, 6, 4), _ack(2, "a", 12, 5, 7)]
    stored = _database(
        # (id, rater_id, client_id, kind): "b" of rater 1 is missing, "c" never acknowledged
        [(100, 1, "a", "score"), (101, 2, "a", "score"), (102, 2, "c", "score")],
        # (id, submission_id, rater_id, trial_id, score): rater 2 scored trial 5 twice,
        # under two keys; rater 2's "a" is stored with another score than acknowledged
        [(10, 100, 1, 5, 3), (12, 101, 2, 5, 8), (13, 102, 2, 5, 1)],
    )
    result = compare(acks, stored)
    assert result["acknowledged"] == 3
    assert result["stored"] == 3
    assert result["lost"] == 2  # "b" missing, rater 2's "a" altered
    assert {(lost["rater_id"], lost["client_id"]) for lost in result["lost_answers"]} == {
        (1, "b"),
        (2, "a"),
    }
    assert result["duplicate_items"] == 1
    assert result["duplicates"] == 1
    assert result["stored_unacknowledged"] == 1
    assert result["policy_versions_in_order"] and result["trials_in_order"]

    clean = compare(acks[:1], _database([(100, 1, "a", "score")], [(10, 100, 1, 5, 3)]))
    assert (clean["lost"], clean["duplicates"], clean["stored_unacknowledged"]) == (0, 0, 0)


@pytest.mark.slow
def test_three_sigkills_of_a_real_server_lose_and_duplicate_nothing() -> None:
    figures = run_crash(kills=3, raters=8, batch_size=2, verbose=False)

    assert figures["kills_by_moment"] == {"load": 1, "startup": 1, "refit": 1}
    for kill in figures["kill_log"]:  # each kill hit a live server, which died of it
        assert kill["alive_before"] and kill["killed_by_signal"], kill
        assert kill["leftover_processes"] == 0, kill
    load, startup, refit = figures["kill_log"]
    assert load["answers_acked_by_this_server"] > 0
    assert startup["phase"] != "serving"
    assert refit["detail"].startswith("refit of"), refit  # a refit ran when it was killed
    assert figures["acknowledged"] > 0
    assert figures["lost"] == 0, figures["lost_answers"]
    assert figures["duplicates"] == 0
    assert figures["restarts_failed"] == 0
    assert figures["integrity_check"] == "ok"
    assert not failed(figures)
    assert "lost                      0" in format_table(figures)
