"""Batches: when one is complete, and the session's progress the raters and researcher see.

A batch is complete when all of its trials exist and are finished (done or failed) and
every done trial has feedback from at least `raters_per_trial` raters (a live score, or a
live preference other than "can't tell" with the trial as its B, or as its A from a rater
who declined the trial's own items; skips do not count: app.services.feedback_counts). Then the
session refits and
queues the next batch (`app.services.orchestrator`).
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services.feedback_counts import NO_FEEDBACK, batch_feedback_counts
from app.services.reads import current_batch
from app.services.restoring import shown_state
from app.services.session_config import SessionConfig


@dataclass(frozen=True)
class BatchProgress:
    """Where the session's newest batch stands."""

    batch_index: int | None
    n_trials: int  # trials the batch will have
    n_created: int
    n_finished: int  # done or failed
    n_failed: int
    n_need_feedback: int  # done trials still short of raters_per_trial raters
    complete: bool


def batch_progress(db: Session, session: models.LearningSession) -> BatchProgress:
    """Progress of the session's newest batch (see the module docstring)."""
    config = SessionConfig.model_validate(session.config)
    batch = current_batch(db, session.id)
    if batch is None:
        return BatchProgress(None, config.n_initial_trials, 0, 0, 0, 0, False)
    # Ids and states only: whole rows (with their JSON columns) cost most of this call,
    # which runs for every /next and every batch check.
    # A done trial without files is being re-simulated from its seed (an imported one,
    # app.services.restoring): not finished yet; once that failed (its error says why) it
    # can never be shown, so it counts as failed, or its batch would never complete.
    trials = [
        (row.id, shown_state(row.state, row.has_files, row.error))
        for row in db.execute(
            select(
                models.Trial.id,
                models.Trial.state,
                models.Trial.error,
                models.Trial.trajectory_path.is_not(None).label("has_files"),
            ).where(models.Trial.session_id == session.id, models.Trial.batch_index == batch)
        )
    ]
    expected = len(config.batch_range(batch))
    done = [trial_id for trial_id, state in trials if state == "done"]
    failed = [trial_id for trial_id, state in trials if state in ("failed", "unavailable")]
    counts = batch_feedback_counts(db, session.id, batch)
    short = sum(
        1
        for trial_id in done
        if counts.get(trial_id, NO_FEEDBACK).n_raters < config.raters_per_trial
    )
    complete = len(trials) == expected and len(done) + len(failed) == expected and short == 0
    return BatchProgress(
        batch, expected, len(trials), len(done) + len(failed), len(failed), short, complete
    )


def next_batch_exists(db: Session, session_id: int, after_batch: int) -> bool:
    """True if a batch newer than after_batch has been queued already."""
    newest = current_batch(db, session_id)
    return newest is not None and newest > after_batch
