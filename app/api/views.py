"""Rows → response schemas (shared by the routers)."""

from __future__ import annotations

import hashlib
import hmac
from typing import Literal, Protocol, cast

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.api import schemas
from app.db import models
from app.services import queue, tasks
from app.services.batches import BatchProgress, batch_progress
from app.services.reads import latest_policy_version
from app.services.session_config import SessionConfig


def session_out(session: models.LearningSession, *, admin: bool) -> schemas.SessionOut:
    return schemas.SessionOut(
        id=session.id,
        name=session.name,
        state=cast(models.SessionState, session.state),  # the column's check constraint
        join_code=session.join_code if admin else None,
        created_at=session.created_at,
        config=SessionConfig.model_validate(session.config),
    )


def progress_out(
    db: Session, session: models.LearningSession, *, refitting: bool
) -> schemas.ProgressOut:
    """The progress block of a session, read from the database."""
    version = latest_policy_version(db, session.id)
    return progress_of(
        SessionConfig.model_validate(session.config),
        batch_progress(db, session),
        -1 if version is None else version,
        queue.counts_by_state(db, session.id),
        refitting=refitting,
    )


def progress_of(
    config: SessionConfig,
    progress: BatchProgress,
    policy_version: int,
    trial_counts: dict[str, int],
    *,
    refitting: bool,
) -> schemas.ProgressOut:
    """The progress block from figures already read (the status route has them all)."""
    return schemas.ProgressOut(
        batch_index=progress.batch_index,
        n_batches=config.n_batches,
        batch_trials=progress.n_trials,
        batch_created=progress.n_created,
        batch_finished=progress.n_finished,
        batch_failed=progress.n_failed,
        batch_need_feedback=progress.n_need_feedback,
        batch_complete=progress.complete,
        policy_version=policy_version,
        refitting=refitting,
        simulating=trial_counts["queued"] + trial_counts["running"] > 0,
    )


def pair_signature(secret: bytes, trial_a: int, trial_b: int) -> str:
    """HMAC-SHA256 of the ordered pair under the server's secret (32 hex characters).

    Pair replays are built on first request and fetched by viser's client, which cannot
    send a token; the signature limits builds to pairs the server handed out.
    """
    return hmac.new(secret, f"{trial_a}:{trial_b}".encode(), hashlib.sha256).hexdigest()[:32]


def pair_url(secret: bytes, trial_a: int, trial_b: int) -> str:
    """The signed URL of the A|B replay of (trial_a, trial_b)."""
    return (
        f"/api/pairs/{trial_a}/{trial_b}/replay.viser"
        f"?sig={pair_signature(secret, trial_a, trial_b)}"
    )


def upcoming_out(item: tasks.Item | None, secret: bytes) -> schemas.UpcomingOut | None:
    """The prefetch hint of a next item: the replay it will show."""
    if item is None:
        return None
    if item.kind == "compare":
        assert item.other_trial_id is not None
        url = pair_url(secret, item.other_trial_id, item.trial_id)
    else:
        url = f"/api/trials/{item.trial_id}/replay.viser"
    kind: Literal["rate", "compare"] = "compare" if item.kind == "compare" else "rate"
    return schemas.UpcomingOut(
        kind=kind,
        trial_id=item.trial_id,
        other_trial_id=item.other_trial_id,
        replay_url=url,
        view_url=view_url(item.trial_id, item.other_trial_id),
    )


def view_url(trial_id: int, other_trial_id: int | None) -> str:
    """The URL of the view (camera, events, watch time) of a trial's replay, or of the A|B
    replay with A = other_trial_id, B = trial_id."""
    if other_trial_id is None:
        return f"/api/trials/{trial_id}/view"
    return f"/api/pairs/{other_trial_id}/{trial_id}/view"


class _BriefColumns(Protocol):
    id: int
    index_in_session: int
    batch_index: int
    state: models.TrialState


def trial_brief_of(db: Session, trial_id: int) -> schemas.TrialBrief:
    """The brief of a trial read by id: four columns, not the whole row (its JSON
    columns are most of the cost of loading a trial, and /next needs one or two)."""
    row = db.execute(
        select(
            models.Trial.id,
            models.Trial.index_in_session,
            models.Trial.batch_index,
            models.Trial.state,
        ).where(models.Trial.id == trial_id)
    ).one()
    return trial_brief(row)


def trial_brief(trial: _BriefColumns) -> schemas.TrialBrief:
    done = trial.state == "done"
    return schemas.TrialBrief(
        id=trial.id,
        index_in_session=trial.index_in_session,
        batch_index=trial.batch_index,
        state=trial.state,
        replay_url=f"/api/trials/{trial.id}/replay.viser" if done else None,
        force_url=f"/api/trials/{trial.id}/force" if done else None,
    )


def feedback_rows(
    db: Session, trial_id: int, *, only_rater: int | None = None
) -> list[schemas.FeedbackRow]:
    """Every score and preference about a trial, live or withdrawn, oldest first; only the
    rater `only_rater`'s when given (and then without saying which were repeats)."""
    rows: list[schemas.FeedbackRow] = []
    trial = db.get_one(models.Trial, trial_id)
    names: dict[int, str] = {
        rater_id: name
        for rater_id, name in db.execute(
            select(models.Rater.id, models.Rater.name).where(
                models.Rater.session_id == trial.session_id
            )
        )
    }
    scores = select(models.Score).where(models.Score.trial_id == trial_id)
    prefs = select(models.Preference).where(
        (models.Preference.trial_a_id == trial_id) | (models.Preference.trial_b_id == trial_id)
    )
    if only_rater is not None:
        scores = scores.where(models.Score.rater_id == only_rater)
        prefs = prefs.where(models.Preference.rater_id == only_rater)
    for s in db.scalars(scores):
        rows.append(
            schemas.FeedbackRow(
                kind="score",
                id=s.id,
                rater_id=s.rater_id,
                rater_name=names.get(s.rater_id, "?"),
                score=s.score,
                created_at=s.created_at,
                withdrawn_at=s.withdrawn_at,
                repeat_of=s.repeat_of_id if only_rater is None else None,
            )
        )
    for p in db.scalars(prefs):
        rows.append(
            schemas.FeedbackRow(
                kind="preference",
                id=p.id,
                rater_id=p.rater_id,
                rater_name=names.get(p.rater_id, "?"),
                choice=p.choice,
                trial_a=p.trial_a_id,
                trial_b=p.trial_b_id,
                created_at=p.created_at,
                withdrawn_at=p.withdrawn_at,
                repeat_of=p.repeat_of_id if only_rater is None else None,
            )
        )
    return sorted(rows, key=lambda r: r.created_at)
