"""Blinded repeats through the API: /next serves a repeat like any item, its answer is
acknowledged like any answer, undo asks it again as a repeat, and the export, the import,
the status counts and the agreement figures carry it (app.services.repeats)."""

from __future__ import annotations

from typing import Any

from tests.api.conftest import ADMIN, Server


def _answer(
    server: Server, sid: int, rater: dict[str, str], item: dict[str, Any], n: int, value: int
) -> Any:
    """Answer the item (a score `value`, or "a" for an even value, "b" for an odd one)."""
    if item["kind"] == "rate":
        return server.client.post(
            f"/api/trials/{item['trial']['id']}/scores",
            json={"score": value, "client_id": f"c{n}"},
            headers=rater,
        )
    return server.client.post(
        f"/api/sessions/{sid}/preferences",
        json={
            "trial_a": item["trial_a"]["id"],
            "trial_b": item["trial_b"]["id"],
            "choice": "a" if value % 2 == 0 else "b",
            "client_id": f"c{n}",
        },
        headers=rater,
    )


def _key(item: dict[str, Any]) -> tuple[Any, ...]:
    if item["kind"] == "rate":
        return ("rate", item["trial"]["id"])
    return ("compare", item["trial_a"]["id"], item["trial_b"]["id"])


def test_a_repeat_is_served_answered_undone_and_exported_as_a_repeat(server: Server) -> None:
    session = server.create_session(
        "repeats", n_initial_trials=8, batch_size=2, max_trials=8, repeat_fraction=0.5
    )
    sid = session["id"]
    rater = server.join(session)
    answered: dict[tuple[Any, ...], int] = {}
    shapes: dict[str, set[str]] = {}
    repeat: dict[str, Any] | None = None
    for n in range(40):
        item = server.next_task(sid, rater)
        key = _key(item)
        if key in answered:
            repeat = item
            break
        shapes[item["kind"]] = set(item)
        r = _answer(server, sid, rater, item, n, 6)
        assert r.status_code == 201, r.text
        answered[key] = r.json()["id"]
    assert repeat is not None, "a share of 0.5 gives a repeat within the batch's 15 items"
    assert set(repeat) == shapes[repeat["kind"]], "a repeat looks like any other item"
    # skipped, then the skip undone: the item comes back as the repeat it was
    compare = repeat["kind"] == "compare"
    skip = server.client.post(
        f"/api/trials/{repeat['trial_b' if compare else 'trial']['id']}/skips",
        json={
            "client_id": "skip-1",
            "other_trial_id": repeat["trial_a"]["id"] if compare else None,
        },
        headers=rater,
    )
    assert skip.status_code == 201, skip.text
    undone_skip = server.client.post(
        f"/api/sessions/{sid}/undo", json={"client_id": "undo-0"}, headers=rater
    )
    assert undone_skip.status_code == 200 and undone_skip.json()["kind"] == "skip"
    r = _answer(server, sid, rater, repeat, 100, 3)  # at once, as the station does
    assert r.status_code == 201, r.text
    first_answer = r.json()

    undone = server.client.post(
        f"/api/sessions/{sid}/undo", json={"client_id": "undo-1"}, headers=rater
    )
    assert undone.status_code == 200 and undone.json()["id"] == first_answer["id"]
    again = server.next_task(sid, rater)
    assert _key(again) == _key(repeat), "the undone repeat is asked again"
    assert _answer(server, sid, rater, again, 101, 5).status_code == 201

    export = server.client.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    kind = "scores" if repeat["kind"] == "rate" else "preferences"
    rows = export[kind]
    repeats = [row for row in rows if row["repeat_of_id"] is not None]
    assert [row["repeat_of_id"] for row in repeats] == [answered[_key(repeat)]] * 2
    assert repeats[0]["withdrawn_at"] is not None and repeats[1]["withdrawn_at"] is None
    original = next(row for row in rows if row["id"] == answered[_key(repeat)])
    assert original["withdrawn_at"] is None, "the original answer stays live throughout"

    counts = server.status(sid)["feedback_counts"]
    assert counts["repeats"] == 1
    assert counts["scores"] + counts["preferences"] == len(answered)
    agreement = server.client.get(f"/api/sessions/{sid}/agreement", headers=ADMIN).json()
    (row,) = agreement["raters"]
    if repeat["kind"] == "rate":
        assert row["n_repeated_scores"] == 1 and row["repeated_score_mean_abs_diff"] == 1.0
    else:
        assert row["n_repeated_comparisons"] == 1 and row["repeated_comparison_same"] == 0.0
    assert agreement["repeats"] == {k: v for k, v in row.items() if "repeat" in k}

    imported = server.client.post("/api/sessions/import", json=export, headers=ADMIN)
    assert imported.status_code == 201, imported.text
    new_sid = imported.json()["session_id"]
    again_export = server.client.get(f"/api/sessions/{new_sid}/export", headers=ADMIN).json()
    new_rows = again_export[kind]
    by_id = {row["id"]: row for row in new_rows}
    new_repeats = [row for row in new_rows if row["repeat_of_id"] is not None]
    assert len(new_repeats) == 2
    for row in new_repeats:  # the repeat points at the imported original, not the old id
        target = by_id[row["repeat_of_id"]]
        assert target["repeat_of_id"] is None and target["withdrawn_at"] is None
    assert server.status(new_sid)["feedback_counts"] == counts
