"""The dashboard shows how far the raters agree, in Chromium against a real server: two
raters who answer the same items through the API, one agreeing and one not."""

from __future__ import annotations

from typing import Any

from tests.browser.conftest import Live, shot, wait_until


def _join(live: Live, session: dict[str, Any], name: str) -> dict[str, str]:
    r = live.http.post(
        f"/api/sessions/{session['id']}/raters",
        json={"name": name, "join_code": session["join_code"]},
    )
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def _next(live: Live, session: dict[str, Any], rater: dict[str, str]) -> dict[str, Any]:
    def ready() -> dict[str, Any] | None:
        body = live.http.get(f"/api/sessions/{session['id']}/next", headers=rater).json()
        return None if body["kind"] == "wait" else dict(body)

    return dict(wait_until(ready, 120, "an item to answer"))


def test_the_dashboard_shows_agreement_per_session_and_per_rater(live: Live, new_page: Any) -> None:
    session = live.create_session(
        "Agreement study", max_trials=3, raters_per_trial=2, watch_gate=False
    )
    sid = session["id"]
    for name, score, choice in (("Ada", 8, "b"), ("Bob", 3, "a")):
        rater = _join(live, session, name)
        item = _next(live, session, rater)
        assert item["kind"] == "rate"
        r = live.http.post(
            f"/api/trials/{item['trial']['id']}/scores",
            json={"score": score, "client_id": f"{name}-1"},
            headers=rater,
        )
        assert r.status_code == 201, r.text
        item = _next(live, session, rater)
        assert item["kind"] == "compare"
        r = live.http.post(
            f"/api/sessions/{sid}/preferences",
            json={
                "trial_a": item["trial_a"]["id"],
                "trial_b": item["trial_b"]["id"],
                "choice": choice,
                "client_id": f"{name}-2",
            },
            headers=rater,
        )
        assert r.status_code == 201, r.text

    board = new_page(admin_at=live.url)
    board.goto(f"{live.url}/ui/dashboard.html?session={sid}")
    board.wait_for_function(
        "() => document.getElementById('agreement').textContent.includes('Krippendorff')"
    )
    text = board.text_content("#agreement") or ""
    assert "0 % of answers agree on 1 pair(s)" in text  # one chose A, the other B
    assert "α (ordinal) 0 over 1 trial(s)" in text
    rows = board.locator("#rater-body tr")
    assert rows.count() == 2
    for k in range(2):
        row = rows.nth(k)
        assert row.locator("[data-agreement=comparisons]").text_content() == "0 % of 1"
        assert row.locator("[data-agreement=score-diff]").text_content() == "5"
        assert row.locator("[data-agreement=score-rho]").text_content() == "–"
        assert row.locator("[data-agreement=noise-scale]").text_content() == "–"  # shared
        assert row.locator("[data-agreement=flags]").text_content() == ""  # too few answers
        assert row.locator("[data-agreement=repeats]").text_content() == "–"  # none asked
    # the agreement plot: one point per rater, drawn on a canvas
    board.wait_for_function(
        "() => document.getElementById('agreement-plot').dataset.raters === '2'"
    )
    assert board.locator("#agreement-plot canvas").count() == 1
    shot(board, "dashboard-agreement")


def _answer(live: Live, session: dict[str, Any], rater: dict[str, str], k: int) -> None:
    """Answer the rater's next item: a score of 7, or A in a comparison."""
    item = _next(live, session, rater)
    if item["kind"] == "rate":
        path, body = f"/api/trials/{item['trial']['id']}/scores", {"score": 7}
    else:
        path = f"/api/sessions/{session['id']}/preferences"
        body = {"trial_a": item["trial_a"]["id"], "trial_b": item["trial_b"]["id"], "choice": "a"}
    r = live.http.post(path, json={**body, "client_id": f"k{k}"}, headers=rater)
    assert r.status_code == 201, r.text


def test_with_a_noise_scale_per_kind_the_dashboard_shows_both(live: Live, new_page: Any) -> None:
    """A session that fits two noise scales per rater: once its first batch is refitted,
    the rater's row shows its comparisons' / its scores' (one rater alone: 1 and 1)."""
    session = live.create_session(
        "Per kind", max_trials=5, watch_gate=False, rater_noise="per_rater_and_kind"
    )
    rater = _join(live, session, "Ada")
    path = f"/api/sessions/{session['id']}/agreement"
    k = 0
    while live.get(path)["raters"] == [] or live.get(path)["raters"][0]["noise_scale"] is None:
        _answer(live, session, rater, k)
        k += 1
        assert k < 20, "no refit after 20 answers"
    row = live.get(path)["raters"][0]
    assert (row["noise_scale"], row["score_noise_scale"]) == (1.0, 1.0)
    board = new_page(admin_at=live.url)
    board.goto(f"{live.url}/ui/dashboard.html?session={session['id']}")
    cell = board.locator("#rater-body tr [data-agreement=noise-scale]")
    cell.wait_for()
    assert cell.text_content() == "1 / 1"
