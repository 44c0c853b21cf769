"""Next-item choice, holds and batch completion on a real migrated SQLite file.

Trials are marked done directly in the database: what is under test is which item a rater
gets and when a batch counts as complete, not the simulator.
"""

from __future__ import annotations

import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session

from app.db import models
from app.services import feedback, sessions, tasks
from app.services.batches import batch_progress
from app.services.feedback_counts import FeedbackCount, batch_feedback_counts
from app.services.holds import HoldBook
from app.services.session_config import SessionConfig
from tests.factories import mark_done, trial_ids


def _session(db: Session, **config: object) -> models.LearningSession:
    cfg = SessionConfig.model_validate(
        {"n_initial_trials": 4, "batch_size": 2, "max_trials": 6, **config}
    )
    return sessions.create_session(db, name="t", config=cfg)


def _finish(db: Session, session: models.LearningSession, n: int | None = None) -> list[int]:
    """Mark the first n queued trials of the session done; return all trial ids in order."""
    ids = trial_ids(db, session.id)
    mark_done(db, ids[:n])
    return ids


@pytest.fixture
def holds() -> HoldBook:
    return HoldBook()


def _next(
    db: Session, holds: HoldBook, session: models.LearningSession, rater: models.Rater
) -> tasks.Item | tasks.Wait:
    return tasks.next_item(
        db, holds=holds, session=session, rater=rater, hold_seconds=60.0, refitting=False
    )


def test_consecutive_design_rates_the_first_then_compares_each_with_the_previous(
    db: Session, holds: HoldBook
) -> None:
    session = _session(db)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    assert isinstance(_next(db, holds, session, rater), tasks.Wait)  # nothing simulated yet
    ids = _finish(db, session)
    first = _next(db, holds, session, rater)
    assert first == tasks.Item("rate", ids[0])
    assert _next(db, holds, session, rater) == first  # held: asking again returns the same item
    feedback.record_score(db, rater=rater, trial_id=ids[0], score=5, client_id="1")
    second = _next(db, holds, session, rater)
    assert second == tasks.Item("compare", ids[1], ids[0])
    feedback.record_preference(
        db, rater=rater, trial_a=ids[0], trial_b=ids[1], choice="b", client_id="2"
    )
    assert _next(db, holds, session, rater) == tasks.Item("rate", ids[1])  # the optional score


def test_without_scores_only_comparisons_and_the_first_rating(db: Session, holds: HoldBook) -> None:
    session = _session(db, ask_scores=False)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    ids = _finish(db, session)
    kinds = []
    for k in range(4):
        item = _next(db, holds, session, rater)
        assert isinstance(item, tasks.Item)
        kinds.append(item.kind)
        if item.kind == "rate":
            feedback.record_score(
                db, rater=rater, trial_id=item.trial_id, score=5, client_id=str(k)
            )
        else:
            assert item.other_trial_id is not None
            feedback.record_preference(
                db,
                rater=rater,
                trial_a=item.other_trial_id,
                trial_b=item.trial_id,
                choice="a",
                client_id=str(k),
            )
    assert kinds == ["rate", "compare", "compare", "compare"]
    assert batch_progress(db, session).complete
    assert len(ids) == 4


def test_two_raters_never_get_the_same_held_trial_unless_overlap(
    db: Session, holds: HoldBook
) -> None:
    for overlap in (False, True):
        session = _session(db, overlap=overlap)
        a, _ = sessions.add_rater(db, session=session, name="a")
        b, _ = sessions.add_rater(db, session=session, name="b")
        _finish(db, session)
        item_a, item_b = _next(db, holds, session, a), _next(db, holds, session, b)
        assert isinstance(item_a, tasks.Item) and isinstance(item_b, tasks.Item)
        assert (item_a.trial_id == item_b.trial_id) == overlap


def test_a_trial_held_by_another_rater_is_offered_once_the_hold_is_released_or_expires(
    db: Session,
) -> None:
    clock = [0.0]
    holds = HoldBook(clock=lambda: clock[0])
    session = _session(db, overlap=False, raters_per_trial=3)
    a, b, c = (sessions.add_rater(db, session=session, name=n)[0] for n in "abc")
    ids = _finish(db, session, 1)  # one trial done, three simulating: one item
    assert _next(db, holds, session, a) == tasks.Item("rate", ids[0])
    assert isinstance(_next(db, holds, session, b), tasks.Wait)
    feedback.record_score(db, rater=a, trial_id=ids[0], score=4, client_id="a1")
    holds.release(a.id, ids[0])  # what the server does once the answer is committed
    assert _next(db, holds, session, b) == tasks.Item("rate", ids[0])
    assert isinstance(_next(db, holds, session, c), tasks.Wait)
    clock[0] = 60.5  # b's hold (60 s) has expired unanswered: c gets the trial
    assert _next(db, holds, session, c) == tasks.Item("rate", ids[0])


def test_feedback_is_counted_once_per_rater_and_a_preference_only_for_its_b_trial(
    db: Session,
) -> None:
    session = _session(db, raters_per_trial=3)
    a, b, c = (sessions.add_rater(db, session=session, name=n)[0] for n in "abc")
    ids = _finish(db, session)
    feedback.record_score(db, rater=a, trial_id=ids[0], score=5, client_id="a1")
    feedback.record_score(db, rater=a, trial_id=ids[0], score=6, client_id="a2")  # an edit
    feedback.record_preference(
        db, rater=a, trial_a=ids[0], trial_b=ids[1], choice="b", client_id="a3"
    )
    feedback.record_preference(
        db, rater=b, trial_a=ids[0], trial_b=ids[1], choice="cant_tell", client_id="b1"
    )
    feedback.record_preference(
        db, rater=c, trial_a=ids[1], trial_b=ids[2], choice="a", client_id="c1"
    )
    feedback.record_skip(db, rater=b, trial_id=ids[2], other_trial_id=None, client_id="b2")
    for_a = batch_feedback_counts(db, session.id, 0, a.id)
    assert for_a == {
        ids[0]: FeedbackCount(1, True),  # a's score (a's A side is not)
        ids[1]: FeedbackCount(1, True),  # a, as B; c's pref has it as A
        ids[2]: FeedbackCount(1, False),
    }  # c; b's skip does not count
    for_b = batch_feedback_counts(db, session.id, 0, b.id)  # "can't tell" is nothing
    assert {t: f.from_rater for t, f in for_b.items()} == {t: False for t in for_a}
    feedback.undo_last(db, rater=c, client_id="c2")
    assert ids[2] not in batch_feedback_counts(db, session.id, 0)


def test_a_batch_is_complete_only_when_every_done_trial_has_feedback(db: Session) -> None:
    session = _session(db)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    ids = _finish(db, session, 3)
    assert not batch_progress(db, session).complete  # one trial still queued
    _finish(db, session)
    for k, trial_id in enumerate(ids):
        assert not batch_progress(db, session).complete
        if k == 2:  # "can't tell" and skips do not count as feedback
            feedback.record_preference(
                db,
                rater=rater,
                trial_a=ids[1],
                trial_b=trial_id,
                choice="cant_tell",
                client_id="ct",
            )
            feedback.record_skip(
                db, rater=rater, trial_id=trial_id, other_trial_id=None, client_id="sk"
            )
            assert batch_progress(db, session).n_need_feedback == 2
        feedback.record_score(db, rater=rater, trial_id=trial_id, score=6, client_id=str(k))
    assert batch_progress(db, session).complete
    feedback.undo_last(db, rater=rater, client_id="undo")  # withdrawing reopens the batch
    progress = batch_progress(db, session)
    assert not progress.complete and progress.n_need_feedback == 1


def test_a_rater_never_gets_an_item_it_answered_or_skipped(db: Session, holds: HoldBook) -> None:
    session = _session(db)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    _finish(db, session)
    seen = set()
    for k in range(12):
        item = _next(db, holds, session, rater)
        if isinstance(item, tasks.Wait):
            break
        key = (item.kind, item.trial_id, item.other_trial_id)
        assert key not in seen
        seen.add(key)
        feedback.record_skip(
            db,
            rater=rater,
            trial_id=item.trial_id,
            other_trial_id=item.other_trial_id,
            client_id=str(k),
        )
    assert isinstance(item, tasks.Wait) and item.reason == "waiting"
    assert len(seen) == 7  # 4 ratings + 3 comparisons, each offered once


def test_info_strategy_never_asks_about_a_pair_it_already_knows_the_answer_to(
    db: Session, holds: HoldBook
) -> None:
    """BALD: a pair with identical inputs has f_t = f_j under the GP, so its outcome is
    known and carries no information; the paper's design would ask exactly that pair."""
    for strategy, expect_previous in (
        ("consecutive", True),
        ("information", False),
        ("eubo", False),
        ("info", False),  # the old name of "information", as stored sessions have it
    ):
        session = _session(db, query_strategy=strategy, n_initial_trials=4, max_trials=4)
        rater, _ = sessions.add_rater(db, session=session, name="a")
        ids = _finish(db, session)
        omegas = [
            [0.8, 60.0, 120.0, 60.0, 0.6, 0.11, 0.32],
            [4.8, 480.0, 780.0, 480.0, 4.8, 0.29, 0.78],
            [2.75, 275.0, 450.0, 275.0, 2.75, 0.2, 0.55],
            [2.75, 275.0, 450.0, 275.0, 2.75, 0.2, 0.55],
        ]  # the last two: the same ω
        for trial_id, omega in zip(ids, omegas, strict=True):
            db.execute(
                update(models.Trial)
                .where(models.Trial.id == trial_id)
                .values(params=omega, context_true_m_per_s=0.3, context_estimated_m_per_s=0.3)
            )
        db.commit()
        for k, (trial_id, value) in enumerate(zip(ids[:3], (9, 2, 6), strict=True)):
            feedback.record_score(
                db, rater=rater, trial_id=trial_id, score=value, client_id=f"s{k}"
            )
        feedback.record_preference(
            db, rater=rater, trial_a=ids[0], trial_b=ids[1], choice="a", client_id="p1"
        )
        feedback.record_preference(
            db, rater=rater, trial_a=ids[1], trial_b=ids[2], choice="b", client_id="p2"
        )
        item = _next(db, holds, session, rater)
        assert isinstance(item, tasks.Item) and item.kind == "compare"
        assert item.trial_id == ids[3]
        assert (item.other_trial_id == ids[2]) == expect_previous, strategy


def test_nearest_strategy_compares_with_the_earlier_trial_of_the_closest_context(
    db: Session, holds: HoldBook
) -> None:
    """The server asks what the headless study asks (app.learning.query_choice): with
    "nearest", the earlier trial whose learned context is closest, not the previous one."""
    session = _session(db, query_strategy="nearest", n_initial_trials=4, max_trials=4)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    ids = _finish(db, session)
    estimates = [0.2, 0.9, 0.5, 0.85]
    for trial_id, estimate in zip(ids, estimates, strict=True):
        db.execute(
            update(models.Trial)
            .where(models.Trial.id == trial_id)
            .values(context_true_m_per_s=0.3, context_estimated_m_per_s=estimate)
        )
    db.commit()
    partners = {}
    for k in range(7):
        item = _next(db, holds, session, rater)
        assert isinstance(item, tasks.Item)
        if item.kind == "compare":
            partners[item.trial_id] = item.other_trial_id
        feedback.record_skip(
            db,
            rater=rater,
            trial_id=item.trial_id,
            other_trial_id=item.other_trial_id,
            client_id=f"k{k}",
        )
    # trial 1 (0.9 m/s) has only trial 0; trial 2 (0.5) is nearer 0.2 than 0.9 is... no:
    # |0.5 - 0.2| = 0.3 < |0.5 - 0.9| = 0.4; trial 3 (0.85): trial 1 (0.9), not trial 2
    assert partners == {ids[1]: ids[0], ids[2]: ids[0], ids[3]: ids[1]}


def test_a_trial_finished_before_its_predecessor_waits_for_it(db: Session, holds: HoldBook) -> None:
    """Trials finish out of order in the pool. A trial's items wait for those before it, so
    it is compared with its predecessor (the headless study's pair) instead of being
    scored alone; the paper's first trial then gets an informative comparison as A even
    when its own score is skipped, and the batch can complete."""
    session = _session(db, n_initial_trials=3, max_trials=3)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    ids = trial_ids(db, session.id)
    mark_done(db, [ids[1]])  # the second trial finished first
    waiting = _next(db, holds, session, rater)
    assert isinstance(waiting, tasks.Wait) and waiting.reason == "simulating"
    mark_done(db, [ids[0], ids[2]])
    asked = []
    for k in range(6):
        item = _next(db, holds, session, rater)
        if isinstance(item, tasks.Wait):
            break
        asked.append((item.kind, item.trial_id, item.other_trial_id))
        if item.kind == "rate":  # every score skipped, as a rater who does not bother
            feedback.record_skip(
                db, rater=rater, trial_id=item.trial_id, other_trial_id=None, client_id=str(k)
            )
        else:
            feedback.record_preference(
                db,
                rater=rater,
                trial_a=item.other_trial_id,
                trial_b=item.trial_id,
                choice="b",
                client_id=str(k),
            )
    assert asked == [
        ("rate", ids[0], None),
        ("compare", ids[1], ids[0]),
        ("rate", ids[1], None),
        ("compare", ids[2], ids[1]),
        ("rate", ids[2], None),
    ]
    assert batch_progress(db, session).complete


@pytest.mark.parametrize("second_answers", [False, True])
@pytest.mark.parametrize("strategy", ["information", "eubo"])
def test_a_trials_information_pair_stays_when_its_own_answers_come_in(
    db: Session, holds: HoldBook, strategy: str, second_answers: bool
) -> None:
    """The pair is chosen under the fit the headless study makes for the trial: the
    feedback about the trials before it only (app.services.query_fits), and once answered it
    stays the trial's. So the second rater of a trial is asked about the pair the first one
    answered, though that answer, the trial's score and (when the second rater answers the
    earlier items rather than skipping them) its own answers about the earlier trials
    changed the posterior."""
    session = _session(
        db, query_strategy=strategy, n_initial_trials=5, max_trials=5, raters_per_trial=2
    )
    first, _ = sessions.add_rater(db, session=session, name="a")
    second, _ = sessions.add_rater(db, session=session, name="b")
    ids = _finish(db, session)
    omegas = [
        [0.8, 60.0, 120.0, 60.0, 0.6, 0.11, 0.32],
        [4.8, 480.0, 780.0, 480.0, 4.8, 0.29, 0.78],
        [2.75, 275.0, 450.0, 275.0, 2.75, 0.2, 0.55],
        [1.5, 400.0, 300.0, 150.0, 3.5, 0.15, 0.7],
        [3.0, 200.0, 600.0, 350.0, 1.5, 0.25, 0.4],
    ]
    for trial_id, omega, speed in zip(ids, omegas, (0.2, 0.5, 0.3, 0.45, 0.25), strict=True):
        db.execute(
            update(models.Trial)
            .where(models.Trial.id == trial_id)
            .values(params=omega, context_true_m_per_s=speed, context_estimated_m_per_s=speed)
        )
    db.commit()
    scores = dict(zip(ids, (8, 3, 6, 5, 9), strict=True))
    partner_first = None
    for k in range(12):  # the first rater answers everything
        item = _next(db, holds, session, first)
        if isinstance(item, tasks.Wait):
            break
        if item.kind == "rate":
            feedback.record_score(
                db,
                rater=first,
                trial_id=item.trial_id,
                score=scores[item.trial_id],
                client_id=f"a{k}",
            )
            continue
        assert item.other_trial_id is not None
        if item.trial_id == ids[4]:
            partner_first = item.other_trial_id
        better = scores[item.other_trial_id] > scores[item.trial_id]
        feedback.record_preference(
            db,
            rater=first,
            trial_a=item.other_trial_id,
            trial_b=item.trial_id,
            choice="a" if better else "b",
            client_id=f"a{k}",
        )
    assert partner_first is not None
    partner_second = None
    own = dict(zip(ids, (2, 9, 4, 10, 1), strict=True))  # the second rater's own view
    for k in range(12):  # the second answers or skips until it reaches the last trial
        item = _next(db, holds, session, second)
        assert isinstance(item, tasks.Item)
        if item.kind == "compare" and item.trial_id == ids[4]:
            partner_second = item.other_trial_id
            break
        if not second_answers:
            feedback.record_skip(
                db,
                rater=second,
                trial_id=item.trial_id,
                other_trial_id=item.other_trial_id,
                client_id=f"b{k}",
            )
        elif item.kind == "rate":
            feedback.record_score(
                db,
                rater=second,
                trial_id=item.trial_id,
                score=own[item.trial_id],
                client_id=f"b{k}",
            )
        else:
            assert item.other_trial_id is not None
            better = own[item.other_trial_id] > own[item.trial_id]
            feedback.record_preference(
                db,
                rater=second,
                trial_a=item.other_trial_id,
                trial_b=item.trial_id,
                choice="a" if better else "b",
                client_id=f"b{k}",
            )
    assert partner_second == partner_first
