"""Trial rows as the queue: queued → running → done | failed, the database row is the truth.

A trial is claimed by one conditional UPDATE (queued → running) that also takes its lease
(app.services.leases: this server process, until when), so two dispatchers can never run
the same trial, and its outcome is stored only under that lease. Failures: an
`InfrastructureError` (the worker could not do its job, the pool broke, a Ray worker died)
requeues the trial until it has been attempted `max_attempts` times; any other error from
the simulation fails the trial at once with its error text, and the session goes on. Rows
left "running" by a server that died are queued again once their leases lapse.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.db import models
from app.db.types import utc_now
from app.learning.jobs import policy_callable
from app.services import leases
from app.services.protocol import parameter_space, policy_from_row
from app.services.simulation import SimulationJob, TrialOutput


def add_trials(
    db: Session,
    *,
    session_id: int,
    policy_version_id: int,
    batch_index: int,
    first_index: int,
    contexts_m_per_s: Sequence[float],
    seeds: Sequence[int],
    noises: np.ndarray,
) -> list[models.Trial]:
    """Queue one batch: one row per (context, seed, noise (d,)), indices from first_index."""
    rows = []
    for k, (s, seed, z) in enumerate(zip(contexts_m_per_s, seeds, noises, strict=True)):
        rows.append(
            models.Trial(
                session_id=session_id,
                policy_version_id=policy_version_id,
                batch_index=batch_index,
                index_in_session=first_index + k,
                state="queued",
                seed=int(seed),
                context_true_m_per_s=float(s),
                policy_noise=[float(v) for v in z],
                attempts=0,
            )
        )
    db.add_all(rows)
    return rows


def claim_next(
    db: Session, owner: str, lease_s: float, skip: Collection[int] = ()
) -> models.Trial | None:
    """Take the oldest queued trial of an active session, not in `skip` (trials this
    process still runs): queued → running, attempts + 1, under `owner`'s lease for
    `lease_s` seconds."""
    query = (
        select(models.Trial.id)
        .join(models.LearningSession, models.LearningSession.id == models.Trial.session_id)
        .where(models.Trial.state == "queued", models.LearningSession.state == "active")
        .order_by(models.Trial.session_id, models.Trial.index_in_session)
        .limit(8)
    )
    if skip:
        query = query.where(models.Trial.id.not_in(list(skip)))
    candidates = db.scalars(query).all()
    for trial_id in candidates:
        claimed = db.execute(
            update(models.Trial)
            .where(models.Trial.id == trial_id, models.Trial.state == "queued")
            .values(
                state="running",
                started_at=utc_now(),
                attempts=models.Trial.attempts + 1,
                lease_owner=owner,
                lease_expires_at=leases.expiry(lease_s),
            )
        )
        db.commit()
        if claimed.rowcount:  # type: ignore[attr-defined]
            return db.get(models.Trial, trial_id)
    return None


def job_for(db: Session, trial: models.Trial) -> SimulationJob:
    """The worker's job for a claimed trial, from its row and its policy version."""
    policy = policy_from_row(db.get_one(models.PolicyVersion, trial.policy_version_id))
    return SimulationJob(
        trial_id=trial.id,
        context_true_m_per_s=trial.context_true_m_per_s,
        seed=trial.seed,
        policy=policy_callable(policy, parameter_space(), trial.policy_noise),
    )


def mark_done(
    db: Session,
    output: TrialOutput,
    claim: leases.Claim,
    trajectory: str,
    replay: str,
) -> bool:
    """Store a finished simulation on its row (running → done) if it still runs under
    `claim`, with the storage keys of its files (written first: `app.services.trial_files`).
    Returns whether it was stored."""
    result = db.execute(
        update(models.Trial)
        .where(models.Trial.id == output.trial_id, leases.held_under(claim))
        .values(
            state="done",
            params=output.params,
            context_estimated_m_per_s=output.context_estimated_m_per_s,
            metrics=output.metrics,
            trajectory_path=trajectory,
            replay_path=replay,
            error=None,
            finished_at=utc_now(),
            lease_owner=None,
            lease_expires_at=None,
        )
    )
    db.commit()
    return bool(result.rowcount)  # type: ignore[attr-defined]


def mark_error(
    db: Session,
    trial_id: int,
    error: str,
    *,
    retry: bool,
    max_attempts: int,
    claim: leases.Claim,
) -> str | None:
    """Record a failed attempt under `claim`: back to queued if `retry` and attempts
    remain, else failed. Returns the new state, or None when the trial no longer runs
    under that claim (nothing is stored)."""
    trial = db.scalar(
        select(models.Trial)
        .where(models.Trial.id == trial_id, leases.held_under(claim))
        .with_for_update()
    )
    if trial is None:
        db.rollback()
        return None
    state: models.TrialState = "queued" if retry and trial.attempts < max_attempts else "failed"
    trial.state = state
    trial.error = error
    trial.started_at = None if state == "queued" else trial.started_at
    trial.finished_at = utc_now() if state == "failed" else None
    trial.lease_owner = trial.lease_expires_at = None
    db.commit()
    return state


def counts_by_state(db: Session, session_id: int) -> dict[str, int]:
    """Number of the session's trials in each state (all four keys present)."""
    rows = db.execute(
        select(models.Trial.state, func.count())
        .where(models.Trial.session_id == session_id)
        .group_by(models.Trial.state)
    ).all()
    out = {"queued": 0, "running": 0, "done": 0, "failed": 0}
    out.update({str(state): int(n) for state, n in rows})
    return out
