"""Every route through FastAPI's TestClient, with every error the issue lists.

One module-wide server (real SQLite file, real trial pool); each test makes its own session
so the tests do not depend on each other's answers.
"""

from __future__ import annotations

import io
import json
import threading
import time
import zipfile
from collections.abc import Iterator

import pytest
from sqlalchemy import create_engine, text

from app.api.timing import server_timing_ms
from app.db import models
from app.db.engine import make_engine
from app.services import orchestrator as orchestration
from app.services.writing import WRITE_GATE
from sim.params import HIGH as PARAM_HIGH
from sim.params import LOW as PARAM_LOW
from tests.api.conftest import ADMIN, Server


def test_name_alone_creates_a_session_with_the_papers_protocol(server: Server) -> None:
    r = server.client.post("/api/sessions", json={"name": "paper"}, headers=ADMIN)
    assert r.status_code == 201
    config = r.json()["config"]
    assert (config["n_initial_trials"], config["batch_size"], config["kl_bound"]) == (40, 10, 0.5)
    assert config["query_strategy"] == "consecutive"
    status = server.status(r.json()["id"])
    assert status["progress"]["batch_index"] == 0
    assert status["progress"]["policy_version"] == 0
    assert sum(status["trial_counts"].values()) == 40
    server.client.post(
        f"/api/sessions/{r.json()['id']}/state", json={"state": "paused"}, headers=ADMIN
    )


def test_auth_401_without_token_403_for_raters(server: Server) -> None:
    c = server.client
    assert c.post("/api/sessions", json={"name": "x"}).status_code == 401
    assert (
        c.post(
            "/api/sessions", json={"name": "x"}, headers={"Authorization": "Bearer nope"}
        ).status_code
        == 401
    )
    session = server.create_session(max_trials=3)
    rater = server.join(session)
    r = c.post("/api/sessions", json={"name": "x"}, headers=rater)
    assert r.status_code == 403
    assert r.json()["detail"] == "only the admin may do this"
    assert c.post(f"/api/sessions/{session['id']}/refit", headers=rater).status_code == 403
    other = server.create_session(max_trials=3)
    assert c.get(f"/api/sessions/{other['id']}", headers=rater).status_code == 403
    # joining: no code 401, wrong code 403, unknown session 404
    assert c.post(f"/api/sessions/{session['id']}/raters", json={"name": "y"}).status_code == 401
    assert (
        c.post(
            f"/api/sessions/{session['id']}/raters", json={"name": "y", "join_code": "wrong"}
        ).status_code
        == 403
    )
    assert (
        c.post("/api/sessions/999999/raters", json={"name": "y"}, headers=ADMIN).status_code == 404
    )
    # raters do not see join codes
    listed = {s["id"]: s for s in c.get("/api/sessions", headers=rater).json()}
    assert listed[session["id"]]["join_code"] is None


def test_bad_session_config_names_the_field(server: Server) -> None:
    r = server.client.post(
        "/api/sessions", json={"name": "x", "config": {"batch_size": 0}}, headers=ADMIN
    )
    assert r.status_code == 422
    assert "config.batch_size" in r.json()["detail"]
    r = server.client.post(
        "/api/sessions", json={"name": "x", "config": {"colour": "red"}}, headers=ADMIN
    )
    assert r.status_code == 422 and "config.colour" in r.json()["detail"]


def test_score_errors_retries_and_edits(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    rater = server.join(session)
    task = server.next_task(session["id"], rater)
    assert task["kind"] == "rate"  # the first trial has nobody to be compared with
    trial = task["trial"]["id"]
    url = f"/api/trials/{trial}/scores"
    for body, field in (
        ({"score": 11, "client_id": "a"}, "score"),
        ({"score": 0, "client_id": "a"}, "score"),
        ({"score": 7.5, "client_id": "a"}, "score"),
        ({"score": "7", "client_id": "a"}, "score"),
        ({"score": 7}, "client_id"),
    ):
        r = c.post(url, json=body, headers=rater)
        assert r.status_code == 422, body
        assert r.json()["detail"].startswith(field), r.json()
    r = c.post(url, content=b"{not json", headers={**rater, "content-type": "application/json"})
    assert r.status_code == 422
    r = c.post(
        url,
        content=b'{"score": 5, "client_id": "' + b"x" * 5000 + b'"}',
        headers={**rater, "content-type": "application/json"},
    )
    assert r.status_code == 413 and "body" in r.json()["detail"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: the limit is counted as it streams
        yield b'{"score": 5, "client_id": "'
        yield b"y" * 5000
        yield b'"}'

    r = c.post(url, content=chunks(), headers={**rater, "content-type": "application/json"})
    assert r.status_code == 413 and "body" in r.json()["detail"]
    assert (
        c.post(
            "/api/trials/999999/scores", json={"score": 5, "client_id": "z"}, headers=rater
        ).status_code
        == 404
    )
    assert c.post(url, json={"score": 5, "client_id": "q"}, headers=ADMIN).status_code == 403

    first = c.post(url, json={"score": 8, "client_id": "s-1"}, headers=rater)
    assert first.status_code == 201 and first.json()["created"]
    again = c.post(url, json={"score": 8, "client_id": "s-1"}, headers=rater)
    assert again.status_code == 200 and not again.json()["created"]
    assert again.json()["id"] == first.json()["id"]
    clash = c.post(url, json={"score": 3, "client_id": "s-1"}, headers=rater)
    assert clash.status_code == 409
    edit = c.post(url, json={"score": 4, "client_id": "s-2"}, headers=rater)
    assert edit.status_code == 201
    detail = c.get(f"/api/trials/{trial}", headers=rater).json()
    scores = [
        (f["score"], f["withdrawn_at"] is None) for f in detail["feedback"] if f["kind"] == "score"
    ]
    assert scores == [(8, False), (4, True)]  # the edit supersedes; nothing is deleted
    assert [p["unit"] for p in detail["params"]][:2] == ["N·m/rad", "N/m"]


def test_feedback_on_a_trial_that_is_not_done_is_409(server: Server) -> None:
    session = server.create_session(max_trials=3)
    rater = server.join(session)
    engine = create_engine(server.settings.database_url)
    with engine.connect() as conn:
        queued = conn.execute(
            text(
                "SELECT id FROM trials WHERE session_id = :s AND state = "
                "'queued' ORDER BY id DESC LIMIT 1"
            ),
            {"s": session["id"]},
        ).scalar()
    engine.dispose()
    if queued is None:  # everything already simulated: nothing to assert on
        server.client.post(
            f"/api/sessions/{session['id']}/state", json={"state": "paused"}, headers=ADMIN
        )
        return
    r = server.client.post(
        f"/api/trials/{queued}/scores", json={"score": 5, "client_id": "n"}, headers=rater
    )
    assert r.status_code == 409 and "not done" in r.json()["detail"]
    r = server.client.post(f"/api/trials/{queued}/skips", json={"client_id": "k"}, headers=rater)
    assert r.status_code == 409 and "not done" in r.json()["detail"]


def test_compare_preference_errors_undo_and_replays(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    rater = server.join(session)
    sid = session["id"]
    first = server.next_task(sid, rater)
    c.post(
        f"/api/trials/{first['trial']['id']}/scores",
        json={"score": 6, "client_id": "1"},
        headers=rater,
    )
    task = server.next_task(sid, rater)
    assert task["kind"] == "compare"
    a, b = task["trial_a"]["id"], task["trial_b"]["id"]
    assert a == first["trial"]["id"]  # the paper's design: against the previous trial
    url = f"/api/sessions/{sid}/preferences"
    r = c.post(
        url, json={"trial_a": a, "trial_b": a, "choice": "a", "client_id": "p"}, headers=rater
    )
    assert r.status_code == 422 and "compared with itself" in r.json()["detail"]
    r = c.post(
        url, json={"trial_a": a, "trial_b": b, "choice": "maybe", "client_id": "p"}, headers=rater
    )
    assert r.status_code == 422 and r.json()["detail"].startswith("choice")
    other = server.create_session(max_trials=3)
    other_rater = server.join(other)
    foreign = server.next_task(other["id"], other_rater)["trial"]["id"]
    r = c.post(
        url, json={"trial_a": a, "trial_b": foreign, "choice": "a", "client_id": "p"}, headers=rater
    )
    assert r.status_code == 422 and "another session" in r.json()["detail"]

    # the replay of the pair, built once and cached; only from the URL the server signed
    unsigned = c.get(f"/api/pairs/{a}/{b}/replay.viser")
    assert unsigned.status_code == 403 and unsigned.json()["detail"].startswith("sig")
    assert (
        c.get(f"/api/pairs/{b}/{a}/replay.viser?" + task["replay_url"].split("?")[1]).status_code
        == 403
    )  # a signature is for its own ordered pair
    replay = c.get(task["replay_url"])
    assert replay.status_code == 200 and len(replay.content) > 10_000
    assert "immutable" in replay.headers["cache-control"]
    assert c.get(task["replay_url"]).content == replay.content
    single = c.get(task["trial_b"]["replay_url"])
    assert single.status_code == 200 and len(single.content) > 10_000
    force = c.get(task["trial_b"]["force_url"], headers=rater).json()
    assert len(force["time_s"]) == len(force["human_force_n"]) > 10

    r = c.post(
        url, json={"trial_a": a, "trial_b": b, "choice": "b", "client_id": "p"}, headers=rater
    )
    assert r.status_code == 201
    undo = c.post(f"/api/sessions/{sid}/undo", json={"client_id": "u1"}, headers=rater)
    assert undo.status_code == 200
    assert (undo.json()["kind"], undo.json()["choice"]) == ("preference", "b")
    assert undo.json()["replay_url"] == task["replay_url"]
    again = server.next_task(sid, rater)  # the undone comparison is offered again
    assert (again["kind"], again["trial_a"]["id"], again["trial_b"]["id"]) == ("compare", a, b)
    # undo the score too, then nothing is left to undo
    assert (
        c.post(f"/api/sessions/{sid}/undo", json={"client_id": "u2"}, headers=rater).status_code
        == 200
    )
    assert (
        c.post(f"/api/sessions/{sid}/undo", json={"client_id": "u3"}, headers=rater).status_code
        == 409
    )
    # skipping: a skipped comparison is not offered again
    skip = c.post(
        f"/api/trials/{b}/skips", json={"client_id": "k", "other_trial_id": a}, headers=rater
    )
    assert skip.status_code == 201
    nxt = server.next_task(sid, rater)
    assert not (nxt["kind"] == "compare" and nxt["trial_b"]["id"] == b)


def test_a_complete_batch_refits_and_queues_the_next(server: Server) -> None:
    c = server.client
    session = server.create_session()  # 3 initial trials, then batches of 2, 5 in all
    sid = session["id"]
    rater = server.join(session)
    answered = 0
    while server.status(sid)["progress"]["policy_version"] < 1:
        task = server.next_task(sid, rater)
        answered += 1
        if task["kind"] == "rate":
            r = c.post(
                f"/api/trials/{task['trial']['id']}/scores",
                json={"score": 3 + answered % 6, "client_id": f"r{answered}"},
                headers=rater,
            )
        else:
            r = c.post(
                f"/api/sessions/{sid}/preferences",
                json={
                    "trial_a": task["trial_a"]["id"],
                    "trial_b": task["trial_b"]["id"],
                    "choice": "b",
                    "client_id": f"r{answered}",
                },
                headers=rater,
            )
        assert r.status_code == 201
        assert answered < 20
    status = server.wait_until(
        lambda: (s := server.status(sid))["progress"]["batch_index"] == 1 and s
    )
    assert status["n_fits"] == 1
    policies = c.get(f"/api/sessions/{sid}/policies", headers=ADMIN).json()
    assert [p["version"] for p in policies] == [0, 1]
    # the means are reported at the session's preset's speeds (the authors', by default)
    learned = policies[1]
    assert (learned["static_m_per_s"], learned["dynamic_m_per_s"]) == (0.2, 0.5)
    for speed, means in ((0.2, learned["mean_at_static"]), (0.5, learned["mean_at_dynamic"])):
        offset, gains = learned["mean_offset"], learned["gains"]
        raw = [a + sum(k * speed for k in row) for a, row in zip(offset, gains, strict=True)]
        assert means == pytest.approx(
            [min(max(v, lo), hi) for v, lo, hi in zip(raw, PARAM_LOW, PARAM_HIGH, strict=True)]
        )
    report = policies[1]["update_report"]
    assert report["kl"] is None or report["kl"] <= 0.5 * 1.01
    curve = c.get(f"/api/sessions/{sid}/curve", headers=ADMIN).json()
    assert curve[0]["latent_reward_mean"] is not None and curve[0]["n_scores"] >= 1

    # export: JSON with every answer just given, CSV zip with the four tables; re-import
    exported = c.get(f"/api/sessions/{sid}/export?format=json", headers=ADMIN).json()
    assert len(exported["scores"]) + len(exported["preferences"]) == answered
    assert exported["reward_fits"][0]["feedback_rows"]["scores"]
    zipped = c.get(f"/api/sessions/{sid}/export?format=csv", headers=ADMIN)
    names = zipfile.ZipFile(io.BytesIO(zipped.content)).namelist()
    assert sorted(names) == ["feedback.csv", "fits.csv", "policies.csv", "raters.csv", "trials.csv"]
    r = c.post("/api/sessions/import", content=json.dumps(exported).encode(), headers=ADMIN)
    assert r.status_code == 201, r.text
    assert r.json()["n_feedback"] == answered
    copy = c.get(f"/api/sessions/{r.json()['session_id']}/export", headers=ADMIN).json()
    assert copy["session"]["state"] == "paused"  # not a second live copy of the study
    assert [s["score"] for s in copy["scores"]] == [s["score"] for s in exported["scores"]]
    bad = c.post("/api/sessions/import", content=b'{"format": "other"}', headers=ADMIN)
    assert bad.status_code == 422 and "format" in bad.json()["detail"]
    server.client.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_next_carries_the_following_item_for_prefetch(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    rater = server.join(session)
    sid = session["id"]
    first = server.next_task(sid, rater)
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    first = c.get(f"/api/sessions/{sid}/next", headers=rater).json()
    upcoming = first["upcoming"]
    a = first["trial"]["id"]
    assert upcoming["kind"] == "compare" and upcoming["other_trial_id"] == a
    c.post(f"/api/trials/{a}/scores", json={"score": 6, "client_id": "1"}, headers=rater)
    second = c.get(f"/api/sessions/{sid}/next", headers=rater).json()
    assert second["kind"] == "compare"
    assert second["replay_url"] == upcoming["replay_url"]  # the hint was right
    detail = c.get(f"/api/trials/{a}", headers=rater).json()
    assert [f["rater_name"] for f in detail["feedback"]] == ["rater"]
    viewer = c.get("/viewer/")
    assert viewer.status_code == 200 and "max-age" in viewer.headers["cache-control"]


def test_the_synthetic_rater_answers_a_batch_and_the_loop_turns(server: Server) -> None:
    c = server.client
    session = server.create_session()
    sid = session["id"]
    rater = server.join(session)
    url = f"/api/sessions/{sid}/synthetic-rater"
    assert c.post(url, headers=rater).status_code == 403
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    run = c.post(url, json={"seed": 1}, headers=ADMIN).json()
    assert run["answers"] == run["scores"] + run["preferences"] + run["skips"] >= 3
    assert run["preferences"] == 2  # the paper's design: trials 2 and 3 against the previous
    status = server.wait_until(
        lambda: (s := server.status(sid))["progress"]["policy_version"] >= 1 and s
    )
    assert status["n_fits"] == 1
    exported = c.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    synthetic = [r for r in exported["raters"] if r["is_synthetic"]]
    assert len(synthetic) == 1
    assert len(exported["preferences"]) == 2
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_a_forced_refit_moves_a_batch_stuck_on_cant_tell_and_skips(server: Server) -> None:
    c = server.client
    session = server.create_session(ask_scores=False)
    sid = session["id"]
    rater = server.join(session)
    r = c.post(f"/api/sessions/{sid}/refit", headers=ADMIN).json()
    assert (r["started"], r["message"].startswith("nothing to refit")) == (False, True)
    answered = 0
    while True:
        task = c.get(f"/api/sessions/{sid}/next", headers=rater).json()
        if task["kind"] == "wait":
            if server.status(sid)["trial_counts"]["done"] < 3:
                continue
            break
        answered += 1
        if task["kind"] == "rate":
            c.post(
                f"/api/trials/{task['trial']['id']}/scores",
                json={"score": 6, "client_id": f"r{answered}"},
                headers=rater,
            )
        else:  # every comparison: can't tell, so the batch never completes by itself
            c.post(
                f"/api/sessions/{sid}/preferences",
                json={
                    "trial_a": task["trial_a"]["id"],
                    "trial_b": task["trial_b"]["id"],
                    "choice": "cant_tell",
                    "client_id": f"r{answered}",
                },
                headers=rater,
            )
    status = server.status(sid)
    assert not status["progress"]["batch_complete"]
    assert status["progress"]["batch_need_feedback"] == 2
    r = c.post(f"/api/sessions/{sid}/refit", headers=ADMIN).json()
    assert r["started"], r
    status = server.wait_until(
        lambda: (s := server.status(sid))["progress"]["batch_index"] == 1 and s
    )
    assert status["progress"]["policy_version"] == 1
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_fastapi_telemetry_stays_off_without_an_opentelemetry_provider(server: Server) -> None:
    # fastapi 0.163 with opentelemetry-api 1.46 took the unconfigured logger proxy for a
    # configured provider and wrapped every request in its telemetry (pyproject pins 1.45).
    app = server.client.app
    assert app._native_telemetry.enabled() is False  # type: ignore[attr-defined]


def test_a_failing_refit_is_reported_in_the_status_and_the_policy_is_kept(server: Server) -> None:
    """A done trial whose stored parameters are corrupt (NaN) makes the reward model refuse
    the batch: the status names the error, the session keeps policy 0, nothing is lost."""
    if not server.is_sqlite:
        pytest.skip("PostgreSQL's json type refuses NaN, the corruption this test injects")
    c = server.client
    session = server.create_session(name="corrupt")
    sid = session["id"]
    rater = server.join(session)
    first = server.next_task(sid, rater)
    if first["kind"] == "rate":
        trial_id = first["trial"]["id"]
        r = c.post(
            f"/api/trials/{trial_id}/scores", json={"score": 7, "client_id": "x1"}, headers=rater
        )
    else:
        trial_id = first["trial_b"]["id"]
        r = c.post(
            f"/api/sessions/{sid}/preferences",
            json={
                "trial_a": first["trial_a"]["id"],
                "trial_b": trial_id,
                "choice": "b",
                "client_id": "x1",
            },
            headers=rater,
        )
    assert r.status_code == 201, r.text
    engine = create_engine(server.settings.database_url)
    with engine.begin() as db:
        params = json.loads(
            db.execute(
                text("SELECT params FROM trials WHERE id = :i"), {"i": trial_id}
            ).scalar_one()
        )
        params[0] = float("nan")
        db.execute(
            text("UPDATE trials SET params = :p WHERE id = :i"),
            {"p": json.dumps(params), "i": trial_id},
        )
    engine.dispose()
    server.wait_until(lambda: server.status(sid)["trial_counts"].get("done", 0) == 3)
    assert server.status(sid)["last_refit_error"] is None
    r = c.post(f"/api/sessions/{sid}/refit", headers=ADMIN)
    assert r.status_code == 202 and r.json()["started"], r.text
    status = server.wait_until(lambda: (s := server.status(sid))["last_refit_error"] and s)
    assert "ValueError" in status["last_refit_error"]
    assert "finite" in status["last_refit_error"]
    assert status["progress"]["policy_version"] == 0 and status["n_fits"] == 0
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_answers_are_fsynced_and_the_servers_other_writes_survive_a_crash(server: Server) -> None:
    """DESIGN: an acknowledged rating is durable before its 2xx, a power cut included."""

    def synchronous(make_db: object) -> int:
        with make_db.kw["bind"].connect() as connection:  # type: ignore[attr-defined]
            return int(connection.exec_driver_sql("PRAGMA synchronous").scalar())

    if not server.is_sqlite:
        pytest.skip("SQLite's pragmas: PostgreSQL's durability is its server's setting")
    state = server.client.app.state  # type: ignore[attr-defined]
    assert synchronous(state.answer_writer._make_db) == 2  # FULL
    assert synchronous(state.make_db) == 1  # NORMAL: trial states, fits


def test_next_never_waits_for_the_database_write_lock(server: Server) -> None:
    """An answer's fsynced commit holds the database's write lock (and the server's write
    gate) for as long as the disk takes; /next only reads (holds live in memory), so it
    answers while both are held, and the item stays held for its rater."""
    c = server.client
    session = server.create_session(max_trials=3)
    rater, other = server.join(session, "a"), server.join(session, "b")
    sid = session["id"]
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    locked, finished = threading.Event(), threading.Event()

    def hold_the_write_lock() -> None:
        """SQLite: the database's write lock (BEGIN IMMEDIATE); PostgreSQL: every table
        locked against writes (EXCLUSIVE lets reads through)."""
        blocker = make_engine(server.settings.database_url)
        with WRITE_GATE, blocker.begin() as connection:
            if not server.is_sqlite:
                connection.execute(
                    text(f"LOCK TABLE {', '.join(models.Base.metadata.tables)} IN EXCLUSIVE MODE")
                )
            locked.set()
            finished.wait(timeout=30)
            connection.rollback()
        blocker.dispose()

    holder = threading.Thread(target=hold_the_write_lock)
    holder.start()
    try:
        assert locked.wait(timeout=10)
        first = c.get(f"/api/sessions/{sid}/next", headers=rater)
        second = c.get(f"/api/sessions/{sid}/next", headers=other)
        lock_still_held = not finished.is_set()
    finally:
        finished.set()
        holder.join()
    assert lock_still_held
    assert first.status_code == 200 and first.json()["kind"] == "rate", first.text
    assert second.status_code == 200 and second.json()["kind"] == "compare", second.text
    # the first trial is held for rater a: b is offered the next trial
    assert second.json()["trial_b"]["id"] != first.json()["trial"]["id"]
    timing = server_timing_ms(first.headers)
    assert timing is not None and timing > 0.0


def test_a_forced_refit_waits_for_a_batch_check_in_flight_but_not_for_a_refit(
    server: Server, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every answer starts a batch check 20 ms later, so an admin's refit right after an
    answer meets one: it waits for the check (at most CHECK_WAIT_S) and starts. A refit
    that is running is not waited for."""
    c = server.client
    session = server.create_session(max_trials=3)
    sid = session["id"]
    rater = server.join(session)
    task = server.next_task(sid, rater)
    assert task["kind"] == "rate"
    r = c.post(
        f"/api/trials/{task['trial']['id']}/scores",
        json={"score": 6, "client_id": "w1"},
        headers=rater,
    )
    assert r.status_code == 201, r.text
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    orchestrator = server.client.app.state.orchestrator  # type: ignore[attr-defined]
    server.wait_until(lambda: sid not in orchestrator._refits.busy)
    # A refit in progress: refused at once, even with a check wait far longer than the
    # refusal may take.
    monkeypatch.setattr(orchestration, "CHECK_WAIT_S", 60.0)
    orchestrator._refits.busy.add(sid)
    orchestrator._refits.refitting.add(sid)
    start = time.monotonic()
    try:
        r = c.post(f"/api/sessions/{sid}/refit", headers=ADMIN).json()
    finally:
        orchestrator._refits.refitting.discard(sid)
    assert time.monotonic() - start < 30.0
    assert (r["started"], "running" in r["message"]) == (False, True), r
    # A batch check in flight (busy, not refitting) that ends in 0.3 s: waited for.
    ends = threading.Timer(0.3, orchestrator._refits.busy.discard, args=(sid,))
    ends.start()
    r = c.post(f"/api/sessions/{sid}/refit", headers=ADMIN).json()
    ends.join()
    assert r["started"], r
    status = server.wait_until(lambda: (s := server.status(sid))["n_fits"] == 1 and s)
    assert status["last_refit_error"] is None
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_an_answer_frees_its_trial_for_other_raters(server: Server) -> None:
    """No overlap, 2 raters wanted per trial: while raters a, b, c hold the three trials,
    d waits; once a's answer is committed its hold is released and d gets that trial."""
    c = server.client
    session = server.create_session(max_trials=3, raters_per_trial=2)
    sid = session["id"]
    a, b, third, d = (server.join(session, name) for name in "abcd")
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)

    def next_of(rater: dict[str, str]) -> dict[str, object]:
        return dict(c.get(f"/api/sessions/{sid}/next", headers=rater).json())

    first = next_of(a)
    assert first["kind"] == "rate"
    t1 = first["trial"]["id"]  # type: ignore[index]
    assert {next_of(b)["kind"], next_of(third)["kind"]} == {"compare"}
    assert next_of(d)["kind"] == "wait"
    r = c.post(f"/api/trials/{t1}/scores", json={"score": 7, "client_id": "a1"}, headers=a)
    assert r.status_code == 201, r.text
    freed = next_of(d)
    assert (freed["kind"], freed["trial"]["id"]) == ("rate", t1), freed  # type: ignore[index]


def test_an_undo_keeps_the_raters_hold(server: Server) -> None:
    """The rater answers "B vs A", is handed B's optional score, then undoes the
    comparison: B stays held for that rater, so another rater is not offered B."""
    c = server.client
    session = server.create_session(max_trials=3)
    sid = session["id"]
    a, b = server.join(session, "a"), server.join(session, "b")
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    first = c.get(f"/api/sessions/{sid}/next", headers=a).json()
    c.post(
        f"/api/trials/{first['trial']['id']}/scores", json={"score": 6, "client_id": "1"}, headers=a
    )
    pair = c.get(f"/api/sessions/{sid}/next", headers=a).json()
    assert pair["kind"] == "compare"
    t2 = pair["trial_b"]["id"]
    c.post(
        f"/api/sessions/{sid}/preferences",
        headers=a,
        json={"trial_a": pair["trial_a"]["id"], "trial_b": t2, "choice": "b", "client_id": "2"},
    )
    score_of_t2 = c.get(f"/api/sessions/{sid}/next", headers=a).json()
    assert (score_of_t2["kind"], score_of_t2["trial"]["id"]) == ("rate", t2)
    r = c.post(f"/api/sessions/{sid}/undo", json={"client_id": "3"}, headers=a)
    assert r.status_code == 200 and r.json()["kind"] == "preference", r.text
    other = c.get(f"/api/sessions/{sid}/next", headers=b).json()
    assert other["kind"] == "compare" and other["trial_b"]["id"] != t2, other
