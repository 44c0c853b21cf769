"""`handover bench station`: the rating station in Chromium, from an answer to the next replay.

For each number of raters (1, and 8 at once), a fresh `handover serve` on loopback holds a
session of simulated trials with the watch gate on, overlap on and every rater wanted on
every trial (so every rater always has an item). Each rater is a page of Debian's headless
Chromium (Playwright) that joins by the join page and answers every item DECIDE_S after its
answers open, i.e. after the replay played through the release once and a second to decide:
a quick rater who watches each replay once.

Figures, per number of raters:
- answer to playing: from the key press of an answer (the key event's own time, so a busy
  page's delay in handling it counts) to the next item's replay playing on the page's clock
  (the station records it, `window.__handoverTimings`): median, p90, max (ms);
- the answers per minute each rater sustained (median over raters);
- refused: answers the server refused (none is expected: the page's gate is stricter than
  the server's); stalls: key presses after which the item did not change within 20 s.
- client starts: viser clients the pages started (one a page when every later recording
  was fed to the running client, frontend/js/viser_feed.js);
- watch: the median time from an item on screen to its answers opening (loading included);
  open->answer: from the answers opening to the key press (DECIDE_S plus this benchmark's
  polling of a busy page), both from the station's trace (`window.__handoverTrace`).

All pages share the machine's 2 cores with the server and its trial processes, and
Chromium renders WebGL in software here, so 8 pages measure a loaded machine more than the
server: each page renders its replay in software on the same 2 cores, where each rater
would have a machine of their own. `api_raters` adds raters that answer through the API
at a watching rater's pace instead (each asks /next, downloads the item's view and
recording as a page does, so pairs get built, waits the server's watch time and DECIDE_S,
and answers): one page among them measures what a rater sees while the server serves
many.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from bench.live_server import ADMIN, LiveServer

CHROMIUM = Path("/usr/bin/chromium")
DECIDE_S = 1.0  # a rater's time to decide once the answers open (ours: a modelled rater)
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--disable-renderer-backgrounding",
    "--disable-background-timer-throttling",
    "--disable-backgrounding-occluded-windows",
]


def _session(http: httpx.Client, raters: int, trials: int) -> dict[str, Any]:
    r = http.post(
        "/api/sessions",
        headers=ADMIN,
        json={
            "name": f"station-{raters}",
            "config": {
                "n_initial_trials": trials,
                "max_trials": trials,
                "overlap": True,
                "raters_per_trial": raters,
                "watch_gate": True,
            },
        },
    )
    r.raise_for_status()
    session: dict[str, Any] = r.json()
    deadline = time.monotonic() + 60 + 10 * trials
    while (
        http.get(f"/api/sessions/{session['id']}", headers=ADMIN).json()["trial_counts"]["done"]
        < trials
    ):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the {trials} trials were not simulated in time")
        time.sleep(0.5)
    return session


def _api_rater(url: str, session: dict[str, Any], k: int, stop: threading.Event) -> int:
    """One rater through the API until `stop`: /next, the item's view and recording, the
    server's watch time plus DECIDE_S, the answer. Returns the answers it gave."""
    answers = 0
    with httpx.Client(base_url=url, timeout=60) as http:
        joined = http.post(
            f"/api/sessions/{session['id']}/raters",
            json={"name": f"api-rater-{k}", "join_code": session["join_code"]},
        )
        joined.raise_for_status()
        auth = {"Authorization": f"Bearer {joined.json()['token']}"}
        while not stop.is_set():
            item = http.get(f"/api/sessions/{session['id']}/next", headers=auth).json()
            if item["kind"] not in ("rate", "compare"):
                stop.wait(1.0)
                continue
            compare = item["kind"] == "compare"
            http.get(item["replay_url"] if compare else item["trial"]["replay_url"])
            if item.get("view_url"):
                http.get(item["view_url"], headers=auth)
            stop.wait(float(item.get("watch_s") or 0.0) + DECIDE_S)
            if stop.is_set():
                break
            body: dict[str, Any]
            if not compare:
                path, body = f"/api/trials/{item['trial']['id']}/scores", {"score": 6}
            else:
                path = f"/api/sessions/{session['id']}/preferences"
                body = {
                    "trial_a": item["trial_a"]["id"],
                    "trial_b": item["trial_b"]["id"],
                    "choice": "b",
                }
            r = http.post(path, headers=auth, json={**body, "client_id": f"api{k}-{answers}"})
            answers += int(r.status_code in (200, 201))
    return answers


def _run(
    browser: Any, url: str, session: dict[str, Any], raters: int, items: int, api_raters: int = 0
) -> dict[str, Any]:
    stop = threading.Event()
    api_answers = [0] * api_raters

    def scripted(k: int) -> None:
        api_answers[k] = _api_rater(url, session, k, stop)

    threads = [threading.Thread(target=scripted, args=(k,), daemon=True) for k in range(api_raters)]
    for thread in threads:
        thread.start()
    try:
        return {
            **_run_pages(browser, url, session, raters, items),
            "api_raters": api_raters,
            "api_answers": api_answers,
        }
    finally:
        stop.set()
        for thread in threads:
            thread.join(timeout=90)


def _run_pages(
    browser: Any, url: str, session: dict[str, Any], raters: int, items: int
) -> dict[str, Any]:
    pages = []
    for k in range(raters):
        context = browser.new_context(viewport={"width": 1280, "height": 800})
        page = context.new_page()
        page.set_default_timeout(60_000)
        page.goto(f"{url}/ui/join.html?session={session['id']}&code={session['join_code']}")
        page.get_by_label("Your name").fill(f"rater-{k}")
        page.get_by_role("button", name="Join and start rating").click()
        page.wait_for_url("**/ui/rate.html*")
        page.wait_for_selector("#task:not([hidden])")
        pages.append(page)
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    answered = [0] * raters
    opened: list[float | None] = [None] * raters  # when each page's answers opened
    stalls = 0
    answer_times: list[list[float]] = [[] for _ in range(raters)]
    deadline = time.monotonic() + 30 + items * raters * 8
    while min(answered) < items and time.monotonic() < deadline:
        for k, page in enumerate(pages):
            if answered[k] >= items:
                continue
            state = page.evaluate("""() => {
                const t = document.getElementById('task');
                return t.hidden ? null : [t.dataset.gate, t.dataset.kind, t.dataset.item]; }""")
            if state is None or state[0] != "open":
                opened[k] = None
                continue
            since = opened[k]
            if since is None:
                opened[k] = since = time.monotonic()
            if time.monotonic() - since < DECIDE_S:
                continue
            opened[k] = None
            page.keyboard.press("7" if state[1] == "rate" else "ArrowRight")
            try:  # polled, not per animation frame: a loaded page draws few frames
                page.wait_for_function(
                    "item => document.getElementById('task').dataset.item "
                    "!== item || document.getElementById('task').hidden",
                    arg=state[2],
                    polling=100,
                    timeout=20_000,
                )
            except PlaywrightTimeout:
                stalls += 1
                continue
            answered[k] += 1
            answer_times[k].append(time.monotonic())
        time.sleep(0.02)
    waits_ms = [float(v) for page in pages for v in page.evaluate("window.__handoverTimings")]
    watch_ms: list[float] = []
    decide_ms: list[float] = []
    for page in pages:
        w, d = _phases(page.evaluate("window.__handoverTrace"))
        watch_ms += w
        decide_ms += d
    refused = sum(int("Not saved" in (page.text_content("#status") or "")) for page in pages)
    # viser clients started (one per page when every later recording was fed to it)
    starts = sum(int(page.evaluate("window.__handoverStation.stage.view.starts")) for page in pages)
    for page in pages:
        page.context.close()
    rates = [60.0 * (len(t) - 1) / (t[-1] - t[0]) for t in answer_times if len(t) >= 2]
    return {
        "raters": raters,
        "answers": sum(answered),
        "answer_to_playing": {
            "n": len(waits_ms),
            "median_ms": float(np.median(waits_ms)) if waits_ms else None,
            "p90_ms": float(np.percentile(waits_ms, 90)) if waits_ms else None,
            "max_ms": max(waits_ms) if waits_ms else None,
        },
        "answers_per_minute_median": statistics.median(rates) if rates else None,
        "refused": refused,
        "stalls": stalls,
        "client_starts": starts,
        "watch_median_ms": float(np.median(watch_ms)) if watch_ms else None,
        "open_to_answer_median_ms": float(np.median(decide_ms)) if decide_ms else None,
    }


def _phases(trace: list[list[Any]]) -> tuple[list[float], list[float]]:
    """From a station's trace ([ms, what, detail], `window.__handoverTrace`): each item's
    watch (shown until its answers opened, loading included) and the time from the answers
    opening to the answer (the modelled decision plus this benchmark's polling)."""
    watch: list[float] = []
    decide: list[float] = []
    shown = opened = None
    for t_ms, what, _ in trace:
        if what == "shown":
            shown, opened = float(t_ms), None
        elif what == "open" and shown is not None:
            opened = float(t_ms)
            watch.append(opened - shown)
        elif what == "answer" and opened is not None:
            decide.append(float(t_ms) - opened)
            opened = None
    return watch, decide


def run_benchmark(
    raters: tuple[int, ...] = (1, 8), items: int = 11, workers: int = 2, api_raters: int = 0
) -> dict[str, Any]:
    """Each number of raters (pages) on a fresh server, with `api_raters` more answering
    through the API meanwhile; `items` answers per page."""
    if not CHROMIUM.is_file():
        raise RuntimeError(
            "bench station needs Debian's Chromium (/usr/bin/chromium): "
            "apt-get install chromium, as .ci/run does"
        )
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise RuntimeError(
            "bench station needs the Python package playwright (pip install -e '.[test]')"
        ) from exc
    trials = (items + 2) // 2  # a rater's items: one score, then a comparison and a score each
    results = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_FLAGS
        )
        try:
            for n in raters:
                with tempfile.TemporaryDirectory(prefix="handover-station-") as root:
                    server = LiveServer(Path(root), workers=workers)
                    server.start()
                    try:
                        with httpx.Client(base_url=server.url, timeout=30) as http:
                            session = _session(http, n + api_raters, trials)
                        results.append(_run(browser, server.url, session, n, items, api_raters))
                        print(
                            format_table({"items_per_rater": items, "runs": results[-1:]}),
                            file=sys.stderr,
                            flush=True,
                        )
                    finally:
                        server.stop()
        finally:
            browser.close()
    return {"items_per_rater": items, "runs": results}


def format_table(figures: dict[str, Any]) -> str:
    def ms(value: float | None) -> str:
        return "-" if value is None else f"{value:.0f}"

    lines = [
        f"rating station in Chromium, {figures['items_per_rater']} answers a rater, "
        f"each {DECIDE_S:.0f} s after the replay played through the release",
        "pages  api raters  answers  answer->playing median / p90 / max (ms)  answers/min"
        "  refused  stalls  starts  watch (ms)  open->answer (ms)  api answers",
    ]
    for run in figures["runs"]:
        w = run["answer_to_playing"]
        rate = run["answers_per_minute_median"]
        lines.append(
            f"{run['raters']:>5}  {run.get('api_raters', 0):>10}  {run['answers']:>7}  "
            f"{ms(w['median_ms']):>14} / {ms(w['p90_ms'])} / {ms(w['max_ms'])}"
            f"{'':>12}{'-' if rate is None else f'{rate:.1f}':>8}  {run['refused']:>7}"
            f"  {run['stalls']:>6}  {run.get('client_starts', '-'):>6}"
            f"  {ms(run['watch_median_ms']):>10}"
            f"  {ms(run['open_to_answer_median_ms']):>17}  {sum(run.get('api_answers', [])):>11}"
        )
    return "\n".join(lines)
