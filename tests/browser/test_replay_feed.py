"""One viser client fed one recording after another (frontend/js/viser_feed.js), in
Chromium against a real server: the recording asked for last is the one shown, a slow
download asked for earlier never replaces it, and a recording that fails to download leaves
the client for the next one."""

from __future__ import annotations

from typing import Any

import pytest

from tests.browser.conftest import Live, wait_until

# A ViserView of the station's own module in an iframe on a page of ours.
SETUP = """async () => {
    const { ViserView, viewerUrl } = await import('/ui/js/viewer.js');
    const frame = document.createElement('iframe');
    frame.style.width = '880px'; frame.style.height = '440px';
    document.body.append(frame);
    window.__view = new ViserView(frame, null);
    window.__url = (id) => viewerUrl(`/api/trials/${id}/replay.viser`, null, 'single');
}"""
CLIENT_LENGTH = """() => parseFloat(window.__view.iframe.contentDocument
    .querySelector('[role=slider][aria-valuemax]').getAttribute('aria-valuemax'))"""


def _done_trials(live: Live, count: int) -> list[int]:
    session = live.create_session("Feed study", n_initial_trials=4, max_trials=6)
    rows = wait_until(
        lambda: (
            [t for t in live.get(f"/api/sessions/{session['id']}/trials") if t["state"] == "done"][
                :count
            ]
            if sum(t["state"] == "done" for t in live.get(f"/api/sessions/{session['id']}/trials"))
            >= count
            else None
        ),
        120,
        f"{count} trials simulated",
    )
    return [int(t["id"]) for t in rows]


def _length_s(live: Live, trial_id: int) -> float:
    return float(live.get(f"/api/trials/{trial_id}/view")["duration_s"])


def test_the_recording_asked_for_last_is_shown_and_a_slow_earlier_one_never_replaces_it(
    live: Live, new_page: Any
) -> None:
    ids = _done_trials(live, 4)
    lengths = {i: _length_s(live, i) for i in ids}
    # the last recording's length differs from the other two's, so the client's own bar
    # tells whether it shows the last one
    last = next(i for i in ids if sum(lengths[j] != lengths[i] for j in ids) >= 2)
    first, slow = [i for i in ids if lengths[i] != lengths[last]][:2]
    page = new_page()
    page.goto(f"{live.url}/ui/")
    page.evaluate(SETUP)
    page.evaluate("id => window.__view.load(window.__url(id))", first)
    page.wait_for_function("() => window.__view.ready")
    assert page.evaluate("window.__view.feed !== null")
    assert page.evaluate(CLIENT_LENGTH) == pytest.approx(lengths[first], abs=1e-6)
    # the slow trial's recording takes 3 s to decode; the last one is asked for meanwhile
    page.evaluate(
        """slowPath => {
            const feed = window.__view.feed;
            const decode = feed.decode.bind(feed);
            feed.decode = (path) => path !== slowPath ? decode(path)
                : decode(path).then((d) => new Promise((r) => setTimeout(() => r(d), 3000)));
        }""",
        f"/api/trials/{slow}/replay.viser",
    )
    page.evaluate("id => window.__view.load(window.__url(id))", slow)
    page.wait_for_timeout(300)
    page.evaluate("id => window.__view.load(window.__url(id))", last)
    page.wait_for_function("() => window.__view.ready")
    page.wait_for_timeout(4000)  # the slow decoding has finished by now
    assert page.evaluate("window.__view.duration") == pytest.approx(lengths[last], abs=1e-6)
    assert page.evaluate(CLIENT_LENGTH) == pytest.approx(lengths[last], abs=1e-6)
    assert page.evaluate("[window.__view.starts, window.__view.feeds]") == [1, 1]


def test_a_recording_that_fails_to_download_leaves_the_client_for_the_next(
    live: Live, new_page: Any
) -> None:
    first, second = _done_trials(live, 2)
    page = new_page()
    page.goto(f"{live.url}/ui/")
    page.evaluate(SETUP)
    page.evaluate("id => window.__view.load(window.__url(id))", first)
    page.wait_for_function("() => window.__view.ready")
    page.evaluate("() => window.__view.load(window.__url(987654))")  # no such trial: a 404
    page.wait_for_timeout(2000)
    assert not page.evaluate("window.__view.ready")  # the page says it did not load
    page.evaluate("id => window.__view.load(window.__url(id))", second)
    page.wait_for_function("() => window.__view.ready")
    assert page.evaluate(CLIENT_LENGTH) == pytest.approx(_length_s(live, second), abs=1e-6)
    assert page.evaluate("window.__view.starts") == 1  # the same client, fed again
