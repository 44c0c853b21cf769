"""app.services.watching: the answer's timing from its hold, the gate, and the export's flags."""

from __future__ import annotations

import datetime as dt

import pytest

from app.db import models
from app.services.errors import ConflictError
from app.services.holds import HoldBook
from app.services.watching import ReplayTimes, answer_flags, answer_timing, timing_flags, watch_s


def test_watch_time_is_the_later_trial_through_its_release_within_the_recording() -> None:
    a = ReplayTimes(start_s=1.0, release_s=3.0, end_s=4.0)
    b = ReplayTimes(start_s=0.5, release_s=3.5, end_s=4.2)
    assert watch_s([a]) == pytest.approx(2.3)  # release + 0.3 s − start
    assert watch_s([a, b]) == pytest.approx(3.3)  # B's release comes later on the clock
    never = ReplayTimes(start_s=1.0, release_s=None, end_s=4.0)
    assert watch_s([never]) == pytest.approx(3.0)  # no release: its whole replay
    late = ReplayTimes(start_s=0.0, release_s=3.9, end_s=4.0)
    assert watch_s([late]) == pytest.approx(4.0)  # never past the recording's end


def test_the_gate_refuses_only_a_served_item_answered_too_soon() -> None:
    clock = [0.0]
    book = HoldBook(clock=lambda: clock[0])
    book.hold(1, 7, "rate", 3, None, 60.0)
    book.set_watch(7, "rate", 3, None, 2.5, True)
    clock[0] = 2.0
    with pytest.raises(ConflictError, match=r"2\.0 s after trial 3 was served.*2\.5 s"):
        answer_timing(book.served(7, "rate", 3, None), (3,))
    clock[0] = 2.6
    assert answer_timing(book.served(7, "rate", 3, None), (3,)) == (pytest.approx(2.6), 2.5)
    assert answer_timing(book.served(7, "rate", 4, None), (4,)) == (None, None)  # not served
    book.set_watch(7, "rate", 3, None, 2.5, False)  # gate off: early answers kept, timed
    clock[0] = 0.5
    book.hold(1, 7, "rate", 3, None, 60.0)  # asking again keeps the served time
    assert answer_timing(book.served(7, "rate", 3, None), (3,)) == (pytest.approx(0.5), 2.5)


def _submission(
    i: int, rater: int, at_s: float, served: float | None, watch: float | None, kind: str = "score"
) -> models.Submission:
    t0 = dt.datetime(2026, 12, 17, tzinfo=dt.UTC)
    return models.Submission(
        id=i,
        rater_id=rater,
        client_id=str(i),
        kind=kind,
        created_at=t0 + dt.timedelta(seconds=at_s),
        served_to_answer_s=served,
        watch_s=watch,
    )


def test_flags_say_could_not_have_watched_unmeasured_and_rapid_per_rater() -> None:
    rows = [
        _submission(1, 1, 0.0, 3.0, 2.5),
        _submission(2, 1, 0.6, 0.6, 2.5),
        _submission(3, 2, 0.7, None, None),
        _submission(4, 1, 5.0, 4.4, 4.0),
        _submission(5, 1, 5.2, None, None, kind="undo"),
    ]
    flags = answer_flags(rows)
    assert set(flags) == {1, 2, 3, 4}  # an undo is not an answer
    assert [flags[i].could_have_watched for i in (1, 2, 3, 4)] == [True, False, None, True]
    assert flags[1].after_previous_s is None and flags[3].after_previous_s is None
    assert flags[2].after_previous_s == pytest.approx(0.6) and flags[2].rapid
    assert flags[4].after_previous_s == pytest.approx(4.4) and not flags[4].rapid
    assert not flags[3].rapid  # another rater's answer 0.1 s later is not this rater's


def test_a_rater_is_flagged_when_a_quarter_of_its_answers_came_before_the_replay() -> None:
    (reason,) = timing_flags(3, 10)
    assert reason.startswith("3 of its 10 answers came before")
    assert timing_flags(2, 10) == []
    assert timing_flags(5, 9) == []  # too few answers to judge
