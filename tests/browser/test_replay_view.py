"""What the rater sees: a person framed at contact, the station's layout on common screens,
and two raters who never judge the same trial (Chromium against a real server)."""

from __future__ import annotations

import colorsys
import io
import json
import re
import time
from typing import Any

import numpy as np
import pytest
from PIL import Image

from sim.replay import FIGURE_RGB
from tests.browser.conftest import Live, shot, wait_until
from tests.browser.test_station import _join, _task, _watched

FIGURE_HUE = colorsys.rgb_to_hsv(*(c / 255 for c in FIGURE_RGB))[0]


def figure_mask(png: bytes) -> np.ndarray:
    """(h, w) True where a pixel has the figure's clothing hue (shading changes its value and
    saturation, not its hue; nothing else in the scene is purple)."""
    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float64) / 255.0
    top, low = rgb.max(axis=2), rgb.min(axis=2)
    chroma = top - low
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        hue = (
            np.where(
                top == r,
                ((g - b) / chroma) % 6,
                np.where(top == g, (b - r) / chroma + 2, (r - g) / chroma + 4),
            )
            / 6.0
        )
    near = np.abs((hue - FIGURE_HUE + 0.5) % 1.0 - 0.5) < 0.05
    return np.asarray(near & (chroma > 0.2) & (top > 0.15))


def height_fraction(mask: np.ndarray) -> float:
    """The share of the view's height spanned by the masked pixels (0 when there are none)."""
    rows = np.flatnonzero(mask.sum(axis=1) >= 2)
    return 0.0 if rows.size == 0 else float(rows[-1] - rows[0] + 1) / mask.shape[0]


def _served(page: Any) -> None:
    """Wait until the item on screen is the one the server served and its replay is loaded
    (an item shown ahead of its serving is replaced if the server serves another one)."""
    page.wait_for_selector("#task[data-provisional='0']", timeout=60_000)
    page.wait_for_selector("#replay-state[data-loaded='1']", timeout=60_000)


PAUSE_AT = """t => { const c = window.__handoverStation.clock; c.playing = false; c.jump(t);
    return c.duration !== null && Math.abs(c.time - t) < 0.01; }"""


def _at(page: Any, t_s: float) -> bytes:
    """Pause the replay at recording time t_s and return a screenshot of the replay box."""
    # asked again on every poll: a clock on a view still loading ignores a jump
    wait_until(lambda: page.evaluate(PAUSE_AT, t_s), 30, "the replay paused at the asked time")
    wait_until(
        lambda: abs(float(page.get_attribute("#replay-state", "data-time") or -1) - t_s) < 0.01,
        30,
        "the page showing the asked time",
    )
    time.sleep(0.6)  # software WebGL: a few frames to draw it
    png: bytes = page.locator("#replay").screenshot(timeout=120_000)
    return png


def _events(page: Any) -> dict[str, float]:
    events = page.evaluate("window.__handoverStation.timeline().events")
    return {e["text"]: e["t"] for e in events}


def test_a_person_is_in_every_replay_framed_close_at_contact(live: Live, new_page: Any) -> None:
    session = live.create_session("Framing study")
    page = new_page()
    _join(page, live, session, "Fay")
    _task(page, "rate")
    _served(page)
    wait_until(lambda: "contact" in _events(page), 20, "the events on the timeline")
    assert page.locator("#track .mark.contact").count() == 1
    assert page.locator("#track .mark.release").count() <= 1
    contact = _events(page)["contact"]
    png = _at(page, contact)
    (shot_dir := shot(page, "rate-single-at-contact")).with_name("replay-single.png").write_bytes(
        png
    )
    mask = figure_mask(png)
    # the person's clothes are in view, and the person fills most of its height at contact
    assert mask.mean() > 0.03, f"only {mask.mean():.3f} of the view shows the person"
    assert height_fraction(mask) > 0.5
    # no 3D text: the event shows on the page, briefly
    assert page.locator("#event-flash").count() == 1
    assert shot_dir.is_file()

    # a comparison frames both: A's person on the left half, B's on the right, each a third
    # of the view's height at its own contact
    page.evaluate("window.__handoverStation.clock.playing = true")
    _watched(page)
    page.keyboard.press("7")
    _task(page, "compare")
    _served(page)
    wait_until(lambda: {"contact A", "contact B"} <= set(_events(page)), 20, "both contacts")
    events = _events(page)
    for label, half in (("A", 0), ("B", 1)):
        png = _at(page, events[f"contact {label}"])
        mask = figure_mask(png)
        width = mask.shape[1]
        mine = mask[:, half * width // 2 : (half + 1) * width // 2]
        other = mask[:, (1 - half) * width // 2 : (2 - half) * width // 2]
        assert height_fraction(mine) >= 1 / 3, f"{label}'s person is too small"
        assert mine.mean() > 0.01 and other.mean() > 0.005  # both people in view
        shot(page, f"rate-compare-at-contact-{label}").with_name(
            f"replay-compare-{label}.png"
        ).write_bytes(png)
    live.pause(session)


LAYOUT = ["#replay", "#timeline", "#task-title", "#force", "#status", "#skip"]


@pytest.mark.parametrize(("width", "height"), [(1280, 800), (1440, 900)])
def test_the_station_fits_the_screen_without_scrolling(
    live: Live, new_page: Any, width: int, height: int
) -> None:
    session = live.create_session(f"Layout {width}")
    page = new_page(width=width, height=height)
    _join(page, live, session, "Lou")
    _task(page, "rate")
    page.wait_for_selector("#force[data-ready='1'] canvas")
    for selector in [*LAYOUT, "#score-buttons button[data-score='10']"]:
        box = page.locator(selector).bounding_box()
        assert box is not None, selector
        assert box["x"] >= 0 and box["y"] >= 0, selector
        assert box["x"] + box["width"] <= width and box["y"] + box["height"] <= height, (
            f"{selector} ends at ({box['x'] + box['width']:.0f}, "
            f"{box['y'] + box['height']:.0f}) outside {width}x{height}"
        )
    assert page.evaluate("document.documentElement.scrollHeight") <= height
    assert page.evaluate("document.documentElement.scrollWidth") <= width
    shot(page, f"rate-layout-{width}x{height}")
    live.pause(session)


def test_at_800_px_the_station_stacks(live: Live, new_page: Any) -> None:
    session = live.create_session("Layout 800")
    page = new_page(width=800, height=1000)
    _join(page, live, session, "Sam")
    _task(page, "rate")
    replay = page.locator("#replay").bounding_box()
    task = page.locator("#task").bounding_box()
    assert replay is not None and task is not None
    assert task["y"] >= replay["y"] + replay["height"]  # the question below the replay
    force = page.locator("#force").bounding_box()
    assert force is not None and force["y"] >= task["y"] + task["height"]  # the plot last
    ten = page.locator("#score-buttons button[data-score='10']").bounding_box()
    assert ten is not None and ten["y"] + ten["height"] <= 1000  # the answers in view
    assert replay["width"] >= 700
    assert page.evaluate("document.documentElement.scrollWidth") <= 800
    shot(page, "rate-layout-800")
    live.pause(session)


def test_two_raters_never_judge_the_same_trial(live: Live, new_page: Any) -> None:
    session = live.create_session("Two raters", raters_per_trial=1, overlap=False, max_trials=3)
    pages = [new_page(), new_page()]
    for page, name in zip(pages, ("Ana", "Ben"), strict=True):
        _join(page, live, session, name)
    sid = session["id"]
    wait_until(
        lambda: live.get(f"/api/sessions/{sid}")["trial_counts"]["done"] == 3,
        120,
        "the trials to be simulated",
    )
    deadline = time.monotonic() + 300  # software WebGL under a loaded CI machine is slow
    while live.get(f"/api/sessions/{sid}")["progress"]["batch_need_feedback"] > 0:
        assert time.monotonic() < deadline, "the batch did not get its feedback"
        for page in pages:
            if page.get_attribute("#task", "data-gate") == "open" and page.is_visible("#task"):
                kind = page.get_attribute("#task", "data-kind")
                page.keyboard.press("5" if kind == "rate" else "ArrowLeft")
        time.sleep(0.3)
    data = live.get(f"/api/sessions/{sid}/export")
    for page, name in zip(pages, ("two-raters-ana", "two-raters-ben"), strict=True):
        shot(page, name)
    judged: dict[int, set[int]] = {}
    for s in data["scores"]:
        judged.setdefault(s["trial_id"], set()).add(s["rater_id"])
    for p in data["preferences"]:  # a comparison is feedback on its new (B) trial
        judged.setdefault(p["trial_b_id"], set()).add(p["rater_id"])
    assert len(judged) == 3 and all(len(raters) == 1 for raters in judged.values()), judged
    assert len({r for raters in judged.values() for r in raters}) == 2  # both raters judged
    assert not any("Not saved" in (page.text_content("#status") or "") for page in pages)
    # every answer was given after its replay could have been watched
    answers = data["scores"] + data["preferences"]
    assert answers and all(a["could_have_watched"] for a in answers), json.dumps(answers)
    assert re.fullmatch(r"\d+", str(sid))
