"""Record raters' answers: scores, preferences, skips, undo. Idempotent, never deleting.

Every answer is one `submissions` row (unique per rater and client-made id) plus its
feedback row, committed in one transaction before the caller acknowledges it. A retry with
the same client id returns the stored answer and stores nothing new; the same client id for
a different answer is a conflict. A new score for a trial the rater already scored (an
edit) withdraws the old row and points it at the new one; undo withdraws the rater's last
live answer and records an `undos` row. Nothing is ever deleted.

Each `record_*` / `undo_last` runs inside a SAVEPOINT and, by default, commits. With
`commit=False` it leaves the commit to the caller (the server's group writer,
`app.services.writing.GroupWriter`, commits several answers in one transaction); a
rejected answer (a DomainError, app/services/errors.py) or a lost unique-constraint race
then rolls back only its own savepoint, never the other answers of the group. The hot path
(scores, preferences, skips) uses SQLAlchemy Core statements: no ORM objects are built for it.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from sqlalchemy import (
    Connection,
    CursorResult,
    bindparam,
    insert,
    select,
    update,
)
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.db import models
from app.learning.choices import PREFERENCE_CHOICES, PreferenceChoice
from app.services.errors import ConflictError, InvalidError, NotFoundError

Choice = PreferenceChoice
CHOICES: tuple[str, ...] = PREFERENCE_CHOICES
MAX_CLIENT_ID_LENGTH = 100
Timing = tuple[float | None, float | None]
"""(served_to_answer_s, watch_s) of an answer (app.services.watching); (None, None) when
not measured."""


@dataclass(frozen=True)
class Stored:
    """An answer as stored: kind, its row id, whether this call created it, the values."""

    kind: str
    id: int
    created: bool
    trial_id: int | None = None
    other_trial_id: int | None = None
    score: int | None = None
    choice: str | None = None
    submitted_at: dt.datetime | None = None


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _check_client_id(client_id: str) -> None:
    if not client_id or len(client_id) > MAX_CLIENT_ID_LENGTH:
        raise InvalidError(f"client_id must be 1 to {MAX_CLIENT_ID_LENGTH} characters")


# Prepared Core statements of the hot path (built once; values bound per call). They run
# on the session's connection, inside its transaction and savepoints.
_S, _T, _SC, _P = models.Submission, models.Trial, models.Score, models.Preference
_SUBMISSION_BY_CLIENT_ID = select(_S.id).where(
    _S.rater_id == bindparam("rater_id"), _S.client_id == bindparam("client_id")
)
_TRIAL_CHECK = select(_T.session_id, _T.state).where(_T.id == bindparam("trial_id"))
# A score's reads in one statement: the submission with its client id (a retry), the
# trial's session and state (NULL: no such trial), the rater's live score on it (an edit).
_SCORE_LOOKUP = select(
    _SUBMISSION_BY_CLIENT_ID.scalar_subquery(),
    select(_T.session_id).where(_T.id == bindparam("trial_id")).scalar_subquery(),
    select(_T.state).where(_T.id == bindparam("trial_id")).scalar_subquery(),
    select(_SC.id)
    .where(
        _SC.rater_id == bindparam("rater_id"),
        _SC.trial_id == bindparam("trial_id"),
        _SC.withdrawn_at.is_(None),
    )
    .scalar_subquery(),
)
_LIVE_PREFERENCE = select(_P.id).where(
    _P.rater_id == bindparam("rater_id"),
    _P.trial_a_id == bindparam("trial_a"),
    _P.trial_b_id == bindparam("trial_b"),
    _P.withdrawn_at.is_(None),
)
_INSERT_SUBMISSION = insert(_S)
_INSERT_SKIP = insert(models.Skip)
_INSERT: dict[type[models.Score] | type[models.Preference], Any] = {
    table: insert(table) for table in (_SC, _P)
}
_WITHDRAW: dict[type[models.Score] | type[models.Preference], Any] = {
    table: update(table)
    .where(table.id == bindparam("live_id"))
    .values(withdrawn_at=bindparam("at"))
    for table in (_SC, _P)
}
_LINK: dict[type[models.Score] | type[models.Preference], Any] = {
    table: update(table)
    .where(table.id == bindparam("live_id"))
    .values(replaced_by_id=bindparam("new_id"))
    for table in (_SC, _P)
}


def _trial_for(c: Connection, rater: models.Rater, trial_id: int, field: str) -> None:
    """The trial, checked: it exists (404), is in the rater's session (422), is done (409)."""
    row = c.execute(_TRIAL_CHECK, {"trial_id": trial_id}).first()
    _check_trial(row, rater, trial_id, field)


def _check_trial(row: Sequence[Any] | None, rater: models.Rater, trial_id: int, field: str) -> None:
    """Checks of a (session_id, state, ...) row of the trial; see `_trial_for`."""
    if row is None:
        raise NotFoundError(f"{field}: trial {trial_id} does not exist")
    session_id, state = row[0], row[1]
    if session_id != rater.session_id:
        raise InvalidError(f"{field}: trial {trial_id} belongs to another session")
    if state != "done":
        raise ConflictError(
            f"{field}: trial {trial_id} is {state}, not done; "
            "feedback is taken only on finished trials"
        )


def _existing_submission(db: Session, rater_id: int, client_id: str) -> models.Submission | None:
    submission_id = (
        db.connection()
        .execute(_SUBMISSION_BY_CLIENT_ID, {"rater_id": rater_id, "client_id": client_id})
        .scalar()
    )
    return None if submission_id is None else db.get_one(models.Submission, submission_id)


def stored_answer(db: Session, submission: models.Submission) -> Stored:
    """The answer a submission row stands for (for retries and undo responses)."""
    kind = submission.kind
    when = submission.created_at
    if kind == "score":
        s = db.scalars(
            select(models.Score).where(models.Score.submission_id == submission.id)
        ).one()
        return Stored("score", s.id, False, trial_id=s.trial_id, score=s.score, submitted_at=when)
    if kind == "preference":
        p = db.scalars(
            select(models.Preference).where(models.Preference.submission_id == submission.id)
        ).one()
        return Stored(
            "preference",
            p.id,
            False,
            trial_id=p.trial_a_id,
            other_trial_id=p.trial_b_id,
            choice=p.choice,
            submitted_at=when,
        )
    if kind == "skip":
        k = db.scalars(select(models.Skip).where(models.Skip.submission_id == submission.id)).one()
        return Stored(
            "skip",
            k.id,
            False,
            trial_id=k.trial_id,
            other_trial_id=k.other_trial_id,
            submitted_at=when,
        )
    u = db.scalars(select(models.Undo).where(models.Undo.submission_id == submission.id)).one()
    return Stored("undo", u.id, False, trial_id=None, choice=u.target_kind, submitted_at=when)


def _replay_or_conflict(db: Session, submission: models.Submission, expected: Stored) -> Stored:
    """A retried client id: the stored answer if it is the same answer, else 409."""
    stored = stored_answer(db, submission)
    same = (
        stored.kind == expected.kind
        and stored.trial_id == expected.trial_id
        and stored.other_trial_id == expected.other_trial_id
        and stored.score == expected.score
        and stored.choice == expected.choice
    )
    if expected.kind == "undo":
        same = stored.kind == "undo"
    if not same:
        raise ConflictError(
            f"client_id {submission.client_id!r} was already used for "
            f"another answer ({stored.kind})"
        )
    return stored


@contextmanager
def _savepoint(c: Connection) -> Iterator[None]:
    """A SAVEPOINT around Core-only writes, as plain SQL (SQLite and PostgreSQL alike):
    SQLAlchemy's `Connection.begin_nested` compiles its SAVEPOINT clause anew every time.
    An exception rolls back to it; the transaction goes on."""
    c.exec_driver_sql("SAVEPOINT answer")
    try:
        yield
    except BaseException:
        c.exec_driver_sql("ROLLBACK TO SAVEPOINT answer")
        c.exec_driver_sql("RELEASE SAVEPOINT answer")
        raise
    c.exec_driver_sql("RELEASE SAVEPOINT answer")


def _record(
    db: Session,
    rater: models.Rater,
    client_id: str,
    expected: Stored,
    stage: Callable[[Connection], Stored],
    *,
    commit: bool,
    orm: bool = False,
    replayed: Callable[[Stored], Stored] = lambda stored: stored,
) -> Stored:
    """Run `stage` (checks and writes, no commit) inside a SAVEPOINT, then commit unless
    `commit` is False (the caller commits, e.g. a group of answers at once).

    A DomainError rolls back the savepoint only. On a unique-constraint race with the same
    client id (another transaction stored it first) the savepoint (or, at commit, the
    transaction) is rolled back and the stored answer is returned (`replayed` maps it to
    the response, for undo), or 409 for a different answer.

    `orm`: the stage writes through the ORM (undo), so the savepoint is the session's; the
    Core stages take a plain-SQL savepoint (`_savepoint`), which costs a quarter as much.
    """
    try:
        connection = db.connection()
        with db.begin_nested() if orm else _savepoint(connection):
            stored = stage(connection)
        if commit:
            db.commit()
    except IntegrityError:
        if commit:
            db.rollback()
        submission = _existing_submission(db, rater.id, client_id)
        if submission is None:
            raise
        return replayed(_replay_or_conflict(db, submission, expected))
    return stored


def _insert_submission(
    c: Connection,
    rater: models.Rater,
    client_id: str,
    kind: str,
    now: dt.datetime,
    timing: Timing = (None, None),
) -> int:
    served_to_answer_s, watch_s = timing
    result = c.execute(
        _INSERT_SUBMISSION,
        {
            "rater_id": rater.id,
            "client_id": client_id,
            "kind": kind,
            "created_at": now,
            "served_to_answer_s": served_to_answer_s,
            "watch_s": watch_s,
        },
    )
    return _new_id(result)


def _new_id(result: CursorResult[Any]) -> int:
    """The primary key of the row a one-row INSERT made."""
    key = result.inserted_primary_key
    assert key is not None
    return int(key[0])


def _supersede(
    c: Connection,
    rater: models.Rater,
    client_id: str,
    kind: str,
    table: type[models.Score] | type[models.Preference],
    live_id: int | None,
    now: dt.datetime,
    values: dict[str, Any],
    timing: Timing,
) -> int:
    """Add the submission and the new answer row (`values` + submission, rater, time); the
    rater's live answer to the same item (`live_id`, if any) is withdrawn first (the
    database allows one live answer) and then pointed at its replacement. Returns the new
    row's id. Not committed here."""
    submission_id = _insert_submission(c, rater, client_id, kind, now, timing)
    withdraw, link = _WITHDRAW[table], _LINK[table]
    if live_id is not None:
        c.execute(withdraw, {"live_id": live_id, "at": now})
    result = c.execute(
        _INSERT[table],
        {**values, "submission_id": submission_id, "rater_id": rater.id, "created_at": now},
    )
    row_id = _new_id(result)
    if live_id is not None:
        c.execute(link, {"live_id": live_id, "new_id": row_id})
    return row_id


def record_score(
    db: Session,
    *,
    rater: models.Rater,
    trial_id: int,
    score: int,
    client_id: str,
    commit: bool = True,
    timing: Timing = (None, None),
) -> Stored:
    """Store a 1-10 score (an edit if the rater scored this trial before), with its
    `timing` (served_to_answer_s, watch_s) on the submission row."""
    _check_client_id(client_id)
    if isinstance(score, bool) or not isinstance(score, int) or not 1 <= score <= 10:
        raise InvalidError(f"score must be an integer from 1 to 10, got {score!r}")
    expected = Stored("score", 0, False, trial_id=trial_id, score=score)

    def stage(c: Connection) -> Stored:
        previous_id, session_id, state, live_id = c.execute(
            _SCORE_LOOKUP, {"rater_id": rater.id, "client_id": client_id, "trial_id": trial_id}
        ).one()
        if previous_id is not None:
            return _replay_or_conflict(db, db.get_one(models.Submission, previous_id), expected)
        _check_trial(None if session_id is None else (session_id, state), rater, trial_id, "trial")
        now = _now()
        row_id = _supersede(
            c,
            rater,
            client_id,
            "score",
            models.Score,
            live_id,
            now,
            {"trial_id": trial_id, "score": score},
            timing,
        )
        return Stored("score", row_id, True, trial_id=trial_id, score=score, submitted_at=now)

    return _record(db, rater, client_id, expected, stage, commit=commit)


def record_preference(
    db: Session,
    *,
    rater: models.Rater,
    trial_a: int,
    trial_b: int,
    choice: str,
    client_id: str,
    commit: bool = True,
    timing: Timing = (None, None),
) -> Stored:
    """Store A / B / equal / can't tell for the ordered pair (trial_a, trial_b), with its
    `timing` (served_to_answer_s, watch_s) on the submission row."""
    _check_client_id(client_id)
    if choice not in CHOICES:
        raise InvalidError(f"choice must be one of {', '.join(CHOICES)}, got {choice!r}")
    if trial_a == trial_b:
        raise InvalidError(
            f"trial_a and trial_b are both {trial_a}: a trial cannot be compared with itself"
        )
    expected = Stored(
        "preference", 0, False, trial_id=trial_a, other_trial_id=trial_b, choice=choice
    )

    def stage(c: Connection) -> Stored:
        previous = _existing_submission(db, rater.id, client_id)
        if previous is not None:
            return _replay_or_conflict(db, previous, expected)
        _trial_for(c, rater, trial_a, "trial_a")
        _trial_for(c, rater, trial_b, "trial_b")
        live_id = c.execute(
            _LIVE_PREFERENCE, {"rater_id": rater.id, "trial_a": trial_a, "trial_b": trial_b}
        ).scalar()
        now = _now()
        row_id = _supersede(
            c,
            rater,
            client_id,
            "preference",
            models.Preference,
            live_id,
            now,
            {
                "session_id": rater.session_id,
                "trial_a_id": trial_a,
                "trial_b_id": trial_b,
                "choice": choice,
            },
            timing,
        )
        return Stored(
            "preference",
            row_id,
            True,
            trial_id=trial_a,
            other_trial_id=trial_b,
            choice=choice,
            submitted_at=now,
        )

    return _record(db, rater, client_id, expected, stage, commit=commit)


def record_skip(
    db: Session,
    *,
    rater: models.Rater,
    trial_id: int,
    other_trial_id: int | None,
    client_id: str,
    commit: bool = True,
) -> Stored:
    """Store a skip of a trial (or of the comparison trial vs other_trial_id)."""
    _check_client_id(client_id)
    expected = Stored("skip", 0, False, trial_id=trial_id, other_trial_id=other_trial_id)

    def stage(c: Connection) -> Stored:
        previous = _existing_submission(db, rater.id, client_id)
        if previous is not None:
            return _replay_or_conflict(db, previous, expected)
        _trial_for(c, rater, trial_id, "trial")
        if other_trial_id is not None:
            if other_trial_id == trial_id:
                raise InvalidError("other_trial_id must differ from the trial")
            other = c.execute(_TRIAL_CHECK, {"trial_id": other_trial_id}).first()
            if other is None:
                raise NotFoundError(f"other_trial_id: trial {other_trial_id} does not exist")
            if other.session_id != rater.session_id:
                raise InvalidError(
                    f"other_trial_id: trial {other_trial_id} belongs to another session"
                )
        now = _now()
        submission_id = _insert_submission(c, rater, client_id, "skip", now)
        result = c.execute(
            _INSERT_SKIP,
            {
                "submission_id": submission_id,
                "rater_id": rater.id,
                "trial_id": trial_id,
                "other_trial_id": other_trial_id,
                "created_at": now,
            },
        )
        return Stored(
            "skip",
            _new_id(result),
            True,
            trial_id=trial_id,
            other_trial_id=other_trial_id,
            submitted_at=now,
        )

    return _record(db, rater, client_id, expected, stage, commit=commit)


def _last_live_answer(
    db: Session, rater_id: int
) -> models.Score | models.Preference | models.Skip | None:
    """The rater's most recent answer that is still live (highest submission id)."""
    candidates: list[models.Score | models.Preference | models.Skip] = []
    score = db.scalar(
        select(models.Score)
        .where(models.Score.rater_id == rater_id, models.Score.withdrawn_at.is_(None))
        .order_by(models.Score.submission_id.desc())
        .limit(1)
    )
    preference = db.scalar(
        select(models.Preference)
        .where(models.Preference.rater_id == rater_id, models.Preference.withdrawn_at.is_(None))
        .order_by(models.Preference.submission_id.desc())
        .limit(1)
    )
    skip = db.scalar(
        select(models.Skip)
        .where(models.Skip.rater_id == rater_id, models.Skip.withdrawn_at.is_(None))
        .order_by(models.Skip.submission_id.desc())
        .limit(1)
    )
    candidates = [row for row in (score, preference, skip) if row is not None]
    return max(candidates, key=lambda row: row.submission_id, default=None)


def undo_last(db: Session, *, rater: models.Rater, client_id: str, commit: bool = True) -> Stored:
    """Withdraw the rater's last live answer; 409 if there is none.

    Returns the withdrawn answer (kind, id and values) with created=True, or for a retried
    client id the undo as stored before.
    """
    _check_client_id(client_id)
    expected = Stored("undo", 0, False)

    def target_of(undo: Stored) -> Stored:
        undo_row = db.get_one(models.Undo, undo.id)
        return _target_answer(db, undo_row.target_kind, undo_row.target_id, created=False)

    def stage(_: Connection) -> Stored:
        previous = _existing_submission(db, rater.id, client_id)
        if previous is not None:
            return target_of(_replay_or_conflict(db, previous, expected))
        target = _last_live_answer(db, rater.id)
        if target is None:
            raise ConflictError("nothing to undo: the rater has no live answer")
        now = _now()
        target.withdrawn_at = now
        kind = (
            "score"
            if isinstance(target, models.Score)
            else "preference"
            if isinstance(target, models.Preference)
            else "skip"
        )
        submission = models.Submission(
            rater_id=rater.id, client_id=client_id, kind="undo", created_at=now
        )
        db.add(submission)
        db.flush()
        db.add(
            models.Undo(
                submission_id=submission.id,
                rater_id=rater.id,
                target_kind=kind,
                target_id=target.id,
                created_at=now,
            )
        )
        db.flush()
        return _target_answer(db, kind, target.id, created=True)

    return _record(
        db, rater, client_id, expected, stage, commit=commit, orm=True, replayed=target_of
    )


def _target_answer(db: Session, kind: str, row_id: int, *, created: bool) -> Stored:
    row: models.Score | models.Preference | models.Skip
    if kind == "score":
        row = db.get_one(models.Score, row_id)
    elif kind == "preference":
        row = db.get_one(models.Preference, row_id)
    else:
        row = db.get_one(models.Skip, row_id)
    submission = db.get_one(models.Submission, row.submission_id)
    stored = stored_answer(db, submission)
    return Stored(
        stored.kind,
        stored.id,
        created,
        trial_id=stored.trial_id,
        other_trial_id=stored.other_trial_id,
        score=stored.score,
        choice=stored.choice,
        submitted_at=stored.submitted_at,
    )
