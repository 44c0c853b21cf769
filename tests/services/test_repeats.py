"""Blinded repeats (app.services.repeats): an item a rater answered comes back later,
unannounced; its answer is stored as a repeat and never counts as feedback twice.

Each test runs a rater through a one-batch session of done trials the way the server does:
`tasks.next_item`, an answer recorded with `repeat` when the rater's hold says so (as the
feedback routes do), then the hold released.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services import feedback, refits, sessions, tasks
from app.services.agreement import session_agreement
from app.services.feedback_counts import batch_feedback_counts
from app.services.holds import HoldBook
from app.services.repeats import REPEAT_AFTER_ANSWERS
from app.services.session_config import SessionConfig
from tests.factories import mark_done, trial_ids

N_TRIALS = 16


@dataclass
class Run:
    session: models.LearningSession
    rater: models.Rater
    served: list[tuple[tasks.Item, bool]]  # each item served, and whether it was a repeat
    index: dict[int, int]  # trial id -> index in session


def _value(item: tasks.Item, index: dict[int, int], repeat: bool) -> int:
    """The rater's answer, a function of the item (a repeat is answered differently every
    third time: an inconsistent rater, so that a leak into the fit would show)."""
    k = index[item.trial_id]
    return (k % 7) + 1 + (3 if repeat and k % 3 == 0 else 0)


def _run(
    db: Session, repeat_fraction: float, name: str = "r", *, skip_repeats: bool = False
) -> Run:
    config = SessionConfig.model_validate(
        {
            "n_initial_trials": N_TRIALS,
            "batch_size": 4,
            "max_trials": N_TRIALS,
            "repeat_fraction": repeat_fraction,
            "watch_gate": False,
            "seed": 3,
        }
    )
    session = sessions.create_session(db, name=name, config=config)
    rater, _ = sessions.add_rater(db, session=session, name="only")
    ids = trial_ids(db, session.id)
    mark_done(db, ids)
    index = {t: k for k, t in enumerate(ids)}
    holds = HoldBook()
    served: list[tuple[tasks.Item, bool]] = []
    for n in range(400):
        item = tasks.next_item(
            db, holds=holds, session=session, rater=rater, hold_seconds=60.0, refitting=False
        )
        if isinstance(item, tasks.Wait):
            break
        held = holds.served(rater.id, item.kind, item.trial_id, item.other_trial_id)
        repeat = held is not None and held[1].repeat
        served.append((item, repeat))
        value = _value(item, index, repeat)
        if repeat and skip_repeats:
            feedback.record_skip(
                db,
                rater=rater,
                trial_id=item.trial_id,
                other_trial_id=item.other_trial_id,
                client_id=f"{n}",
            )
        elif item.kind == "rate":
            feedback.record_score(
                db,
                rater=rater,
                trial_id=item.trial_id,
                score=value,
                client_id=f"{n}",
                repeat=repeat,
            )
        else:
            assert item.other_trial_id is not None
            feedback.record_preference(
                db,
                rater=rater,
                trial_a=item.other_trial_id,
                trial_b=item.trial_id,
                choice="a" if value % 2 else "b",
                client_id=f"{n}",
                repeat=repeat,
            )
        holds.release(rater.id, item.trial_id, item.other_trial_id)
    return Run(session, rater, served, index)


def _key(item: tasks.Item) -> tuple[str, int, int | None]:
    return (item.kind, item.trial_id, item.other_trial_id)


def test_a_repeat_asks_an_answer_at_least_five_answers_old_once_and_stores_it_beside_it(
    db: Session,
) -> None:
    run = _run(db, 0.3)
    repeats = [k for k, (_, repeat) in enumerate(run.served) if repeat]
    ordinary = [_key(item) for item, repeat in run.served if not repeat]
    assert len(repeats) >= 3, "a share of 0.3 over 31 items gives some repeats"
    assert len(ordinary) == len(set(ordinary)) == 2 * N_TRIALS - 1  # every item once
    repeated_keys = [_key(run.served[k][0]) for k in repeats]
    assert len(set(repeated_keys)) == len(repeated_keys), "no item is repeated twice"
    for k in repeats:
        key = _key(run.served[k][0])
        before = [_key(item) for item, repeat in run.served[:k] if not repeat]
        assert key in before
        assert len(before) - 1 - before.index(key) >= REPEAT_AFTER_ANSWERS
    scores = db.scalars(select(models.Score).where(models.Score.rater_id == run.rater.id)).all()
    prefs = db.scalars(
        select(models.Preference).where(models.Preference.rater_id == run.rater.id)
    ).all()
    by_id = {s.id: s for s in scores}
    prefs_by_id = {p.id: p for p in prefs}
    score_repeats = [s for s in scores if s.repeat_of_id is not None]
    pref_repeats = [p for p in prefs if p.repeat_of_id is not None]
    assert len(score_repeats) + len(pref_repeats) == len(repeats)
    for score in score_repeats:
        assert score.repeat_of_id is not None
        first = by_id[score.repeat_of_id]
        assert first.withdrawn_at is None and first.repeat_of_id is None  # kept live
        assert score.withdrawn_at is None and first.trial_id == score.trial_id
    for pref in pref_repeats:
        assert pref.repeat_of_id is not None
        first_pref = prefs_by_id[pref.repeat_of_id]
        assert first_pref.withdrawn_at is None and first_pref.repeat_of_id is None
        assert pref.withdrawn_at is None
        assert (pref.trial_a_id, pref.trial_b_id) == (first_pref.trial_a_id, first_pref.trial_b_id)


def test_the_upcoming_hint_names_the_next_item_repeats_included(db: Session) -> None:
    """The station shows the hinted item the moment an answer is given; a repeat that the
    hint did not name would swap items on screen and give itself away."""
    run = _run(db, 0.3)
    assert any(repeat for _, repeat in run.served)
    for (item, _), (following, _) in zip(run.served, run.served[1:], strict=False):
        assert item.upcoming is not None
        assert _key(item.upcoming) == _key(following)
    assert run.served[-1][0].upcoming is None


def test_a_skipped_repeat_is_not_asked_again(db: Session) -> None:
    run = _run(db, 0.3, skip_repeats=True)
    repeated = [_key(item) for item, repeat in run.served if repeat]
    assert len(repeated) >= 3 and len(set(repeated)) == len(repeated)
    ordinary = [_key(item) for item, repeat in run.served if not repeat]
    assert len(ordinary) == len(set(ordinary)) == 2 * N_TRIALS - 1  # and the rater got through


def test_without_a_repeat_fraction_no_item_comes_back(db: Session) -> None:
    run = _run(db, 0.0)
    assert not any(repeat for _, repeat in run.served)
    keys = [_key(item) for item, _ in run.served]
    assert len(keys) == len(set(keys)) == 2 * N_TRIALS - 1


def test_repeats_change_nothing_the_fit_the_assignment_or_the_agreement_between_raters_reads(
    db: Session,
) -> None:
    with_repeats, without = _run(db, 0.3, "with"), _run(db, 0.0, "without")
    assert any(repeat for _, repeat in with_repeats.served)

    def fit_data(run: Run) -> tuple[object, ...]:
        inputs = refits.gather_inputs(db, run.session, trigger="admin", batch_complete=True)
        assert inputs is not None
        return (
            [(s.trial, s.value) for s in inputs.scores],
            [(p.a, p.b, p.answer) for p in inputs.preferences],
        )

    assert fit_data(with_repeats) == fit_data(without)

    def counted(run: Run) -> tuple[object, ...]:
        by_index = {
            run.index[t]: (c.n_raters, c.from_rater)
            for t, c in batch_feedback_counts(db, run.session.id, 0, run.rater.id).items()
        }
        counts = sessions.feedback_counts(db, run.session.id)
        between = session_agreement(db, run.session.id)
        rater = between["raters"][0]
        return (
            by_index,
            {k: v for k, v in counts.items() if k != "repeats"},
            between["comparisons"],
            between["scores"],
            {k: v for k, v in rater.items() if "repeat" not in k and k not in ("rater_id",)},
        )

    assert counted(with_repeats) == counted(without)
    assert sessions.feedback_counts(db, with_repeats.session.id)["repeats"] == sum(
        repeat for _, repeat in with_repeats.served
    )
    assert sessions.feedback_counts(db, without.session.id)["repeats"] == 0


def test_the_agreement_reports_each_raters_consistency_on_its_repeats(db: Session) -> None:
    run = _run(db, 0.3)
    row = session_agreement(db, run.session.id)["raters"][0]
    repeated = [(item, _value(item, run.index, True)) for item, r in run.served if r]
    first = {_key(item): _value(item, run.index, False) for item, _ in run.served}
    scores = [(first[_key(item)], v) for item, v in repeated if item.kind == "rate"]
    comparisons = [(first[_key(item)] % 2, v % 2) for item, v in repeated if item.kind != "rate"]
    assert row["n_repeated_scores"] == len(scores)
    assert row["n_repeated_comparisons"] == len(comparisons)
    if scores:
        expected = sum(abs(a - b) for a, b in scores) / len(scores)
        assert abs(row["repeated_score_mean_abs_diff"] - expected) < 1e-12
    if comparisons:
        same = sum(a == b for a, b in comparisons) / len(comparisons)
        assert abs(row["repeated_comparison_same"] - same) < 1e-12


def test_an_undone_repeat_leaves_the_original_and_a_repeat_answered_again_is_one_again(
    db: Session,
) -> None:
    run = _run(db, 0.3)
    last_repeat = next(
        row
        for row in db.scalars(
            select(models.Score)
            .where(models.Score.rater_id == run.rater.id)
            .order_by(models.Score.id.desc())
        )
        if row.repeat_of_id is not None
    )
    original_id = last_repeat.repeat_of_id
    # the rater's last answer may be a later item: undo until the repeat is withdrawn
    undos = 0
    while db.get_one(models.Score, last_repeat.id).withdrawn_at is None:
        feedback.undo_last(db, rater=run.rater, client_id=f"undo-{undos}")
        undos += 1
        db.expire_all()
    assert db.get_one(models.Score, original_id).withdrawn_at is None
    stored = feedback.record_score(
        db,
        rater=run.rater,
        trial_id=last_repeat.trial_id,
        score=1,
        client_id="again",
        repeat=True,
    )
    assert stored.repeat_of == original_id
    assert db.get_one(models.Score, original_id).withdrawn_at is None
    # a second answer to the same repeat edits the repeat, never the original
    edited = feedback.record_score(
        db,
        rater=run.rater,
        trial_id=last_repeat.trial_id,
        score=2,
        client_id="again-2",
        repeat=True,
    )
    db.expire_all()
    assert db.get_one(models.Score, stored.id).replaced_by_id == edited.id
    assert db.get_one(models.Score, original_id).withdrawn_at is None


def test_an_answer_without_the_repeat_hold_is_an_edit_of_the_original(db: Session) -> None:
    """After a restart (holds are in memory) the answer to a repeat served before is an
    ordinary answer: it replaces the original, which is kept withdrawn; the item still
    counts once."""
    run = _run(db, 0.0)
    trial = next(item.trial_id for item, _ in run.served if item.kind == "rate")
    original = db.scalars(
        select(models.Score).where(models.Score.trial_id == trial, models.live_answer(models.Score))
    ).one()
    edit = feedback.record_score(db, rater=run.rater, trial_id=trial, score=9, client_id="edit")
    db.expire_all()
    assert edit.repeat_of is None
    assert db.get_one(models.Score, original.id).replaced_by_id == edit.id
    live = db.scalars(
        select(models.Score).where(models.Score.trial_id == trial, models.live_answer(models.Score))
    ).all()
    assert [s.id for s in live] == [edit.id]
