"""Record an answer (score, preference, skip) idempotently, by the rater's client id.

Every answer is one `submissions` row (unique per rater and client-made id) plus its
feedback row, committed in one transaction before the caller acknowledges it. A retry with
the same client id returns the stored answer and stores nothing new; the same client id for
a different answer is a conflict. A new score for a trial the rater already scored (an
edit) withdraws the old row and points it at the new one; likewise a new preference for
the same ordered pair. The answer to a blinded repeat (`repeat=True`: the rater's hold
says it is one, app.services.repeats) is a row of its own that names the live answer it
repeats (`repeat_of_id`) and withdraws nothing but an earlier answer to the same repeat.
Nothing is ever deleted.

`record_idempotently` (also undo's, app.services.feedback_undo) runs an answer's checks
and writes inside a SAVEPOINT and, by default, commits. With `commit=False` it leaves the
commit to the caller (the server's group writer, `app.services.writing.GroupWriter`,
commits several answers in one transaction); a rejected answer (a DomainError,
app/services/errors.py) or a lost unique-constraint race then rolls back only its own
savepoint, never the other answers of the group. The hot path (scores, preferences, skips)
uses SQLAlchemy Core statements: no ORM objects are built for it. The per-kind statements
and column values come from one map, app.services.feedback_kinds.KINDS.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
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
from app.services.errors import ConflictError, InvalidError, NotFoundError
from app.services.feedback_kinds import (
    ANSWER_TABLES,
    KINDS,
    Stored,
    Timing,
    check_client_id,
    check_preference,
    check_score,
    check_skipped_pair,
)
from app.services.feedback_stored import (
    SUBMISSION_BY_CLIENT_ID,
    existing_submission,
    stored_answer,
)


def now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


# Prepared Core statements of the hot path (built once; values bound per call). They run
# on the session's connection, inside its transaction and savepoints.
_S, _T, _SC, _P = models.Submission, models.Trial, models.Score, models.Preference
_TRIAL_CHECK = select(_T.session_id, _T.state).where(_T.id == bindparam("trial_id"))
# A score's reads in one statement: the submission with its client id (a retry), the
# trial's session and state (NULL: no such trial), the rater's live score on it (an edit).
_SCORE_LOOKUP = select(
    SUBMISSION_BY_CLIENT_ID.scalar_subquery(),
    select(_T.session_id).where(_T.id == bindparam("trial_id")).scalar_subquery(),
    select(_T.state).where(_T.id == bindparam("trial_id")).scalar_subquery(),
    select(_SC.id)
    .where(
        _SC.rater_id == bindparam("rater_id"),
        _SC.trial_id == bindparam("trial_id"),
        models.live_answer(_SC),
    )
    .scalar_subquery(),
)
_LIVE_PREFERENCE = select(_P.id).where(
    _P.rater_id == bindparam("rater_id"),
    _P.trial_a_id == bindparam("trial_a"),
    _P.trial_b_id == bindparam("trial_b"),
    models.live_answer(_P),
)
_INSERT_SUBMISSION = insert(_S)
_LIVE_REPEAT_OF = {
    kind: select(table.id).where(
        table.repeat_of_id == bindparam("original_id"), table.withdrawn_at.is_(None)
    )
    for kind, table in (("score", _SC), ("preference", _P))
}
# Per kind: the answer row's INSERT; for the kinds a new answer replaces (an edit), the
# UPDATEs that withdraw the live row and point it at its replacement.
_INSERT: dict[str, Any] = {kind: insert(table) for kind, table in ANSWER_TABLES.items()}
_REPLACEABLE: dict[str, type[models.Score] | type[models.Preference]] = {
    "score": _SC,
    "preference": _P,
}
_WITHDRAW: dict[str, Any] = {
    kind: update(table).where(table.id == bindparam("live_id")).values(withdrawn_at=bindparam("at"))
    for kind, table in _REPLACEABLE.items()
}
_LINK: dict[str, Any] = {
    kind: update(table)
    .where(table.id == bindparam("live_id"))
    .values(replaced_by_id=bindparam("new_id"))
    for kind, table in _REPLACEABLE.items()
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


def replay_or_conflict(db: Session, submission: models.Submission, expected: Stored) -> Stored:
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


def record_idempotently(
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
        submission = existing_submission(db, rater.id, client_id)
        if submission is None:
            raise
        return replayed(replay_or_conflict(db, submission, expected))
    return stored


def _new_id(result: CursorResult[Any]) -> int:
    """The primary key of the row a one-row INSERT made."""
    key = result.inserted_primary_key
    assert key is not None
    return int(key[0])


def _insert_answer(
    c: Connection,
    rater: models.Rater,
    client_id: str,
    answer: Stored,
    live_id: int | None,
    timing: Timing = (None, None),
    **extra: Any,
) -> Stored:
    """Add the submission (with its `timing`) and the answer's row (its values, `extra`
    columns, submission, rater, time); the rater's live answer to the same item
    (`live_id`, if any: an edit of a score or preference) is withdrawn first (the database
    allows one live answer) and then pointed at its replacement. Returns the answer as
    stored. Not committed here."""
    at = now()
    served_to_answer_s, watch_s = timing
    submission = c.execute(
        _INSERT_SUBMISSION,
        {
            "rater_id": rater.id,
            "client_id": client_id,
            "kind": answer.kind,
            "created_at": at,
            "served_to_answer_s": served_to_answer_s,
            "watch_s": watch_s,
        },
    )
    if live_id is not None:
        c.execute(_WITHDRAW[answer.kind], {"live_id": live_id, "at": at})
    result = c.execute(
        _INSERT[answer.kind],
        {
            **KINDS[answer.kind].row_values(answer),
            **extra,
            "submission_id": _new_id(submission),
            "rater_id": rater.id,
            "created_at": at,
        },
    )
    row_id = _new_id(result)
    if live_id is not None:
        c.execute(_LINK[answer.kind], {"live_id": live_id, "new_id": row_id})
    return dataclasses.replace(answer, id=row_id, created=True, submitted_at=at)


def _insert_repeat(
    c: Connection,
    rater: models.Rater,
    client_id: str,
    answer: Stored,
    original_id: int,
    timing: Timing,
    **extra: Any,
) -> Stored:
    """Store `answer` as a blinded repeat of the live answer `original_id`, replacing an
    earlier live answer to the same repeat if there is one (an edit of the repeat)."""
    live_repeat = c.execute(_LIVE_REPEAT_OF[answer.kind], {"original_id": original_id}).scalar()
    repeat = dataclasses.replace(answer, repeat_of=original_id)
    return _insert_answer(c, rater, client_id, repeat, live_repeat, timing, **extra)


def record_score(
    db: Session,
    *,
    rater: models.Rater,
    trial_id: int,
    score: int,
    client_id: str,
    commit: bool = True,
    timing: Timing = (None, None),
    repeat: bool = False,
) -> Stored:
    """Store a 1-10 score (an edit if the rater scored this trial before), with its
    `timing` (served_to_answer_s, watch_s) on the submission row; with `repeat`, as the
    answer to a blinded repeat of the rater's live score of the trial (an ordinary score
    if it has none)."""
    check_client_id(client_id)
    check_score(score)
    expected = Stored("score", 0, False, trial_id=trial_id, score=score)

    def stage(c: Connection) -> Stored:
        previous_id, session_id, state, live_id = c.execute(
            _SCORE_LOOKUP, {"rater_id": rater.id, "client_id": client_id, "trial_id": trial_id}
        ).one()
        if previous_id is not None:
            return replay_or_conflict(db, db.get_one(models.Submission, previous_id), expected)
        _check_trial(None if session_id is None else (session_id, state), rater, trial_id, "trial")
        if repeat and live_id is not None:
            return _insert_repeat(c, rater, client_id, expected, live_id, timing)
        return _insert_answer(c, rater, client_id, expected, live_id, timing)

    return record_idempotently(db, rater, client_id, expected, stage, commit=commit)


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
    repeat: bool = False,
) -> Stored:
    """Store A / B / equal / can't tell for the ordered pair (trial_a, trial_b), with its
    `timing` (served_to_answer_s, watch_s) on the submission row; `repeat` as for
    `record_score`."""
    check_client_id(client_id)
    check_preference(trial_a, trial_b, choice)
    expected = Stored(
        "preference", 0, False, trial_id=trial_a, other_trial_id=trial_b, choice=choice
    )

    def stage(c: Connection) -> Stored:
        previous = existing_submission(db, rater.id, client_id)
        if previous is not None:
            return replay_or_conflict(db, previous, expected)
        _trial_for(c, rater, trial_a, "trial_a")
        _trial_for(c, rater, trial_b, "trial_b")
        live_id = c.execute(
            _LIVE_PREFERENCE, {"rater_id": rater.id, "trial_a": trial_a, "trial_b": trial_b}
        ).scalar()
        if repeat and live_id is not None:
            return _insert_repeat(
                c, rater, client_id, expected, live_id, timing, session_id=rater.session_id
            )
        return _insert_answer(
            c, rater, client_id, expected, live_id, timing, session_id=rater.session_id
        )

    return record_idempotently(db, rater, client_id, expected, stage, commit=commit)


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
    check_client_id(client_id)
    expected = Stored("skip", 0, False, trial_id=trial_id, other_trial_id=other_trial_id)

    def stage(c: Connection) -> Stored:
        previous = existing_submission(db, rater.id, client_id)
        if previous is not None:
            return replay_or_conflict(db, previous, expected)
        _trial_for(c, rater, trial_id, "trial")
        if other_trial_id is not None:
            check_skipped_pair(trial_id, other_trial_id)
            other = c.execute(_TRIAL_CHECK, {"trial_id": other_trial_id}).first()
            if other is None:
                raise NotFoundError(f"other_trial_id: trial {other_trial_id} does not exist")
            if other.session_id != rater.session_id:
                raise InvalidError(
                    f"other_trial_id: trial {other_trial_id} belongs to another session"
                )
        # A skip replaces nothing: each is a row of its own.
        return _insert_answer(c, rater, client_id, expected, None)

    return record_idempotently(db, rater, client_id, expected, stage, commit=commit)
