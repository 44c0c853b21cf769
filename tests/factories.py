"""Shared test factories: rows as the server would have written them."""

from __future__ import annotations

import datetime as dt
from collections.abc import Sequence

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import models


def mark_done(db: Session, trial_ids: Sequence[int]) -> None:
    """Mark trials done as a worker's result would (parameters, a success, file paths
    relative to the data root), without simulating: for tests of what happens after."""
    for trial_id in trial_ids:
        folder = f"trials/{trial_id:05d}"
        db.execute(
            update(models.Trial)
            .where(models.Trial.id == trial_id)
            .values(
                state="done",
                params=[1.0] * 7,
                metrics={"success": True},
                trajectory_path=f"{folder}/trajectory.npz",
                replay_path=f"{folder}/replay.viser",
                finished_at=dt.datetime.now(dt.UTC),
            )
        )
    db.commit()


def trial_ids(db: Session, session_id: int) -> list[int]:
    """The session's trial ids in their order."""
    return list(
        db.scalars(
            select(models.Trial.id)
            .where(models.Trial.session_id == session_id)
            .order_by(models.Trial.index_in_session)
        )
    )
