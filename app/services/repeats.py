"""Blinded repeats: an item a rater answered, asked of it again later, to measure how
consistently it answers (its self-consistency, app.learning.agreement).

With the session's `repeat_fraction` p > 0, each time a rater is about to be given an
item, it is given a repeat instead with probability p: one of its own live answers (a
score or a preference) given at least `REPEAT_AFTER_ANSWERS` answers earlier, never
repeated before, about trials still shown as done. The draw is the session generator's
("repeats", rater id, the rater's live answers, repeats and skips so far), so asking again
without answering gets the same item, and each answer or skip moves the draw on; a skipped
repeat is not asked again. A repeat is served like any other
item: nothing in /next says that it is one (blinded). Its answer is stored as a row of its
own kind with `repeat_of_id` naming the answer it repeats (app.services.feedback_record);
it is never feedback (`models.live_answer`), so a repeat never counts twice in the fit, in
a trial's raters or in agreement between raters.

Whether an answer is a repeat is known from the rater's hold (`Hold.repeat`, which never
expires: it blocks nobody), and undo asks an undone repeat (or an undone skip of one)
again as a repeat. A restart forgets holds, so an answer to a repeat served before a
restart is stored as an edit of the original answer (the original is kept, withdrawn:
nothing is lost, and the item still counts once). The station names no trial by its
number, so nothing on screen tells a repeat from a new item. Self-consistency compares a
live repeat with the live answer it repeats: one that was edited since drops out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services.protocol import session_rng
from app.services.restoring import shown_state
from app.services.session_config import SessionConfig

REPEAT_AFTER_ANSWERS = 5
"""A repeat asks about an answer at least this many of the rater's answers old, so that
the rater is not simply remembering the answer it just gave (our choice; test-retest
designs space repeats out for the same reason)."""


@dataclass(frozen=True)
class RepeatItem:
    """A repeat of answer `original_id`: the item (kind "rate" or "compare", trial_id =
    B, other_trial_id = A) as /next serves it."""

    kind: str
    trial_id: int
    other_trial_id: int | None
    original_id: int


def _shown_done(db: Session, session_id: int) -> set[int]:
    """The session's trials shown to raters as done (state done, files present)."""
    return {
        row.id
        for row in db.execute(
            select(
                models.Trial.id,
                models.Trial.state,
                models.Trial.trajectory_path.is_not(None).label("has_files"),
                models.Trial.error,
            ).where(models.Trial.session_id == session_id)
        )
        if shown_state(row.state, row.has_files, row.error) == "done"
    }


def has_live_answer(
    db: Session, rater_id: int, kind: str, trial_id: int, other_trial_id: int | None
) -> bool:
    """Whether the rater has a live answer (not a repeat) to the item (kind "rate": a
    score of trial_id; "compare": a preference with A = other_trial_id, B = trial_id)."""
    score, pref = models.Score, models.Preference
    if kind == "rate":
        query = select(score.id).where(
            score.rater_id == rater_id, score.trial_id == trial_id, models.live_answer(score)
        )
    else:
        query = select(pref.id).where(
            pref.rater_id == rater_id,
            pref.trial_a_id == other_trial_id,
            pref.trial_b_id == trial_id,
            models.live_answer(pref),
        )
    return db.scalar(query.limit(1)) is not None


def _answers(db: Session, rater_id: int) -> tuple[list[RepeatItem], set[tuple[str, int]], int]:
    """The rater's live answers in the order given, as the items that would repeat them;
    the answers repeated before (live or not, or skipped when asked again: a live skip of
    an answered item), as (item kind, answer id); and the number of its live answers, live
    repeats and live skips (the draw's counter, which every answer and skip moves on)."""
    given: list[tuple[int, RepeatItem]] = []  # (submission id, item)
    repeated: set[tuple[str, int]] = set()
    n_live = 0
    score, pref = models.Score, models.Preference
    for row in db.execute(
        select(
            score.id, score.submission_id, score.trial_id, score.repeat_of_id, score.withdrawn_at
        ).where(score.rater_id == rater_id)
    ):
        if row.repeat_of_id is not None:
            repeated.add(("rate", row.repeat_of_id))
        elif row.withdrawn_at is None:
            given.append((row.submission_id, RepeatItem("rate", row.trial_id, None, row.id)))
        n_live += row.withdrawn_at is None
    for pref_row in db.execute(
        select(
            pref.id,
            pref.submission_id,
            pref.trial_a_id,
            pref.trial_b_id,
            pref.repeat_of_id,
            pref.withdrawn_at,
        ).where(pref.rater_id == rater_id)
    ):
        if pref_row.repeat_of_id is not None:
            repeated.add(("compare", pref_row.repeat_of_id))
        elif pref_row.withdrawn_at is None:
            item = RepeatItem("compare", pref_row.trial_b_id, pref_row.trial_a_id, pref_row.id)
            given.append((pref_row.submission_id, item))
        n_live += pref_row.withdrawn_at is None
    given.sort(key=lambda entry: entry[0])
    answers = [item for _, item in given]
    by_item = {(a.kind, a.trial_id, a.other_trial_id): a for a in answers}
    for trial_id, other in db.execute(
        select(models.Skip.trial_id, models.Skip.other_trial_id).where(
            models.Skip.rater_id == rater_id, models.Skip.withdrawn_at.is_(None)
        )
    ):
        n_live += 1
        skipped = by_item.get(
            ("rate", trial_id, None) if other is None else ("compare", trial_id, other)
        )
        if skipped is not None:  # a skipped repeat: not asked again
            repeated.add((skipped.kind, skipped.original_id))
    return answers, repeated, n_live


@dataclass(frozen=True)
class RepeatPlan:
    """What /next serves with repeats on: `now`, the repeat to give the rater instead of
    its next item (None: the item itself); `after`, the repeat that comes once the rater
    answers what it is served now (None: the item after it), for the `upcoming` hint, so
    that the station shows a repeat as smoothly as any item (a hint that turned out wrong
    would swap items on screen and give a repeat away)."""

    now: RepeatItem | None
    after: RepeatItem | None


NO_REPEATS = RepeatPlan(None, None)


def _draw(
    config: SessionConfig,
    rater_id: int,
    answers: list[RepeatItem],
    repeated: set[tuple[str, int]],
    n_live: int,
    done: Callable[[], set[int]],
) -> RepeatItem | None:
    """The repeat drawn at the rater's `n_live`-th answer (module docstring), or None."""
    rng = session_rng(config, "repeats", rater_id, n_live)
    if rng.random() >= config.repeat_fraction:
        return None
    # old enough: at least REPEAT_AFTER_ANSWERS of the rater's answers came after it
    old_enough = answers[: max(0, len(answers) - REPEAT_AFTER_ANSWERS)]
    candidates = [a for a in old_enough if (a.kind, a.original_id) not in repeated]
    if candidates:
        shown = done()
        candidates = [
            a
            for a in candidates
            if a.trial_id in shown and (a.other_trial_id is None or a.other_trial_id in shown)
        ]
    if not candidates:
        return None
    return candidates[int(rng.integers(len(candidates)))]


def plan(
    db: Session,
    config: SessionConfig,
    session_id: int,
    rater_id: int,
    *,
    serving: tuple[str, int, int | None] | None = None,
    serving_repeat: bool = False,
) -> RepeatPlan:
    """The repeats of the rater's next two items (`RepeatPlan`). `serving`: the item the
    rater already holds and is served again (kind, trial_id, other_trial_id), a repeat if
    `serving_repeat`; `now` is then None. `original_id` is the score's id for "rate", the
    preference's for "compare"."""
    if config.repeat_fraction <= 0.0:
        return NO_REPEATS
    answers, repeated, n_live = _answers(db, rater_id)
    cached: list[set[int]] = []

    def done() -> set[int]:
        if not cached:
            cached.append(_shown_done(db, session_id))
        return cached[0]

    now = None if serving is not None else _draw(config, rater_id, answers, repeated, n_live, done)
    current = now
    if serving is not None and serving_repeat:
        kind, trial_id, other = serving
        current = next(
            (
                a
                for a in answers
                if (a.kind, a.trial_id, a.other_trial_id) == (kind, trial_id, other)
            ),
            None,
        )
    if current is not None:  # answering a repeat: its original is repeated from then on
        after = _draw(
            config,
            rater_id,
            answers,
            repeated | {(current.kind, current.original_id)},
            n_live + 1,
            done,
        )
    else:  # answering an ordinary item: one answer more, the newest (not yet old enough)
        newest = RepeatItem("rate", -1, None, -1)  # a placeholder: never a candidate
        after = _draw(config, rater_id, [*answers, newest], repeated, n_live + 1, done)
    return RepeatPlan(now, after)
