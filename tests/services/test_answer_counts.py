"""The researcher's two counts of live preferences (app.services.answer_counts), on a worked
example: three trials, comparisons 1-2 and 2-3 live, a comparison 1-3 withdrawn."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.services import answer_counts, feedback, sessions
from app.services.session_config import SessionConfig
from tests.factories import mark_done, trial_ids


def test_a_trial_counts_every_comparison_it_is_in_and_a_batch_each_comparison_once(
    db: Session,
) -> None:
    config = SessionConfig.model_validate(
        {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5, "watch_gate": False}
    )
    session = sessions.create_session(db, name="counts", config=config)
    t1, t2, t3 = trial_ids(db, session.id)
    mark_done(db, [t1, t2, t3])
    ann, _ = sessions.add_rater(db, session=session, name="ann")
    bob, _ = sessions.add_rater(db, session=session, name="bob")
    feedback.record_score(db, rater=ann, trial_id=t1, score=6, client_id="a1")
    feedback.record_preference(db, rater=ann, trial_a=t1, trial_b=t2, choice="b", client_id="a2")
    feedback.record_preference(db, rater=ann, trial_a=t2, trial_b=t3, choice="a", client_id="a3")
    feedback.record_preference(db, rater=bob, trial_a=t1, trial_b=t3, choice="a", client_id="b1")
    feedback.undo_last(db, rater=bob, client_id="b2")  # 1-3 withdrawn

    assert answer_counts.comparisons_of_trials(db, session.id) == {t1: 1, t2: 2, t3: 1}
    assert answer_counts.comparisons_for(db, [t1]) == 0  # t1 is only ever the yardstick
    assert answer_counts.comparisons_for(db, [t2, t3]) == 2  # 1-2 and 2-3, once each
    assert answer_counts.comparisons_for(db, [t1, t2, t3]) == 2
    assert answer_counts.live_scores_for(db, [t1, t2]) == 1
    assert answer_counts.live_scores_for(db, [t3]) == 0
