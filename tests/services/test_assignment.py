"""Assignment with overlap off: each trial's items go to exactly `raters_per_trial` raters.

A preference counts for its B trial only (app.services.tasks, module docstring): comparing
trial 73 against 72 (A = 72, B = 73) does not make a rater one of 72's raters, so it is not
then asked to score 72. Trials are marked done directly in the database and the holds are
released as the server releases them after an answer's commit.
"""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services import feedback, sessions, tasks
from app.services.batches import batch_progress
from app.services.feedback_counts import FeedbackCount, batch_feedback_counts
from app.services.holds import HoldBook
from app.services.session_config import SessionConfig
from tests.factories import mark_done, trial_ids


def _session_done(db: Session, **config: object) -> tuple[models.LearningSession, list[int]]:
    """A one-batch session of 6 trials, all done; the trial ids in order."""
    cfg = SessionConfig.model_validate(
        {"n_initial_trials": 6, "batch_size": 2, "max_trials": 8, "overlap": False, **config}
    )
    session = sessions.create_session(db, name="assign", config=cfg)
    ids = trial_ids(db, session.id)[:6]
    mark_done(db, ids)
    return session, ids


def _next(
    db: Session, holds: HoldBook, session: models.LearningSession, rater: models.Rater
) -> tasks.Item | tasks.Wait:
    return tasks.next_item(
        db, holds=holds, session=session, rater=rater, hold_seconds=60.0, refitting=False
    )


def _answer(
    db: Session, holds: HoldBook, rater: models.Rater, item: tasks.Item, client_id: str
) -> None:
    """Answer informatively (a score, or "b"), then release the hold as the server does."""
    if item.kind == "rate":
        feedback.record_score(db, rater=rater, trial_id=item.trial_id, score=6, client_id=client_id)
    else:
        assert item.other_trial_id is not None
        feedback.record_preference(
            db,
            rater=rater,
            trial_a=item.other_trial_id,
            trial_b=item.trial_id,
            choice="b",
            client_id=client_id,
        )
    holds.release(rater.id, item.trial_id, item.other_trial_id)


def _raters_of_each_trial(db: Session, trial_ids: list[int]) -> dict[int, set[int]]:
    """trial -> every rater with any live answer on it: a score, or a preference (any
    choice) with the trial as B."""
    found: dict[int, set[int]] = {t: set() for t in trial_ids}
    for trial_id, rater_id in db.execute(
        select(models.Score.trial_id, models.Score.rater_id).where(
            models.Score.withdrawn_at.is_(None)
        )
    ):
        found.setdefault(trial_id, set()).add(rater_id)
    for trial_id, rater_id in db.execute(
        select(models.Preference.trial_b_id, models.Preference.rater_id).where(
            models.Preference.withdrawn_at.is_(None)
        )
    ):
        found.setdefault(trial_id, set()).add(rater_id)
    return {t: found[t] for t in trial_ids}


def test_comparing_73_against_72_does_not_make_a_second_scorer_of_72(db: Session) -> None:
    """The rater's report: overlap off, 1 rater a trial; the first rater scored 72, the
    second compared 72 with 73 and was then asked to score 72 too."""
    holds = HoldBook()
    session, ids = _session_done(db, raters_per_trial=1)
    t71, t72, t73, t74, t75 = ids[:5]
    first, _ = sessions.add_rater(db, session=session, name="first")
    second, _ = sessions.add_rater(db, session=session, name="second")

    assert _next(db, holds, session, first) == tasks.Item("rate", t71)
    _answer(db, holds, first, tasks.Item("rate", t71), "f1")
    assert _next(db, holds, session, first) == tasks.Item("compare", t72, t71)
    # the second rater: 71 has its rater, 72 is held by the first: 73, against 72
    assert _next(db, holds, session, second) == tasks.Item("compare", t73, t72)
    _answer(db, holds, first, tasks.Item("compare", t72, t71), "f2")
    assert _next(db, holds, session, first) == tasks.Item("rate", t72)
    _answer(db, holds, second, tasks.Item("compare", t73, t72), "s1")
    # the second rater is 73's rater, not 72's: 72's score stays with the first rater
    assert _next(db, holds, session, second) == tasks.Item("rate", t73)
    _answer(db, holds, first, tasks.Item("rate", t72), "f3")
    assert _next(db, holds, session, first) == tasks.Item("compare", t74, t73)
    _answer(db, holds, second, tasks.Item("rate", t73), "s2")
    after = _next(db, holds, session, second)  # was: "rate 72", a duplicate judgement
    assert after != tasks.Item("rate", t72)
    assert after == tasks.Item("compare", t75, t74)  # 74 is the first rater's
    counts = batch_feedback_counts(db, session.id, 0)
    assert {t: counts[t].n_raters for t in (t71, t72, t73)} == {t71: 1, t72: 1, t73: 1}
    assert _raters_of_each_trial(db, [t71, t72, t73]) == {
        t71: {first.id},
        t72: {first.id},
        t73: {second.id},
    }


def test_a_trial_another_rater_holds_is_not_given_to_the_rater_who_used_it_as_a(
    db: Session,
) -> None:
    """k = 2: the second rater compared 73 against 72 while the first held 72's score; it
    may become 72's second rater, but only once nobody holds 72, and then with 72's own
    comparison first (it has not judged 72 itself yet)."""
    holds = HoldBook()
    session, ids = _session_done(db, raters_per_trial=2)
    t71, t72, t73 = ids[:3]
    first, _ = sessions.add_rater(db, session=session, name="first")
    second, _ = sessions.add_rater(db, session=session, name="second")
    for n, item in enumerate((tasks.Item("rate", t71), tasks.Item("compare", t72, t71))):
        assert _next(db, holds, session, first) == item
        _answer(db, holds, first, item, f"f{n}")
    assert _next(db, holds, session, first) == tasks.Item("rate", t72)  # held by the first
    assert _next(db, holds, session, second) == tasks.Item("rate", t71)
    _answer(db, holds, second, tasks.Item("rate", t71), "s0")
    assert _next(db, holds, session, second) == tasks.Item("compare", t73, t72)
    _answer(db, holds, second, tasks.Item("compare", t73, t72), "s1")
    assert batch_feedback_counts(db, session.id, 0)[t72].n_raters == 1
    assert _next(db, holds, session, second) == tasks.Item("rate", t73)  # 72 is held
    _answer(db, holds, first, tasks.Item("rate", t72), "f2")
    _answer(db, holds, second, tasks.Item("rate", t73), "s2")
    assert _next(db, holds, session, second) == tasks.Item("compare", t72, t71)


@pytest.mark.parametrize(
    ("k", "n_raters", "seed"), [(1, 2, 0), (1, 2, 1), (1, 3, 2), (2, 2, 3), (2, 3, 4), (2, 3, 5)]
)
def test_interleaved_raters_give_every_trial_exactly_k_raters(
    db: Session, k: int, n_raters: int, seed: int
) -> None:
    """Raters ask and answer in a seeded random interleaving until nobody has an item:
    every trial ends with exactly k raters, and the batch is complete."""
    holds = HoldBook()
    session, ids = _session_done(db, raters_per_trial=k)
    raters = [sessions.add_rater(db, session=session, name=f"r{n}")[0] for n in range(n_raters)]
    rng = np.random.default_rng(seed)
    shown: dict[int, tasks.Item | None] = {r.id: None for r in raters}
    idle_rounds = 0
    for step in range(400):
        rater = raters[int(rng.integers(n_raters))]
        item = shown[rater.id]
        if item is not None:
            _answer(db, holds, rater, item, f"{rater.id}-{step}")
            shown[rater.id] = None
            idle_rounds = 0
            continue
        got = _next(db, holds, session, rater)
        if isinstance(got, tasks.Item):
            shown[rater.id] = got
            idle_rounds = 0
        else:
            idle_rounds += 1
            if idle_rounds > 6 * n_raters and not any(shown.values()):
                break
    assert not any(shown.values())
    per_trial = _raters_of_each_trial(db, ids)
    assert {t: len(r) for t, r in per_trial.items()} == {t: k for t in ids}
    assert batch_progress(db, session).complete


def test_a_rater_who_declined_a_trial_counts_for_it_once_it_compares_the_next_against_it(
    db: Session,
) -> None:
    """The only rater skips the first trial's score (its only item): its comparison of the
    second trial against the first then counts for the first too, so the batch can
    complete; an informative comparison alone (nothing declined) does not count for A."""
    holds = HoldBook()
    session, ids = _session_done(db, raters_per_trial=1)
    rater, _ = sessions.add_rater(db, session=session, name="only")
    other, _ = sessions.add_rater(db, session=session, name="other")
    feedback.record_skip(db, rater=rater, trial_id=ids[0], other_trial_id=None, client_id="1")
    assert ids[0] not in batch_feedback_counts(db, session.id, 0)
    feedback.record_preference(
        db, rater=other, trial_a=ids[1], trial_b=ids[2], choice="a", client_id="o1"
    )  # nothing declined: counts for B only
    feedback.record_preference(
        db, rater=rater, trial_a=ids[0], trial_b=ids[1], choice="b", client_id="2"
    )
    counts = batch_feedback_counts(db, session.id, 0, rater.id)
    assert counts[ids[0]] == FeedbackCount(1, True)
    assert counts[ids[1]] == FeedbackCount(1, True)  # rater, as B; not other, as A
    feedback.record_preference(
        db, rater=rater, trial_a=ids[1], trial_b=ids[2], choice="cant_tell", client_id="3"
    )  # declined 3's comparison
    feedback.record_preference(
        db, rater=rater, trial_a=ids[2], trial_b=ids[3], choice="a", client_id="4"
    )
    assert batch_feedback_counts(db, session.id, 0)[ids[2]].n_raters == 2  # other, rater
    feedback.undo_last(db, rater=rater, client_id="5")  # the A-side answer withdrawn
    assert batch_feedback_counts(db, session.id, 0)[ids[2]].n_raters == 1
    for n, item in enumerate(iter(lambda: _next(db, holds, session, rater), None)):
        if isinstance(item, tasks.Wait):
            break
        _answer(db, holds, rater, item, f"rest{n}")
    assert batch_progress(db, session).complete
