"""The session's agreement figures flag a careless rater, with the reasons
(app.services.agreement, app.learning.agreement.rater_flags)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from app.db import models
from app.services import feedback, sessions
from app.services.agreement import session_agreement
from app.services.refits import NOISE_BY_RATER, SCORE_NOISE_BY_RATER
from app.services.session_config import SessionConfig
from tests.factories import mark_done, trial_ids


def _store_fit(db: Session, session_id: int, n_trials: int, hyperparameters: dict) -> None:
    """A reward fit of the session with these stored hyperparameters (its noise scales)."""
    db.add(
        models.RewardFit(
            session_id=session_id,
            hyperparameters=hyperparameters,
            log_evidence=-10.0,
            feedback_rows={},
            n_trials=n_trials,
            seconds=0.1,
            trigger="batch",
        )
    )
    db.commit()


def test_a_rater_who_contradicts_two_agreeing_raters_is_flagged_with_both_reasons(
    db: Session,
) -> None:
    config = SessionConfig.model_validate(
        {"n_initial_trials": 24, "batch_size": 4, "max_trials": 24, "raters_per_trial": 3}
    )
    session = sessions.create_session(db, name="flags", config=config)
    raters = [sessions.add_rater(db, session=session, name=n)[0] for n in ("a", "b", "c")]
    ids = trial_ids(db, session.id)
    mark_done(db, ids)
    for k in range(1, len(ids)):
        agreed = "a" if k % 3 else "b"
        for rater, choice in zip(
            raters, (agreed, agreed, "b" if agreed == "a" else "a"), strict=True
        ):
            feedback.record_preference(
                db,
                rater=rater,
                trial_a=ids[k - 1],
                trial_b=ids[k],
                choice=choice,
                client_id=f"{rater.name}{k}",
            )
    a, b, c = raters
    _store_fit(
        db, session.id, len(ids), {NOISE_BY_RATER: {str(a.id): 0.5, str(b.id): 0.5, str(c.id): 4.0}}
    )
    result = session_agreement(db, session.id)
    assert result["comparisons"]["n_pairs"] == len(ids) - 1
    rows = {r["rater_id"]: r for r in result["raters"]}
    # a's and b's "others" split (one agrees, one contradicts): no consensus to judge them by
    assert rows[a.id]["n_comparisons"] == rows[b.id]["n_comparisons"] == 0
    assert rows[a.id]["flags"] == rows[b.id]["flags"] == []
    assert rows[c.id]["n_comparisons"] == 23 and rows[c.id]["comparison_match"] == 0.0
    chance, noise = rows[c.id]["flags"]
    assert "0 of 23" in chance and "no more often than chance" in chance
    assert noise == "the reward model fits it 4.0 times the others' noise (its answers weigh less)"
    assert rows[c.id]["noise_scale"] == 4.0


def test_a_fit_with_a_noise_scale_per_kind_shows_and_flags_the_scores_own(db: Session) -> None:
    config = SessionConfig.model_validate(
        {
            "n_initial_trials": 4,
            "batch_size": 2,
            "max_trials": 4,
            "rater_noise": "per_rater_and_kind",
        }
    )
    session = sessions.create_session(db, name="by kind", config=config)
    a, b = (sessions.add_rater(db, session=session, name=n)[0] for n in ("a", "b"))
    ids = trial_ids(db, session.id)
    mark_done(db, ids)
    for rater in (a, b):
        for k, trial in enumerate(ids):
            feedback.record_score(
                db, rater=rater, trial_id=trial, score=3 + k, client_id=f"{rater.name}{k}"
            )
    _store_fit(
        db,
        session.id,
        len(ids),
        {
            NOISE_BY_RATER: {str(a.id): 1.1, str(b.id): 0.9},
            SCORE_NOISE_BY_RATER: {str(a.id): 0.4, str(b.id): 5.0},
        },
    )
    rows = {r["rater_id"]: r for r in session_agreement(db, session.id)["raters"]}
    assert (rows[a.id]["noise_scale"], rows[a.id]["score_noise_scale"]) == (1.1, 0.4)
    assert (rows[b.id]["noise_scale"], rows[b.id]["score_noise_scale"]) == (0.9, 5.0)
    assert rows[a.id]["flags"] == []
    assert rows[b.id]["flags"] == [
        "the reward model fits its scores 5.0 times the others' noise (they weigh less)"
    ]
