"""The watch gate and every answer's timing (app.services.watching), through the HTTP API."""

from __future__ import annotations

import csv
import io
import time
import zipfile
from typing import Any

from tests.api.conftest import ADMIN, Server


def _export(server: Server, session_id: int) -> dict[str, Any]:
    r = server.client.get(f"/api/sessions/{session_id}/export", headers=ADMIN)
    assert r.status_code == 200, r.text
    return dict(r.json())


def test_the_gate_refuses_answers_before_the_replay_could_be_watched(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3, watch_gate=True)
    sid = session["id"]
    rater = server.join(session)
    task = server.next_task(sid, rater)
    served_at = time.monotonic()
    assert task["kind"] == "rate" and task["watch_gate"] is True
    watch = task["watch_s"]
    # the replay starts 2.5 s before the reach and the release follows the reach
    assert 2.5 < watch < 8.0
    trial = task["trial"]["id"]
    r = c.post(
        f"/api/trials/{trial}/scores", json={"score": 6, "client_id": "early"}, headers=rater
    )
    assert r.status_code == 409, r.text
    assert f"trial {trial} was served" in r.json()["detail"]
    assert "watch_gate" in r.json()["detail"]
    assert _export(server, sid)["scores"] == []
    # asking again for the same item keeps the time it was first served
    again = server.next_task(sid, rater)
    assert again["trial"]["id"] == trial
    time.sleep(max(0.0, served_at + watch + 0.1 - time.monotonic()))
    r = c.post(
        f"/api/trials/{trial}/scores", json={"score": 6, "client_id": "watched"}, headers=rater
    )
    assert r.status_code == 201, r.text

    pair = server.next_task(sid, rater)
    assert pair["kind"] == "compare" and pair["watch_s"] >= 2.5
    a, b = pair["trial_a"]["id"], pair["trial_b"]["id"]
    r = c.post(
        f"/api/sessions/{sid}/preferences",
        headers=rater,
        json={"trial_a": a, "trial_b": b, "choice": "a", "client_id": "early-pair"},
    )
    assert r.status_code == 409 and f"trial {a} and trial {b}" in r.json()["detail"], r.text
    # an answer about an item that was not served to the rater is kept, flagged unserved
    r = c.post(f"/api/trials/{b}/scores", json={"score": 4, "client_id": "scripted"}, headers=rater)
    assert r.status_code == 201, r.text

    scores = {s["client_id"]: s for s in _export(server, sid)["scores"]}
    assert set(scores) == {"watched", "scripted"}
    watched, scripted = scores["watched"], scores["scripted"]
    assert watched["watch_s"] == watch
    assert watched["served_to_answer_s"] >= watch
    assert watched["could_have_watched"] is True and watched["after_previous_answer_s"] is None
    assert scripted["served_to_answer_s"] is None
    assert scripted["could_have_watched"] is None and scripted["watch_s"] is None
    assert scripted["after_previous_answer_s"] > 0.0

    # undo puts the item back with its rater, served again: answering at once is refused
    r = c.post(f"/api/sessions/{sid}/undo", json={"client_id": "undo-1"}, headers=rater)
    assert r.status_code == 200 and r.json()["trial_id"] == b, r.text
    r = c.post(f"/api/trials/{b}/scores", json={"score": 4, "client_id": "again"}, headers=rater)
    assert r.status_code == 409 and "watch_gate" in r.json()["detail"], r.text


def test_without_the_gate_early_answers_are_kept_and_flagged(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3, watch_gate=False)
    sid = session["id"]
    rater = server.join(session)
    task = server.next_task(sid, rater)
    assert task["watch_gate"] is False
    r = c.post(
        f"/api/trials/{task['trial']['id']}/scores",
        json={"score": 8, "client_id": "quick"},
        headers=rater,
    )
    assert r.status_code == 201, r.text
    pair = server.next_task(sid, rater)
    r = c.post(
        f"/api/sessions/{sid}/preferences",
        headers=rater,
        json={
            "trial_a": pair["trial_a"]["id"],
            "trial_b": pair["trial_b"]["id"],
            "choice": "b",
            "client_id": "quick-pair",
        },
    )
    assert r.status_code == 201, r.text
    data = _export(server, sid)
    (score,), (preference,) = data["scores"], data["preferences"]
    assert 0.0 <= score["served_to_answer_s"] < score["watch_s"]
    assert score["could_have_watched"] is False
    assert preference["could_have_watched"] is False
    # A is the scored trial, and a pair's replay is watched when both trials are
    assert preference["watch_s"] >= score["watch_s"]
    assert preference["after_previous_answer_s"] is not None
    r = c.get(f"/api/sessions/{sid}/export?format=csv", headers=ADMIN)
    assert r.status_code == 200, r.text
    with zipfile.ZipFile(io.BytesIO(r.content)) as zf:
        rows = list(csv.DictReader(io.StringIO(zf.read("feedback.csv").decode())))
    quick = next(row for row in rows if row["client_id"] == "quick")
    assert quick["could_have_watched"] == "False"
    assert float(quick["watch_s"]) == score["watch_s"]


def test_each_item_has_a_view_whose_watch_time_is_the_servers(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    sid = session["id"]
    rater = server.join(session)
    other = server.join(server.create_session("other", max_trials=3))
    task = server.next_task(sid, rater)
    view = c.get(task["view_url"], headers=rater)
    assert view.status_code == 200, view.text
    v = view.json()
    # the page waits for the later of the two; they differ by less than a frame (1/30 s)
    assert abs(v["watch_until_s"] - task["watch_s"]) < 1 / 30 + 1e-9
    assert 0 < v["watch_until_s"] <= v["duration_s"]
    (trial,) = v["trials"]
    events = trial["events_s"]
    assert events["first_contact"] is not None
    assert 0 < events["first_contact"] < v["watch_until_s"] <= v["duration_s"]
    assert len(v["camera"]["position"]) == 3 and 0 < v["camera"]["fov_rad"] < 3.1
    assert c.get(task["view_url"], headers=other).status_code == 403
    again = c.get(task["view_url"], headers=rater).json()  # from the file written the first time
    assert again == v
    c.post(
        f"/api/trials/{task['trial']['id']}/scores",
        json={"score": 5, "client_id": "v1"},
        headers=rater,
    )
    pair = server.next_task(sid, rater)
    v = c.get(pair["view_url"], headers=rater).json()
    assert len(v["trials"]) == 2
    assert abs(v["watch_until_s"] - pair["watch_s"]) < 1 / 30 + 1e-9
    a, b = v["trials"]
    assert a["offset_world"] != b["offset_world"]
    r = c.get(f"/api/pairs/{pair['trial_a']['id']}/{pair['trial_a']['id']}/view", headers=rater)
    assert r.status_code == 422
