"""What raters and the researcher do in the browser, end to end on a real server."""

from __future__ import annotations

import contextlib
import json
import re
import time
from pathlib import Path
from typing import Any

import pytest

from bench.live_server import ADMIN_TOKEN, LiveServer
from tests.browser.conftest import Live, client_clock, page_clock, shot, wait_until


def _join(page: Any, live: Live, session: dict[str, Any], name: str) -> None:
    page.goto(live.join_link(session))
    page.get_by_label("Your name").fill(name)
    page.get_by_role("button", name="Join and start rating").click()
    page.wait_for_url(re.compile(r"/ui/rate\.html\?session="))


def _task(page: Any, kind: str | None = None, timeout_s: float = 60) -> str:
    """Wait for an item on screen (of that kind); return its kind."""
    selector = "#task:not([hidden])" + (f"[data-kind='{kind}']" if kind else "")
    page.wait_for_selector(selector, timeout=timeout_s * 1000)
    return str(page.get_attribute("#task", "data-kind"))


SAVES = "n => Number(document.getElementById('status').dataset.saved || 0) > n"
# What a script on the page can read: localStorage and the cookies that are not httpOnly.
READABLE = "() => JSON.stringify({storage: {...localStorage}, cookie: document.cookie})"
TEXT_HAS = "([id, text]) => document.getElementById(id).textContent.includes(text)"


def _saved(page: Any, before: int) -> str:
    page.wait_for_function(SAVES, arg=before)
    return str(page.text_content("#status"))


def _text_has(page: Any, element_id: str, text: str) -> None:
    page.wait_for_function(TEXT_HAS, arg=[element_id, text])


def _watched(page: Any, timeout_s: float = 60) -> None:
    """Wait until the answers open (the replay played through the release)."""
    page.wait_for_selector("#task[data-gate='open']", timeout=timeout_s * 1000)


def _saves(page: Any) -> int:
    return int(page.get_attribute("#status", "data-saved") or 0)


def _my_counts(live: Live, session: dict[str, Any]) -> tuple[int, int]:
    (rater,) = live.get(f"/api/sessions/{session['id']}/raters")
    return rater["n_scores"], rater["n_preferences"]


def test_home_admin_creates_a_session_and_a_new_rater_joins_by_its_link(
    live: Live, new_page: Any
) -> None:
    page = new_page()
    page.goto(live.url)  # / redirects to the home page
    page.wait_for_selector("#sessions tr")
    shot(page, "home")
    # raters see no admin controls until they ask for them
    assert not page.is_visible("#admin-token")
    assert not page.is_visible("th.admin-only")  # the dashboard column
    page.get_by_text("I run studies (researcher)").click()
    page.get_by_label("Admin token").fill("not-the-token")
    page.get_by_role("button", name="Log in").click()
    _text_has(page, "admin-state", "Not accepted")
    page.get_by_label("Admin token").fill(ADMIN_TOKEN)
    page.get_by_role("button", name="Log in").click()
    _text_has(page, "admin-state", "Token accepted")
    page.wait_for_selector("th.admin-only", state="visible")
    # the token is an httpOnly cookie: nothing a script reads holds it
    assert ADMIN_TOKEN not in page.evaluate(READABLE)
    # the session form fits the window: nothing scrolls sideways at 1280 px
    assert page.evaluate("document.documentElement.scrollWidth") <= 1280
    box = page.locator("#create-form").bounding_box()
    assert box is not None and box["x"] + box["width"] <= 1280

    # bad input: the server's message, readable, next to the form
    page.get_by_label("Name", exact=True).fill("Browser study")
    page.get_by_label("Initial trials").fill("5")
    page.get_by_label("Trials in all").fill("3")
    page.get_by_role("button", name="Create session").click()
    error = page.locator("#create-error")
    error.wait_for(state="visible")
    assert "max_trials (3) must be at least n_initial_trials (5)" in error.text_content()
    shot(page, "home-create-error")

    page.get_by_label("Initial trials").fill("3")
    page.get_by_label("Batch size").fill("2")
    page.get_by_label("Trials in all").fill("5")
    # the recommended preset shows why, and sets the KL bound and reward model itself
    assert page.is_disabled("#c-kl") and page.is_disabled("#c-reward")  # "paper" at first
    page.get_by_label("Protocol").select_option("recommended")
    assert "7.97" in page.text_content("#c-protocol-why")
    assert page.input_value("#c-kl") == "1" and page.input_value("#c-reward") == "smooth"
    page.get_by_role("button", name="Create session").click()
    link = page.locator("#new-join-link")
    link.wait_for()
    assert error.text_content() == ""
    page.wait_for_selector("#sessions tr:has-text('Browser study')")
    shot(page, "home-created")
    sessions = live.get("/api/sessions")
    created = next(s for s in sessions if s["name"] == "Browser study")
    assert created["config"]["batch_size"] == 2
    assert (
        created["config"]["protocol_preset"],
        created["config"]["kl_bound"],
        created["config"]["reward_hyperparameters"],
        created["config"]["reward_lengthscale"],
        created["config"]["reward_signal_std"],
    ) == ("recommended", 1.0, "fixed", 5.0, 1.0)

    # a new rater in another browser opens the join link
    rater_page = new_page()
    rater_page.goto(link.get_attribute("href"))
    shot(rater_page, "join")
    rater_page.get_by_role("button", name="Join and start rating").click()
    assert "Type your name" in rater_page.text_content("#error")
    rater_page.get_by_label("Your name").fill("Nia")
    rater_page.get_by_role("button", name="Join and start rating").click()
    rater_page.wait_for_url(re.compile(r"/ui/rate\.html"))
    assert _task(rater_page) == "rate"
    assert "Rating as Nia" in rater_page.text_content("#who")
    raters = live.get(f"/api/sessions/{created['id']}/raters")
    assert [r["name"] for r in raters] == ["Nia"]
    readable = json.loads(rater_page.evaluate(READABLE))
    assert readable["cookie"] == ""  # httpOnly: no script sees the rater's cookie
    storage = {k: json.loads(v) for k, v in readable["storage"].items()}
    assert storage == {
        f"handover.rater.{created['id']}": {"id": raters[0]["id"], "name": "Nia"},
        "handover.slowMotion": 1,
    }  # the rater's id and name, no token
    # a returning rater (same browser) continues without joining again
    rater_page.goto(f"{live.url}/ui/rate.html?session={created['id']}")
    assert _task(rater_page) == "rate"
    assert len(live.get(f"/api/sessions/{created['id']}/raters")) == 1
    live.pause(created)


def test_tokens_an_older_page_kept_become_cookies_of_the_same_rater(
    live: Live, new_page: Any
) -> None:
    session = live.create_session("Upgrade study")
    live.pause(session)  # no trial needs to run for this
    joined = live.http.post(
        f"/api/sessions/{session['id']}/raters",
        json={"name": "Olek", "join_code": session["join_code"]},
    ).json()
    page = new_page()
    page.goto(f"{live.url}/ui/index.html")
    page.evaluate(
        "([key, rater, admin]) => { localStorage.setItem(key, JSON.stringify(rater));"
        " localStorage.setItem('handover.admin', admin); }",
        [f"handover.rater.{session['id']}", joined, ADMIN_TOKEN],
    )  # as the pages before cookies kept them
    # while the server cannot be asked, the old token stays where it was
    tried: list[str] = []

    def unavailable(route: Any) -> None:
        tried.append(route.request.post_data_json["token"])
        route.fulfill(status=503, body="{}")

    page.route("**/api/login", unavailable)
    page.goto(f"{live.url}/ui/index.html")
    page.wait_for_selector("#sessions tr")
    wait_until(lambda: len(tried) == 2, 30, "both stored tokens offered to /api/login")
    assert sorted(tried) == sorted([ADMIN_TOKEN, joined["token"]])
    assert joined["token"] in page.evaluate(READABLE)
    page.unroute("**/api/login")
    page.goto(f"{live.url}/ui/rate.html?session={session['id']}")
    _text_has(page, "who", "Rating as Olek")
    wait_until(lambda: joined["token"] not in page.evaluate(READABLE), 30, "the upgrade")
    readable = page.evaluate(READABLE)
    assert ADMIN_TOKEN not in readable and '"handover.admin":"cookie"' in readable
    assert page.is_hidden("#join-needed")
    # the same rater, known to the server through the cookie alone
    me = page.evaluate(
        "sid => fetch('/api/me', {headers: {'X-Handover-Caller': `rater:${sid}`}})"
        ".then((r) => r.json())",
        session["id"],
    )
    assert me == {"id": joined["id"], "name": "Olek", "session_id": session["id"]}
    assert [r["name"] for r in live.get(f"/api/sessions/{session['id']}/raters")] == ["Olek"]


def test_a_rater_scores_compares_undoes_and_the_batch_refits(live: Live, new_page: Any) -> None:
    session = live.create_session("Keyboard study")
    page = new_page()
    _join(page, live, session, "Kai")
    assert _task(page, "rate") == "rate"

    # answers wait for the replay: a key before it played through the release stores nothing
    assert page.get_attribute("#task", "data-gate") == "closed"
    assert page.is_disabled("#score-buttons button[data-score='8']")
    page.keyboard.press("8")
    _text_has(page, "status", "Watch the replay through the release first")
    assert _my_counts(live, session) == (0, 0)
    # the replay plays on the page's clock, and viser's own (hidden) clock shows the same
    page.wait_for_selector("#replay-state[data-loaded='1']")
    seen: set[float] = set()
    wait_until(
        lambda: seen.add(page_clock(page) or -1.0) or len(seen) >= 4, 60, "the clock to move"
    )
    # Space pauses: both clocks stop, at the same time; Space again plays on
    page.keyboard.press("Space")
    page.wait_for_selector("#replay-state[data-paused='1']")
    time.sleep(0.3)
    held = page_clock(page)
    time.sleep(0.8)
    assert held is not None and page_clock(page) == held
    assert client_clock(page) == pytest.approx(held, abs=0.002)
    page.keyboard.press("Space")
    wait_until(lambda: page_clock(page) != held, 10, "the clock to move after play")
    _watched(page)
    assert page.is_enabled("#score-buttons button[data-score='8']")
    page.wait_for_selector("#force[data-ready='1'] canvas")
    progress_before = page.text_content("#progress")
    need_before = int(page.get_attribute("#progress", "data-need") or -1)
    shot(page, "rate-score")

    # score with the keyboard; a double press stores one answer
    saves = _saves(page)
    page.keyboard.press("8")
    page.keyboard.press("8")
    assert "score 8" in _saved(page, saves)
    assert _my_counts(live, session) == (1, 0)

    # compare one pair: A left, B right, one replay
    _task(page, "compare")
    assert page.is_visible("#label-a") and page.is_visible("#label-b")
    page.wait_for_function("""() => /playbackPath=%2Fapi%2Fpairs%2F\\d+%2F\\d+%2Freplay\\.viser/
        .test(window.__handoverStation.stage.view.url)""")
    _client_took_the_item(page)
    pair = page.get_attribute("#task", "data-item")
    page.wait_for_selector("#replay-state[data-loaded='1']")
    _watched(page)
    shot(page, "rate-compare")
    saves = _saves(page)
    page.keyboard.press("ArrowRight")
    assert "B was better" in _saved(page, saves)
    assert _my_counts(live, session) == (1, 1)
    wait_until(lambda: page.text_content("#progress") != progress_before, 10, "progress")
    assert int(page.get_attribute("#progress", "data-need") or -1) < need_before

    # undo: the comparison is withdrawn and back on screen; answer it again. While the
    # station still fetches the next item it asks the rater to wait and undoes nothing
    # (its /next would replace the undone item): press again once it is idle, as a rater
    # would. Under load the fetch can outlast the first press.
    undone = "() => Number(document.getElementById('status').dataset.undone || 0) >= 1"

    def undo_taken() -> bool:
        if page.evaluate(undone):
            return True
        if "Wait until your answer is saved" in (page.text_content("#status") or ""):
            page.keyboard.press("u")
        return False

    page.keyboard.press("u")
    wait_until(undo_taken, 120, "the undo")
    assert "Undone" in page.text_content("#status")
    _task(page, "compare")
    assert page.get_attribute("#task", "data-item") == pair
    assert _my_counts(live, session) == (1, 0)
    _watched(page)
    shot(page, "rate-undone")
    saves = _saves(page)
    page.keyboard.press("ArrowLeft")
    assert "A was better" in _saved(page, saves)

    # answer until the batch is complete: a refit makes policy version 1
    deadline = time.monotonic() + 90
    while page.get_attribute("#progress", "data-policy") != "1":
        assert time.monotonic() < deadline, "no new policy version"
        if page.is_visible("#task") and page.get_attribute("#task", "data-kind"):
            saves = _saves(page)
            kind = page.get_attribute("#task", "data-kind")
            if page.get_attribute("#task", "data-gate") == "open":
                page.keyboard.press("6" if kind == "rate" else "ArrowRight")
                with contextlib.suppress(Exception):  # the item may have changed meanwhile
                    page.wait_for_function(SAVES, arg=saves, timeout=5000)
        time.sleep(0.3)
    shot(page, "rate-after-refit")
    n_scores, n_prefs = _my_counts(live, session)

    # the dashboard shows the new policy version, the plots and the answers just given
    board = new_page(admin_at=live.url)
    board.goto(f"{live.url}/ui/dashboard.html?session={session['id']}")
    board.wait_for_selector("#status[data-policy='1']")
    board.wait_for_selector("#curve canvas")
    board.wait_for_function("() => Number(document.getElementById('curve').dataset.points) >= 2")
    board.wait_for_selector("#raters canvas")
    assert board.locator("#params .chart canvas").count() >= 7
    assert board.locator("#trial-body tr").count() >= 3
    assert "Kai" in board.text_content("#raters")
    shot(board, "dashboard")

    # the export downloads and holds those answers
    with board.expect_download() as info:
        board.get_by_role("button", name="Export JSON").click()
    exported = json.loads(Path(info.value.path()).read_text())
    live_scores = [s for s in exported["scores"] if not s.get("withdrawn_at")]
    live_prefs = [p for p in exported["preferences"] if not p.get("withdrawn_at")]
    assert (len(live_scores), len(live_prefs)) == (n_scores, n_prefs)
    assert 8 in [s["score"] for s in live_scores]
    assert any(p["choice"] == "b" and p.get("withdrawn_at") for p in exported["preferences"])
    with board.expect_download() as info:
        board.get_by_role("button", name="Export CSV (zip)").click()
    assert info.value.suggested_filename == f"handover-session-{session['id']}.zip"

    # Kai leaves (the item Kai held is offered again once its hold ends) and the admin lets
    # a synthetic rater answer the next batch: the loop turns once more
    page.goto(f"{live.url}/ui/")
    deadline = time.monotonic() + 180
    while board.get_attribute("#status", "data-policy") != "2":
        assert time.monotonic() < deadline, "no policy version 2 after the synthetic rater"
        board.evaluate("document.getElementById('admin-result').textContent = ''")
        board.get_by_role("button", name="Let a synthetic rater answer").click()
        _text_has(board, "admin-result", "Synthetic rater:")
        with contextlib.suppress(Exception):
            board.wait_for_selector("#status[data-policy='2']", timeout=5000)
    shot(board, "dashboard-after-synthetic-rater")

    # the table sorts and filters and links to the trial page
    board.get_by_role("button", name=re.compile("^Score")).click()
    board.get_by_label("Filter trials").fill("done")
    board.locator("#trial-body a").first.click()
    board.wait_for_url(re.compile(r"/ui/trial\.html\?id=\d+"))
    board.wait_for_selector("#params tbody tr")
    assert board.locator("#params tbody tr").count() == 7
    assert "N/m" in board.text_content("#params")
    board.wait_for_selector("#replay-state[data-loaded='1']")
    board.wait_for_selector("#force[data-ready='1'] canvas")
    assert "score" in board.text_content("#feedback") or "better" in board.text_content("#feedback")
    assert "Kai" in board.text_content("#feedback")  # raters by name
    shot(board, "trial")
    live.pause(session)


def _client_took_the_item(page: Any) -> None:
    """Wait until viser's client shows the item on screen, and check that it does: its own
    playback bar reads the length of the item's recording as the server's view gives it."""
    page.wait_for_function("() => window.__handoverStation.stage.view.ready")
    client_s = page.evaluate("""() => parseFloat(window.__handoverStation.stage.view.iframe
        .contentDocument.querySelector('[role=slider][aria-valuemax]')
        .getAttribute('aria-valuemax'))""")
    page.wait_for_function("() => window.__handoverStation.timeline().view !== null")
    server_s = page.evaluate("() => window.__handoverStation.timeline().view.duration_s")
    assert client_s == pytest.approx(server_s, abs=1e-6)


def _trace(page: Any) -> list[tuple[float, str, str]]:
    return [tuple(e) for e in page.evaluate("window.__handoverTrace")]


def test_on_an_answer_the_next_item_plays_at_once_and_opens_once_the_server_served_it(
    live: Live, new_page: Any
) -> None:
    session = live.create_session("Ahead study")
    trials = session["config"]["n_initial_trials"]
    wait_until(
        lambda: live.get(f"/api/sessions/{session['id']}")["trial_counts"]["done"] == trials,
        120,
        "the first batch simulated",
    )  # so each item has an upcoming one
    page = new_page()
    _join(page, live, session, "Ada")
    _task(page, "rate")
    first = page.get_attribute("#task", "data-item")
    page.wait_for_selector("#replay-state[data-loaded='1']")
    _watched(page)
    # once this replay was watched, the standby loads the replay of the upcoming item
    page.wait_for_function("() => window.__handoverTrace.some(e => e[1] === 'preload')")
    saves = _saves(page)
    page.keyboard.press("7")
    assert "score 7" in _saved(page, saves)
    page.wait_for_function("() => window.__handoverTrace.some(e => e[1] === 'confirmed')")
    events = _trace(page)
    names = [e[1] for e in events]
    answered = names.index("answer")
    assert events[answered][2].startswith(f"{first},")
    # the next item went on screen from the standby before the server had served it ...
    shown = next(i for i in range(answered, len(events)) if events[i][1] == "shown")
    nxt = names.index("next", answered)
    assert shown < nxt and "standby" in events[shown][2] and "provisional" in events[shown][2]
    ahead = events[shown][2].split(" ")[0]
    assert ahead != first
    # one client for the page: the next recording was fed to it, not given a new client
    _client_took_the_item(page)
    view = "window.__handoverStation.stage.view"
    assert page.evaluate(f"{view}.starts") == 1 and page.evaluate(f"{view}.feeds") >= 1
    # ... it is the item the server then served, and its answers opened only after that
    confirmed = names.index("confirmed", answered)
    assert events[confirmed][2] == ahead == page.get_attribute("#task", "data-item")
    assert page.get_attribute("#task", "data-provisional") == "0"
    assert not any(n == "open" and d == ahead for _, n, d in events[:confirmed])
    _watched(page)
    assert any(n == "open" and d == ahead for _, n, d in _trace(page)[confirmed:])
    # and the server takes its answer (it was served long enough before)
    kind = page.get_attribute("#task", "data-kind")
    saves = _saves(page)
    page.keyboard.press("7" if kind == "rate" else "ArrowRight")
    assert "Saved" in _saved(page, saves)
    n_scores, n_prefs = _my_counts(live, session)
    assert n_scores + n_prefs == 2
    live.pause(session)


def test_a_lost_submission_is_retried_with_the_same_client_id_at_tablet_width(
    live: Live, new_page: Any
) -> None:
    session = live.create_session("Tablet study")
    page = new_page(width=820, height=1180)
    _join(page, live, session, "Tab")
    _task(page, "rate")
    page.wait_for_selector("#replay-state[data-loaded='1']")
    _watched(page)
    bodies: list[str] = []
    failures = {"left": 2}

    def flaky(route: Any) -> None:
        bodies.append(route.request.post_data or "")
        if failures["left"] > 0:
            failures["left"] -= 1
            route.abort("connectionrefused")
        else:
            route.continue_()

    page.route("**/api/trials/*/scores", flaky)
    saves = _saves(page)
    page.get_by_role("button", name=re.compile(r"^Score 4 of 10")).click()
    _text_has(page, "status", "Not saved yet")
    shot(page, "rate-retrying-tablet")
    assert "score 4" in _saved(page, saves)
    assert len(bodies) == 3
    assert len({json.loads(b)["client_id"] for b in bodies}) == 1
    assert _my_counts(live, session) == (1, 0)
    _task(page, "compare")
    shot(page, "rate-compare-tablet")
    live.pause(session)


def test_the_printed_join_link_opens_the_demo_session(
    tmp_path: Path, browser: Any, new_page: Any
) -> None:
    server = LiveServer(tmp_path, demo=True)
    server.start()
    try:
        log = server.root / "server.log"
        line = wait_until(
            lambda: next(
                (x for x in log.read_text().splitlines() if "raters join the demo session at" in x),
                None,
            ),
            30,
            "the printed join link",
        )
        link = line.rsplit(" ", 1)[1]
        assert link.startswith(f"{server.url}/ui/join.html?session=")
        page = new_page()
        page.goto(link)
        page.get_by_label("Your name").fill("Dee")
        page.get_by_role("button", name="Join and start rating").click()
        page.wait_for_url(re.compile(r"/ui/rate\.html\?session="))
        page.wait_for_selector("#session-name:has-text('Demo')")
        shot(page, "join-demo-from-printed-link")
    finally:
        server.stop()
