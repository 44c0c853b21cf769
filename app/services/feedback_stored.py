"""Read stored answers back: a rater's submission by its client id, and the answer
(`Stored`) a submission or an answer row stands for, of any kind (one lookup through
app.services.feedback_kinds.KINDS, no branch per kind).

These serve the retries and undo responses of app.services.feedback_record and
app.services.feedback_undo. Reads only: nothing here writes or commits.
"""

from __future__ import annotations

import dataclasses
from typing import cast

from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from app.db import models
from app.services.feedback_kinds import ANSWER_TABLES, KINDS, AnswerRow, Stored

_S = models.Submission
SUBMISSION_BY_CLIENT_ID = select(_S.id).where(
    _S.rater_id == bindparam("rater_id"), _S.client_id == bindparam("client_id")
)
"""The id of the rater's submission with a client id (bound: rater_id, client_id)."""


def existing_submission(db: Session, rater_id: int, client_id: str) -> models.Submission | None:
    submission_id = (
        db.connection()
        .execute(SUBMISSION_BY_CLIENT_ID, {"rater_id": rater_id, "client_id": client_id})
        .scalar()
    )
    return None if submission_id is None else db.get_one(models.Submission, submission_id)


def stored_answer(db: Session, submission: models.Submission) -> Stored:
    """The answer a submission row stands for (for retries and undo responses)."""
    kind = KINDS[submission.kind]
    row = db.scalars(select(kind.table).where(kind.table.submission_id == submission.id)).one()
    return kind.stored(row, created=False, submitted_at=submission.created_at)


def answer_by_id(db: Session, kind: str, row_id: int, *, created: bool) -> Stored:
    """The answer of row `row_id` of `kind`'s table (score, preference or skip), through
    its submission, with `created` as given."""
    # mypy joins the tables' rows to Base: the row is of the kind's table.
    row = cast(AnswerRow, db.get_one(ANSWER_TABLES[kind], row_id))
    submission = db.get_one(models.Submission, row.submission_id)
    return dataclasses.replace(stored_answer(db, submission), created=created)
