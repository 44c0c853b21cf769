"""The pages' read-only routes: trial table, raters' activity, the calling rater."""

from __future__ import annotations

from tests.api.conftest import ADMIN, Server


def test_trial_table_and_rater_activity_follow_the_answers(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    sid = session["id"]
    rater = server.join(session, name="Ada")
    first = server.next_task(sid, rater)["trial"]["id"]
    assert (
        c.post(
            f"/api/trials/{first}/scores", json={"score": 7, "client_id": "d1"}, headers=rater
        ).status_code
        == 201
    )
    task = server.next_task(sid, rater)
    assert task["kind"] == "compare"
    a, b = task["trial_a"]["id"], task["trial_b"]["id"]
    assert (
        c.post(
            f"/api/sessions/{sid}/preferences",
            json={"trial_a": a, "trial_b": b, "choice": "b", "client_id": "d2"},
            headers=rater,
        ).status_code
        == 201
    )

    rows = c.get(f"/api/sessions/{sid}/trials", headers=ADMIN).json()
    assert [r["index_in_session"] for r in rows] == [0, 1, 2]
    by_id = {r["id"]: r for r in rows}
    assert (by_id[first]["n_scores"], by_id[first]["mean_score"]) == (1, 7.0)
    assert by_id[a]["n_preferences"] == 1 and by_id[b]["n_preferences"] == 1
    assert by_id[first]["state"] == "done" and by_id[first]["success"] in (True, False)
    assert by_id[first]["policy_version"] == 0

    raters = c.get(f"/api/sessions/{sid}/raters", headers=ADMIN).json()
    assert [(r["name"], r["n_scores"], r["n_preferences"], r["n_skips"]) for r in raters] == [
        ("Ada", 1, 1, 0)
    ]
    assert len(raters[0]["answered_at"]) == 2
    # the watch gate is off in these sessions: both answers came before it could be watched
    assert (raters[0]["n_before_watched"], raters[0]["n_not_served"]) == (2, 0)
    assert 0.0 <= raters[0]["median_served_to_answer_s"] < 2.5

    # undo withdraws the preference: it leaves the counts
    assert (
        c.post(f"/api/sessions/{sid}/undo", json={"client_id": "d3"}, headers=rater).status_code
        == 200
    )
    raters = c.get(f"/api/sessions/{sid}/raters", headers=ADMIN).json()
    assert (raters[0]["n_scores"], raters[0]["n_preferences"]) == (1, 0)
    assert raters[0]["n_before_watched"] == 1  # only live answers count
    rows = c.get(f"/api/sessions/{sid}/trials", headers=ADMIN).json()
    assert {r["id"]: r["n_preferences"] for r in rows}[b] == 0

    for research in ("trials", "curve", "policies", "export"):  # raters judge blind
        r = c.get(f"/api/sessions/{sid}/{research}", headers=rater)
        assert r.status_code == 403, (research, r.text)

    me = c.get("/api/me", headers=rater).json()
    assert (me["name"], me["session_id"]) == ("Ada", sid)
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_dashboard_routes_check_who_asks(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3)
    other = server.create_session(max_trials=3)
    rater = server.join(session)
    for path in ("trials", "raters"):
        assert c.get(f"/api/sessions/{session['id']}/{path}").status_code == 401
        r = c.get(f"/api/sessions/{other['id']}/{path}", headers=rater)
        assert r.status_code == 403
        assert r.json()["detail"] == (
            "this rater belongs to another session"
            if path == "raters"
            else "only the admin may do this"
        )
        r = c.get(f"/api/sessions/999999/{path}", headers=ADMIN)
        assert r.status_code == 404 and r.json()["detail"] == "session 999999 does not exist"
    assert c.get("/api/me", headers={"Authorization": "Bearer nope"}).status_code == 401
    assert c.get("/api/me", headers=ADMIN).status_code == 403
    for s in (session, other):
        c.post(f"/api/sessions/{s['id']}/state", json={"state": "paused"}, headers=ADMIN)


def test_a_rater_sees_only_its_own_answers(server: Server) -> None:
    c = server.client
    session = server.create_session(max_trials=3, raters_per_trial=2)
    sid = session["id"]
    ada, bob = server.join(session, name="Ada"), server.join(session, name="Bob")
    for who, score in ((ada, 3), (bob, 9)):
        item = server.next_task(sid, who)
        assert item["kind"] == "rate"
        trial = item["trial"]["id"]
        assert (
            c.post(
                f"/api/trials/{trial}/scores", json={"score": score, "client_id": "o"}, headers=who
            ).status_code
            == 201
        )
    seen = c.get(f"/api/trials/{trial}", headers=ada).json()
    assert [(f["rater_name"], f["score"]) for f in seen["feedback"]] == [("Ada", 3)]
    assert seen["latent_reward_mean"] is None
    assert [r["name"] for r in c.get(f"/api/sessions/{sid}/raters", headers=bob).json()] == ["Bob"]
    everyone = c.get(f"/api/trials/{trial}", headers=ADMIN).json()["feedback"]
    assert sorted((f["rater_name"], f["score"]) for f in everyone) == [("Ada", 3), ("Bob", 9)]
    assert len(c.get(f"/api/sessions/{sid}/raters", headers=ADMIN).json()) == 2
    c.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)


def test_agreement_follows_the_live_answers_of_several_raters(server: Server) -> None:
    """Two raters score the first trial and compare the next pair; the session's figures
    and each rater's are those of app.learning.agreement on the live answers, an undone
    answer left out; a rater cannot read them."""
    c = server.client
    session = server.create_session(max_trials=3, raters_per_trial=2)
    sid = session["id"]
    ada, bob = server.join(session, name="Ada"), server.join(session, name="Bob")
    for rater, score, choice, tag in ((ada, 8, "b", "a"), (bob, 4, "a", "b")):
        first = server.next_task(sid, rater)
        assert first["kind"] == "rate"
        trial = first["trial"]["id"]
        body = {"score": score, "client_id": f"{tag}1"}
        assert c.post(f"/api/trials/{trial}/scores", json=body, headers=rater).status_code == 201
        task = server.next_task(sid, rater)
        assert task["kind"] == "compare"
        pair = {"trial_a": task["trial_a"]["id"], "trial_b": task["trial_b"]["id"]}
        body = {**pair, "choice": choice, "client_id": f"{tag}2"}
        assert (
            c.post(f"/api/sessions/{sid}/preferences", json=body, headers=rater).status_code == 201
        )
    url = f"/api/sessions/{sid}/agreement"
    assert c.get(url, headers=ada).status_code == 403
    disagree = c.get(url, headers=ADMIN).json()
    assert disagree["comparisons"]["n_pairs"] == 1
    assert disagree["comparisons"]["observed"] == 0.0  # one chose A, the other B
    assert disagree["scores"] == {"n_trials": 1, "n_scores": 2, "alpha": 0.0}
    by_rater = {r["rater_id"]: r for r in disagree["raters"]}
    assert len(by_rater) == 2
    for row in by_rater.values():
        assert (row["n_comparisons"], row["comparison_match"]) == (1, 0.0)
        assert (row["n_scores"], row["score_mean_abs_diff"]) == (1, 4.0)
        assert row["score_rank_correlation"] is None  # one trial: undefined
        assert row["noise_scale"] is None  # the session's raters share one noise
        assert row["flags"] == []  # one comparison each: too few to judge
    # Bob takes his comparison back and answers as Ada did: now they agree
    assert (
        c.post(f"/api/sessions/{sid}/undo", json={"client_id": "b3"}, headers=bob).status_code
        == 200
    )
    body = {**pair, "choice": "b", "client_id": "b4"}
    assert c.post(f"/api/sessions/{sid}/preferences", json=body, headers=bob).status_code == 201
    agree = c.get(url, headers=ADMIN).json()
    assert agree["comparisons"]["observed"] == 1.0
    assert [r["comparison_match"] for r in agree["raters"]] == [1.0, 1.0]
    exported = c.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    assert exported["agreement"] == agree
