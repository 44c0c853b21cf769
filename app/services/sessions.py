"""Learning sessions and their raters: create, join, status, pause and resume."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import models
from app.services import queue, tokens
from app.services.batches import BatchProgress, batch_progress
from app.services.errors import ConflictError
from app.services.protocol import parameter_space
from app.services.reads import latest_policy
from app.services.refits import policy_to_json, queue_batch
from app.services.session_config import SessionConfig


@dataclass(frozen=True)
class Bounds:
    """The server's bounds on open (active or paused) sessions and on their queued trials
    (`Settings.max_open_sessions`, `Settings.max_queued_trials`)."""

    max_open_sessions: int
    max_queued_trials: int


def check_room(db: Session, bounds: Bounds, *, new_trials: int) -> None:
    """Refuse (ConflictError) one more open session, or `new_trials` more queued trials,
    past the server's bounds: an admin's script in a loop must not fill the queue for
    days."""
    max_open_sessions, max_queued_trials = bounds.max_open_sessions, bounds.max_queued_trials
    n_open = (
        db.scalar(
            select(func.count())
            .select_from(models.LearningSession)
            .where(models.LearningSession.state.in_(("active", "paused")))
        )
        or 0
    )
    if n_open >= max_open_sessions:
        raise ConflictError(
            f"the server has {n_open} open sessions (max_open_sessions "
            f"{max_open_sessions}): finish one first"
        )
    n_queued = (
        db.scalar(  # a finished session's queued trials never run: not counted
            select(func.count())
            .select_from(models.Trial)
            .join(models.LearningSession, models.LearningSession.id == models.Trial.session_id)
            .where(
                models.Trial.state == "queued",
                models.LearningSession.state.in_(("active", "paused")),
            )
        )
        or 0
    )
    # Imported done trials wait for their files to be re-simulated whatever their session's
    # state (app.services.restoring): work for the same pool, so counted too.
    n_restoring = (
        db.scalar(
            select(func.count())
            .select_from(models.Trial)
            .where(
                models.Trial.state == "done",
                models.Trial.trajectory_path.is_(None),
                models.Trial.error.is_(None),
            )
        )
        or 0
    )
    if n_queued + n_restoring + new_trials > max_queued_trials:
        raise ConflictError(
            f"{new_trials} more trials would pass the server's "
            f"{max_queued_trials} queued trials (max_queued_trials; "
            f"{n_queued} are queued now and {n_restoring} imported ones wait to be "
            "re-simulated)"
        )


def create_session(db: Session, *, name: str, config: SessionConfig) -> models.LearningSession:
    """A new session with its initial policy (version 0) and its initial batch queued."""
    session = models.LearningSession(
        name=name,
        config=config.model_dump(mode="json"),
        join_code=tokens.new_join_code(),
        state="active",
    )
    db.add(session)
    db.flush()
    initial = policy_to_json(parameter_space().initial_policy())
    policy = models.PolicyVersion(
        session_id=session.id,
        version=0,
        mean_offset=initial["mean_offset"],
        gains=initial["gains"],
        covariance=initial["covariance"],
        reward_fit_id=None,
        update_report=None,
    )
    db.add(policy)
    db.flush()
    queue_batch(db, session, policy, 0)
    db.commit()
    return session


def add_rater(
    db: Session,
    *,
    session: models.LearningSession,
    name: str,
    synthetic: bool = False,
    max_raters: int | None = None,
) -> tuple[models.Rater, str]:
    """A new rater of the session and its bearer token (shown once, stored hashed).

    With `max_raters`, refuses (ConflictError) when the session has that many raters
    already; `db` is a writer's session, so concurrent joins are counted one at a time."""
    if max_raters is not None:
        n = (
            db.scalar(
                select(func.count())
                .select_from(models.Rater)
                .where(models.Rater.session_id == session.id)
            )
            or 0
        )
        if n >= max_raters:
            raise ConflictError(
                f"session {session.id} has its {max_raters} raters (max_raters): ask the researcher"
            )
    token = tokens.new_token()
    rater = models.Rater(
        session_id=session.id,
        name=name,
        token_hash=tokens.hash_token(token),
        is_synthetic=synthetic,
    )
    db.add(rater)
    db.commit()
    return rater, token


def set_state(
    db: Session, session: models.LearningSession, state: str, bounds: Bounds | None = None
) -> None:
    """Pause, resume or finish a session. With `bounds`, reopening a finished session is
    bounded as creating one is (`check_room`, its queued trials the new ones)."""
    if state not in ("active", "paused", "finished"):
        raise ValueError(f"state must be active, paused or finished, got {state!r}")
    if bounds is not None and session.state == "finished" and state != "finished":
        queued = (
            db.scalar(
                select(func.count())
                .select_from(models.Trial)
                .where(models.Trial.session_id == session.id, models.Trial.state == "queued")
            )
            or 0
        )
        check_room(db, bounds, new_trials=queued)
    session.state = state
    db.commit()


@dataclass(frozen=True)
class SessionStatus:
    """What the status route reports (plain values)."""

    config: SessionConfig
    policy_version: int
    progress: BatchProgress
    trial_counts: dict[str, int]
    feedback_counts: dict[str, int]
    n_raters: int
    n_fits: int
    refitting: bool


def feedback_counts(db: Session, session_id: int) -> dict[str, int]:
    """Live scores, live preferences (by choice), skips of the session, and its live
    blinded repeats ("repeats", scores and preferences: not counted among them)."""
    scores = (
        db.scalar(
            select(func.count())
            .select_from(models.Score)
            .join(models.Trial, models.Trial.id == models.Score.trial_id)
            .where(models.Trial.session_id == session_id, models.live_answer(models.Score))
        )
        or 0
    )
    out: dict[str, Any] = {"scores": int(scores)}
    for choice, n in db.execute(
        select(models.Preference.choice, func.count())
        .where(models.Preference.session_id == session_id, models.live_answer(models.Preference))
        .group_by(models.Preference.choice)
    ):
        out[f"preferences_{choice}"] = int(n)
    out["preferences"] = sum(v for k, v in out.items() if k.startswith("preferences_"))
    out["skips"] = int(
        db.scalar(
            select(func.count())
            .select_from(models.Skip)
            .join(models.Trial, models.Trial.id == models.Skip.trial_id)
            .where(models.Trial.session_id == session_id, models.Skip.withdrawn_at.is_(None))
        )
        or 0
    )
    out["repeats"] = int(
        (
            db.scalar(
                select(func.count())
                .select_from(models.Score)
                .join(models.Trial, models.Trial.id == models.Score.trial_id)
                .where(models.Trial.session_id == session_id, models.live_repeat(models.Score))
            )
            or 0
        )
        + (
            db.scalar(
                select(func.count())
                .select_from(models.Preference)
                .where(
                    models.Preference.session_id == session_id,
                    models.live_repeat(models.Preference),
                )
            )
            or 0
        )
    )
    return out


def status(db: Session, session: models.LearningSession, *, refitting: bool) -> SessionStatus:
    """The session's current policy version, batch progress, counts and refit state."""
    policy = latest_policy(db, session.id)
    return SessionStatus(
        config=SessionConfig.model_validate(session.config),
        policy_version=-1 if policy is None else policy.version,
        progress=batch_progress(db, session),
        trial_counts=queue.counts_by_state(db, session.id),
        feedback_counts=feedback_counts(db, session.id),
        n_raters=int(
            db.scalar(
                select(func.count())
                .select_from(models.Rater)
                .where(models.Rater.session_id == session.id)
            )
            or 0
        ),
        n_fits=int(
            db.scalar(
                select(func.count())
                .select_from(models.RewardFit)
                .where(models.RewardFit.session_id == session.id)
            )
            or 0
        ),
        refitting=refitting,
    )
