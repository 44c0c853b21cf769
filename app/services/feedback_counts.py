"""How many raters have given each trial of a batch informative feedback: one aggregate.

Feedback from a rater on a trial t (what `raters_per_trial` counts, for assignment in
app.services.tasks, whose docstring says why, and for batch completion in
app.services.batches): a live score of t; a live preference other than "can't tell" whose
B trial is t; or one whose A trial is t, from a rater who declined t's own items (skipped
one, or could not tell t's own comparison).
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import Select, bindparam, case, distinct, exists, func, or_, select, union_all
from sqlalchemy.orm import Session, aliased

from app.db import models


@dataclass(frozen=True)
class FeedbackCount:
    """A trial's informative feedback: from how many raters, and whether one of them is the
    rater asked about."""

    n_raters: int
    from_rater: bool


def _batch_feedback_statement() -> Select[int, int, int]:
    """Per trial of batch :batch of session :session_id: the number of distinct raters
    with live feedback on it (a score; an informative preference with the trial as B, or
    as A from a rater who declined the trial's own items), and 1 if
    rater :rater_id is one of them.

    Built once (building a statement this size cost twice its execution): the parameters
    are bound at execution.
    """
    score, pref, trial, skip = models.Score, models.Preference, models.Trial, models.Skip
    in_batch = (
        select(trial.id)
        .where(trial.session_id == bindparam("session_id"), trial.batch_index == bindparam("batch"))
        .scalar_subquery()
    )
    live = (models.live_answer(pref), pref.choice != "cant_tell")
    # the preference's rater declined A's own items: skipped one, or could not tell A's
    # comparison with its predecessor
    own = aliased(models.Preference)
    declined_a = or_(
        exists().where(
            skip.trial_id == pref.trial_a_id,
            skip.rater_id == pref.rater_id,
            skip.withdrawn_at.is_(None),
        ),
        exists().where(
            own.trial_b_id == pref.trial_a_id,
            own.rater_id == pref.rater_id,
            models.live_answer(own),
            own.choice == "cant_tell",
        ),
    )
    feedback = union_all(
        select(score.trial_id.label("trial_id"), score.rater_id.label("rater_id")).where(
            score.trial_id.in_(in_batch), models.live_answer(score)
        ),
        select(pref.trial_b_id, pref.rater_id).where(pref.trial_b_id.in_(in_batch), *live),
        select(pref.trial_a_id, pref.rater_id).where(
            pref.trial_a_id.in_(in_batch), *live, declined_a
        ),
    ).subquery()
    from_rater = func.max(case((feedback.c.rater_id == bindparam("rater_id"), 1), else_=0))
    return select(
        feedback.c.trial_id, func.count(distinct(feedback.c.rater_id)), from_rater
    ).group_by(feedback.c.trial_id)


_BATCH_FEEDBACK = _batch_feedback_statement()


def batch_feedback_counts(
    db: Session, session_id: int, batch: int, rater_id: int | None = None
) -> dict[int, FeedbackCount]:
    """trial id -> the raters with live feedback on it (the module docstring's feedback),
    for the trials of the session's batch `batch` that have any ("can't tell" answers and
    skips do not count themselves; a trial missing from the result has none).

    Counted by the database in one aggregate over scores and both sides of preferences:
    loading every feedback row of a batch for each /next cost most of its time.
    """
    rows = db.execute(
        _BATCH_FEEDBACK,
        {
            "session_id": session_id,
            "batch": batch,
            "rater_id": -1 if rater_id is None else rater_id,
        },
    )
    return {
        int(trial_id): FeedbackCount(int(n_raters), bool(from_rater))
        for trial_id, n_raters, from_rater in rows
    }


NO_FEEDBACK = FeedbackCount(0, False)
