"""Leases on running trials: which server process runs a trial, and until when.

A trial is claimed (queued → running, `queue.claim_next`) with a lease: `lease_owner`, the
claiming server process (`owner_id()`: host, process id, a random tag), and
`lease_expires_at`, now + `lease_s`. While the trial runs, wherever its worker is (a local
process or a Ray node), its server renews the lease every `lease_s / 3` (`renew`). The
trial's outcome is stored only by the lease's owner while it is running
(`held_by(owner)`), so a server whose lease lapsed, and whose trial was claimed again,
cannot store it a second time.

What ends a lease:
- the trial's outcome is stored (done, failed, or requeued after an infrastructure error);
- its server stops cleanly: its running trials are queued again at once (`release`);
- it lapses: its server died (a crash, a SIGKILL, a lost machine) and renews nothing. A
  lapsed lease's trial is queued again (`requeue_expired`) at the next start and, while a
  server runs, at every renewal. A restart therefore waits out the dead server's leases
  (at most `lease_s`) instead of requeueing trials that may still run on another machine.

Rows from before leases (no owner, no expiry) count as lapsed.
"""

from __future__ import annotations

import datetime as dt
import os
import secrets
import socket
from collections.abc import Collection
from dataclasses import dataclass

from sqlalchemy import ColumnElement, and_, or_, update
from sqlalchemy.orm import Session

from app.db import models
from app.db.types import utc_now

DEFAULT_LEASE_S = 15.0
OWNER_MAX_CHARS = 200  # models.Trial.lease_owner


def owner_id() -> str:
    """A name for this server process that no other process has had: host:pid:tag."""
    return f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(4)}"[:OWNER_MAX_CHARS]


def expiry(lease_s: float, now: dt.datetime | None = None) -> dt.datetime:
    """When a lease taken or renewed `now` lapses."""
    return (now or utc_now()) + dt.timedelta(seconds=lease_s)


@dataclass(frozen=True)
class Claim:
    """One claim of a trial: the server process that made it and the attempt it started
    (`Trial.attempts` after the claim). A store names the claim it is the outcome of, so
    the outcome of an earlier claim of the same process never lands on a later one."""

    owner: str
    attempt: int


def held_by(owner: str) -> ColumnElement[bool]:
    """The trial is running under `owner`'s lease."""
    return and_(models.Trial.state == "running", models.Trial.lease_owner == owner)


def held_under(claim: Claim) -> ColumnElement[bool]:
    """The trial is running under this very claim (the condition of every store)."""
    return and_(held_by(claim.owner), models.Trial.attempts == claim.attempt)


def _lapsed(now: dt.datetime) -> ColumnElement[bool]:
    return and_(
        models.Trial.state == "running",
        or_(models.Trial.lease_expires_at.is_(None), models.Trial.lease_expires_at < now),
    )


_QUEUED_AGAIN = {
    "state": "queued",
    "started_at": None,
    "lease_owner": None,
    "lease_expires_at": None,
}


def renew(db: Session, owner: str, lease_s: float, trial_ids: Collection[int]) -> int:
    """Extend by `lease_s` from now the leases `owner` holds on `trial_ids` (the trials it
    is running: a lease it holds on a trial it no longer runs is left to lapse); returns
    how many."""
    if not trial_ids:
        return 0
    result = db.execute(
        update(models.Trial)
        .where(held_by(owner), models.Trial.id.in_(list(trial_ids)))
        .values(lease_expires_at=expiry(lease_s))
    )
    db.commit()
    return int(result.rowcount or 0)  # type: ignore[attr-defined]


def requeue_expired(db: Session, now: dt.datetime | None = None) -> list[int]:
    """Queue again every running trial whose lease lapsed (or that has none); returns their
    ids. Their attempts stay counted (`max_trial_attempts`)."""
    ids = list(
        db.scalars(
            update(models.Trial)
            .where(_lapsed(now or utc_now()))
            .values(**_QUEUED_AGAIN)
            .returning(models.Trial.id)
        )
    )
    db.commit()
    return ids


def release(db: Session, owner: str) -> int:
    """Queue again the trials `owner` runs (a clean stop: they run again at the next start,
    with no lease to wait out); returns how many."""
    result = db.execute(update(models.Trial).where(held_by(owner)).values(**_QUEUED_AGAIN))
    db.commit()
    return int(result.rowcount or 0)  # type: ignore[attr-defined]
