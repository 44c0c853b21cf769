"""HoldBook: one hold per rater, expiry on the book's clock, release only of the answered
trial, and the trials other raters of the same session hold."""

from __future__ import annotations

import pytest

from app.services.holds import HoldBook


def _book() -> tuple[HoldBook, list[float]]:
    clock = [100.0]
    return HoldBook(clock=lambda: clock[0]), clock


def test_a_hold_lasts_its_seconds_and_a_new_one_replaces_the_raters_old_one() -> None:
    book, clock = _book()
    book.hold(1, 7, "rate", 11, None, 30.0)
    clock[0] += 29.9
    held = book.held_by(7)
    assert held is not None and (held.kind, held.trial_id) == ("rate", 11)
    book.hold(1, 7, "compare", 12, 11, 30.0)
    held = book.held_by(7)
    assert held is not None and (held.trial_id, held.other_trial_id) == (12, 11)
    clock[0] += 30.1
    assert book.held_by(7) is None


def test_release_drops_the_hold_only_when_it_is_on_an_answered_trial() -> None:
    book, _ = _book()
    book.hold(1, 7, "compare", 12, 11, 30.0)
    book.release(7, 13, None)
    assert book.held_by(7) is not None
    book.release(8, 12)  # another rater's answer leaves 7's hold alone
    assert book.held_by(7) is not None
    book.release(7, 11, 12)
    assert book.held_by(7) is None


def test_other_raters_holds_are_per_session_and_exclude_the_asking_rater() -> None:
    book, clock = _book()
    book.hold(1, 7, "rate", 11, None, 30.0)
    book.hold(1, 8, "compare", 12, 11, 60.0)
    book.hold(2, 9, "rate", 21, None, 30.0)
    assert book.trials_held_by_others(1, 7) == {12}
    assert book.trials_held_by_others(1, 99) == {11, 12}
    assert book.trials_held_by_others(2, 7) == {21}
    clock[0] += 45.0
    assert book.trials_held_by_others(1, 99) == {12}


def test_a_hold_needs_positive_seconds() -> None:
    book, _ = _book()
    with pytest.raises(ValueError, match="seconds must be positive"):
        book.hold(1, 7, "rate", 11, None, 0.0)


def test_served_time_survives_asking_again_and_is_reset_by_another_item() -> None:
    book, clock = _book()
    book.hold(1, 7, "compare", 12, 11, 30.0)
    clock[0] += 2.0
    book.hold(1, 7, "compare", 12, 11, 30.0)  # the rater asked again: same item
    clock[0] += 1.5
    assert book.served_s_ago(7, "compare", 12, 11) == pytest.approx(3.5)
    assert book.served_s_ago(7, "compare", 11, 12) is None  # not the item served
    assert book.served_s_ago(7, "rate", 12, None) is None
    assert book.served_s_ago(8, "compare", 12, 11) is None
    book.hold(1, 7, "rate", 12, None, 30.0)  # another item: served now
    clock[0] += 0.5
    assert book.served_s_ago(7, "rate", 12, None) == pytest.approx(0.5)
    clock[0] += 30.0  # expired: not served any more
    assert book.served_s_ago(7, "rate", 12, None) is None
    book.hold(1, 7, "rate", 12, None, 30.0)  # an expired hold's time is not kept
    assert book.served_s_ago(7, "rate", 12, None) == pytest.approx(0.0)


def test_a_repeats_hold_outlasts_its_seconds_blocks_nobody_and_yields_to_a_new_hold() -> None:
    """A blinded repeat's answer after a long look must still be stored as a repeat (an
    expired hold would make it an edit of the original answer)."""
    book, clock = _book()
    book.hold(1, 7, "rate", 11, None, 30.0, repeat=True)
    book.hold(1, 8, "rate", 12, None, 30.0)
    clock[0] += 600.0
    served = book.served(7, "rate", 11, None)
    assert served is not None and served[1].repeat and served[0] == pytest.approx(600.0)
    assert book.held_by(8) is None  # an ordinary hold expires
    assert book.trials_held_by_others(1, 9) == set()  # nobody waits for a repeat's trial
    book.hold(1, 7, "compare", 13, 12, 30.0)
    held = book.held_by(7)
    assert held is not None and not held.repeat and held.trial_id == 13
