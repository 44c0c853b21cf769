"""Leases on running trials (app.services.leases): a claim takes one, only its owner stores
the outcome, only lapsed ones are queued again, and a clean stop releases its own."""

from __future__ import annotations

import datetime as dt

from sqlalchemy.orm import Session

from app.db import models
from app.db.types import utc_now
from app.services import leases, queue, sessions
from app.services.session_config import SessionConfig
from app.services.simulation import TrialFiles, TrialOutput
from tests.factories import trial_ids

LEASE_S = 15.0


def _session(db: Session, n: int = 3) -> list[int]:
    session = sessions.create_session(
        db,
        name="leases",
        config=SessionConfig.model_validate({"n_initial_trials": n, "max_trials": n}),
    )
    return trial_ids(db, session.id)


def _output(trial_id: int) -> TrialOutput:
    return TrialOutput(
        trial_id=trial_id,
        params=[1.0] * 7,
        context_estimated_m_per_s=0.3,
        metrics={"success": True},
        files=TrialFiles(b"npz", b"{}", b"viser"),
        worker_s=1.0,
    )


def _store(db: Session, trial_id: int, claim: leases.Claim) -> bool:
    return queue.mark_done(db, _output(trial_id), claim, "t/trajectory.npz", "t/replay.viser")


def test_a_claim_takes_a_lease_for_its_owner_that_lasts_lease_s(db: Session) -> None:
    ids = _session(db)
    before = utc_now()
    trial = queue.claim_next(db, "server-a", LEASE_S)
    assert trial is not None and trial.id == ids[0]
    db.refresh(trial)
    assert (trial.state, trial.lease_owner, trial.attempts) == ("running", "server-a", 1)
    assert trial.lease_expires_at is not None
    lasts = (trial.lease_expires_at - before).total_seconds()
    assert LEASE_S - 1 < lasts < LEASE_S + 1


def test_only_the_claim_that_runs_a_trial_stores_its_outcome(db: Session) -> None:
    ids = _session(db)
    trial = queue.claim_next(db, "server-a", LEASE_S)
    assert trial is not None
    mine = leases.Claim("server-a", 1)
    assert not _store(db, trial.id, leases.Claim("server-b", 1))  # not b's
    assert not _store(db, trial.id, leases.Claim("server-a", 2))  # not this claim
    assert (
        queue.mark_error(
            db, trial.id, "x", retry=True, max_attempts=3, claim=leases.Claim("server-b", 1)
        )
        is None
    )
    db.expire_all()
    row = db.get_one(models.Trial, ids[0])
    assert (row.state, row.metrics, row.error) == ("running", None, None)
    assert _store(db, trial.id, mine)
    db.expire_all()
    row = db.get_one(models.Trial, ids[0])
    assert (row.state, row.trajectory_path, row.lease_owner) == ("done", "t/trajectory.npz", None)
    assert not _store(db, trial.id, mine)  # stored once: it is no longer running


def test_an_earlier_claim_of_the_same_server_cannot_store_on_a_later_one(db: Session) -> None:
    ids = _session(db, 2)
    first = queue.claim_next(db, "server-a", LEASE_S)
    assert first is not None and first.id == ids[0]
    assert (
        queue.mark_error(
            db, ids[0], "lost", retry=True, max_attempts=3, claim=leases.Claim("server-a", 1)
        )
        == "queued"
    )
    # the trial this process still runs is skipped; once it is not, it is claimed again
    other = queue.claim_next(db, "server-a", LEASE_S, skip={ids[0]})
    assert other is not None and other.id == ids[1]
    again = queue.claim_next(db, "server-a", LEASE_S)
    assert again is not None and again.id == ids[0] and again.attempts == 2
    assert not _store(db, ids[0], leases.Claim("server-a", 1))  # the stale run
    assert _store(db, ids[0], leases.Claim("server-a", 2))


def test_only_lapsed_leases_are_queued_again_and_renewal_keeps_a_lease(db: Session) -> None:
    ids = _session(db)
    a = queue.claim_next(db, "server-a", LEASE_S)
    b = queue.claim_next(db, "server-b", LEASE_S)
    assert a is not None and b is not None
    later = utc_now() + dt.timedelta(seconds=LEASE_S / 2)
    assert leases.requeue_expired(db, later) == []  # neither has lapsed yet
    lapsed = utc_now() + dt.timedelta(seconds=LEASE_S + 1)
    # a renews its lease (as its server does every lease_s / 3) from a moment later on;
    # a lease on a trial its owner no longer runs is not renewed
    assert leases.renew(db, "server-a", 2 * LEASE_S, set()) == 0
    assert leases.renew(db, "server-a", 2 * LEASE_S, {a.id, b.id}) == 1
    assert leases.requeue_expired(db, lapsed) == [b.id]
    db.expire_all()
    assert [db.get_one(models.Trial, t).state for t in ids] == ["running", "queued", "queued"]
    requeued = db.get_one(models.Trial, b.id)
    assert (requeued.lease_owner, requeued.started_at, requeued.attempts) == (None, None, 1)


def test_a_running_trial_without_a_lease_counts_as_lapsed(db: Session) -> None:
    ids = _session(db, 2)
    row = db.get_one(models.Trial, ids[0])
    row.state = "running"  # as a server before leases left it
    db.commit()
    assert leases.requeue_expired(db) == [ids[0]]


def test_a_clean_stop_releases_its_own_leases_only(db: Session) -> None:
    _session(db)
    a = queue.claim_next(db, "server-a", LEASE_S)
    b = queue.claim_next(db, "server-b", LEASE_S)
    assert a is not None and b is not None
    assert leases.release(db, "server-a") == 1
    db.expire_all()
    assert db.get_one(models.Trial, a.id).state == "queued"
    assert db.get_one(models.Trial, b.id).lease_owner == "server-b"
    again = queue.claim_next(db, "server-c", LEASE_S)
    assert again is not None and again.id == a.id and again.attempts == 2


def test_owner_ids_differ_between_calls() -> None:
    assert leases.owner_id() != leases.owner_id()
