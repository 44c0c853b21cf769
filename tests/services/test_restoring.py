"""Imported trials whose files are re-simulated: what counts as reproduced, and how a trial
that cannot be restored leaves its batch."""

from __future__ import annotations

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import models
from app.services import feedback, restoring, sessions
from app.services.batches import batch_progress
from app.services.session_config import SessionConfig
from app.services.simulation import TrialFiles, TrialOutput
from tests.factories import mark_done, trial_ids


def _output(trial: models.Trial, **metrics: object) -> TrialOutput:
    return TrialOutput(
        trial_id=trial.id,
        params=list(trial.params or []),
        context_estimated_m_per_s=trial.context_estimated_m_per_s,
        metrics={**(trial.metrics or {}), **metrics},
        files=TrialFiles(b"npz", b"{}", b"viser"),
        worker_s=1.0,
    )


def test_an_outcome_is_reproduced_to_rounding_and_a_crafted_one_is_not(db: Session) -> None:
    session = sessions.create_session(
        db, name="r", config=SessionConfig.model_validate({"n_initial_trials": 2, "max_trials": 2})
    )
    trial_id = db.scalars(
        select(models.Trial.id).where(models.Trial.session_id == session.id)
    ).first()
    assert trial_id is not None
    mark_done(db, [trial_id])
    db.execute(
        update(models.Trial)
        .where(models.Trial.id == trial_id)
        .values(metrics={"success": True, "peak_human_force_n": 12.5, "huge": 10**400})
    )
    db.commit()
    trial = db.get_one(models.Trial, trial_id)
    assert restoring.differences(trial, _output(trial)) == []
    assert (
        restoring.differences(
            trial, _output(trial, peak_human_force_n=12.5 * (1 + 1e-12), huge=10**400)
        )
        == []
    )
    assert restoring.differences(trial, _output(trial, peak_human_force_n=12.6)) == ["metrics"]
    # an integer no float holds differs from any other value; no OverflowError escapes
    assert restoring.differences(trial, _output(trial, huge=10**400 + 1)) == ["metrics"]


def test_a_trial_that_cannot_be_restored_counts_as_failed_so_its_batch_completes(
    db: Session,
) -> None:
    session = sessions.create_session(
        db,
        name="b",
        config=SessionConfig.model_validate(
            {"n_initial_trials": 3, "batch_size": 2, "max_trials": 5}
        ),
    )
    ids = trial_ids(db, session.id)
    mark_done(db, ids)
    rater, _ = sessions.add_rater(db, session=session, name="a")
    for k, trial_id in enumerate(ids[:2]):
        feedback.record_score(db, rater=rater, trial_id=trial_id, score=5, client_id=f"s{k}")
    db.execute(
        update(models.Trial)
        .where(models.Trial.id == ids[2])
        .values(trajectory_path=None, replay_path=None)
    )  # being restored: not finished
    db.commit()
    progress = batch_progress(db, session)
    assert (progress.n_finished, progress.complete) == (2, False)
    db.execute(
        update(models.Trial)
        .where(models.Trial.id == ids[2])
        .values(error="re-simulated from its seed, this trial did not reproduce its stored metrics")
    )
    db.commit()
    progress = batch_progress(db, session)
    assert (progress.n_finished, progress.n_failed, progress.complete) == (3, 1, True)
