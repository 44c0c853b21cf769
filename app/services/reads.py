"""The session's newest things, read by many services and routes: newest batch, policy
version and reward fit (no other service is imported here, so anyone may use it)."""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import models


def current_batch(db: Session, session_id: int) -> int | None:
    """Index of the session's newest batch, None before any trial exists."""
    value = db.scalar(
        select(func.max(models.Trial.batch_index)).where(models.Trial.session_id == session_id)
    )
    return None if value is None else int(value)


def latest_policy(db: Session, session_id: int) -> models.PolicyVersion | None:
    """The session's newest policy version."""
    return db.scalar(
        select(models.PolicyVersion)
        .where(models.PolicyVersion.session_id == session_id)
        .order_by(models.PolicyVersion.version.desc())
        .limit(1)
    )


def latest_policy_version(db: Session, session_id: int) -> int | None:
    """The version number of the session's newest policy (None before the first); reads
    the one column (a whole policy row carries its mean, gains and covariance)."""
    value = db.scalar(
        select(func.max(models.PolicyVersion.version)).where(
            models.PolicyVersion.session_id == session_id
        )
    )
    return None if value is None else int(value)


def latest_fit(db: Session, session_id: int) -> models.RewardFit | None:
    """The session's newest reward fit."""
    return db.scalar(
        select(models.RewardFit)
        .where(models.RewardFit.session_id == session_id)
        .order_by(models.RewardFit.id.desc())
        .limit(1)
    )


def latest_latent_means(db: Session, session_id: int) -> dict[int, float]:
    """trial id -> posterior mean latent reward in the newest fit ({} before any fit)."""
    fit = latest_fit(db, session_id)
    if fit is None:
        return {}
    return {
        trial_id: mean
        for trial_id, mean in db.execute(
            select(models.LatentReward.trial_id, models.LatentReward.mean).where(
                models.LatentReward.reward_fit_id == fit.id
            )
        )
    }
