"""Undo: withdraw the rater's last live answer (score, preference or skip), idempotently.

The answer row gets `withdrawn_at` and an `undos` row (with its own submission, so a
retried client id returns the same undo) names it; nothing is deleted. The kind of the
target comes from the table it was found in (app.services.feedback_kinds.ANSWER_TABLES),
not from a branch per kind. Undo writes through the ORM, inside the session's SAVEPOINT
(app.services.feedback_record.record_idempotently, with `orm=True`).
"""

from __future__ import annotations

from typing import cast

from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from app.db import models
from app.services.errors import ConflictError
from app.services.feedback_kinds import ANSWER_TABLES, AnswerRow, Stored, check_client_id
from app.services.feedback_record import now, record_idempotently, replay_or_conflict
from app.services.feedback_stored import answer_by_id, existing_submission


def _last_live_answer(db: Session, rater_id: int) -> tuple[str, AnswerRow] | None:
    """The rater's most recent answer that is still live (highest submission id), with
    its kind."""
    candidates: list[tuple[str, AnswerRow]] = []
    for kind, table in ANSWER_TABLES.items():
        row = cast(  # mypy joins the tables' rows to Base
            AnswerRow | None,
            db.scalar(
                select(table)
                .where(table.rater_id == rater_id, table.withdrawn_at.is_(None))
                .order_by(table.submission_id.desc())
                .limit(1)
            ),
        )
        if row is not None:
            candidates.append((kind, row))
    return max(candidates, key=lambda candidate: candidate[1].submission_id, default=None)


def undo_last(db: Session, *, rater: models.Rater, client_id: str, commit: bool = True) -> Stored:
    """Withdraw the rater's last live answer; 409 if there is none.

    Returns the withdrawn answer (kind, id and values) with created=True, or for a retried
    client id the undo as stored before.
    """
    check_client_id(client_id)
    expected = Stored("undo", 0, False)

    def target_of(undo: Stored) -> Stored:
        undo_row = db.get_one(models.Undo, undo.id)
        return answer_by_id(db, undo_row.target_kind, undo_row.target_id, created=False)

    def stage(_: Connection) -> Stored:
        previous = existing_submission(db, rater.id, client_id)
        if previous is not None:
            return target_of(replay_or_conflict(db, previous, expected))
        last = _last_live_answer(db, rater.id)
        if last is None:
            raise ConflictError("nothing to undo: the rater has no live answer")
        kind, target = last
        at = now()
        target.withdrawn_at = at
        submission = models.Submission(
            rater_id=rater.id, client_id=client_id, kind="undo", created_at=at
        )
        db.add(submission)
        db.flush()
        db.add(
            models.Undo(
                submission_id=submission.id,
                rater_id=rater.id,
                target_kind=kind,
                target_id=target.id,
                created_at=at,
            )
        )
        db.flush()
        return answer_by_id(db, kind, target.id, created=True)

    return record_idempotently(
        db, rater, client_id, expected, stage, commit=commit, orm=True, replayed=target_of
    )
