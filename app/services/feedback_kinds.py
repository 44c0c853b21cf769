"""The answer kinds and what an answer says: its values, their checks, its table.

A rater answers with a score (an integer 1-10 of one trial), a preference (A / B / equal /
can't tell, for an ordered pair of two trials) or a skip (of a trial, or of the comparison
of two); an undo takes the last live one of these back. `Stored` is an answer of any kind
as stored. `KINDS` maps each submission kind to its table and to the columns that carry a
`Stored`'s values, one map in place of a branch per kind wherever an answer is written
(app.services.feedback_record), read back (app.services.feedback_stored) or taken back
(app.services.feedback_undo).

The checks here need no database: they raise InvalidError (app/services/errors.py)
before anything is read or written. Checks against the database (the trial exists, is in
the rater's session, is done) are the recording's (app.services.feedback_record).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from app.db import models
from app.learning.choices import PREFERENCE_CHOICES, PreferenceChoice
from app.services.errors import InvalidError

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
    repeat_of: int | None = None
    """The answer this one repeats (a blinded repeat, app.services.repeats), else None."""


AnswerRow = models.Score | models.Preference | models.Skip
AnswerTable = type[AnswerRow]

ANSWER_TABLES: dict[str, AnswerTable] = {
    "score": models.Score,
    "preference": models.Preference,
    "skip": models.Skip,
}
"""The kinds of answer an undo can take back, each with its table (in the order undo
looks for the rater's last live answer)."""


@dataclass(frozen=True)
class Kind:
    """A submission kind: its table and, for each value of a `Stored` it carries, the
    table's column (attribute) that holds it."""

    name: str
    table: AnswerTable | type[models.Undo]
    columns: Mapping[str, str]
    """`Stored` field -> column; the fields not named stay None."""

    def stored(self, row: Any, *, created: bool, submitted_at: dt.datetime | None) -> Stored:
        """The `Stored` of one of this kind's rows."""
        values = {field: getattr(row, column) for field, column in self.columns.items()}
        return Stored(self.name, row.id, created, submitted_at=submitted_at, **values)

    def row_values(self, answer: Stored) -> dict[str, Any]:
        """The column values of `answer` (the inverse of `stored`)."""
        return {column: getattr(answer, field) for field, column in self.columns.items()}


KINDS: dict[str, Kind] = {
    kind.name: kind
    for kind in (
        Kind(
            "score",
            models.Score,
            {"trial_id": "trial_id", "score": "score", "repeat_of": "repeat_of_id"},
        ),
        Kind(
            "preference",
            models.Preference,
            {
                "trial_id": "trial_a_id",
                "other_trial_id": "trial_b_id",
                "choice": "choice",
                "repeat_of": "repeat_of_id",
            },
        ),
        Kind("skip", models.Skip, {"trial_id": "trial_id", "other_trial_id": "other_trial_id"}),
        # An undo's `Stored` names the kind it took back as its choice.
        Kind("undo", models.Undo, {"choice": "target_kind"}),
    )
}


def check_client_id(client_id: str) -> None:
    if not client_id or len(client_id) > MAX_CLIENT_ID_LENGTH:
        raise InvalidError(f"client_id must be 1 to {MAX_CLIENT_ID_LENGTH} characters")


def check_score(score: int) -> None:
    """A score is an integer (not a bool) from 1 to 10."""
    if isinstance(score, bool) or not isinstance(score, int) or not 1 <= score <= 10:
        raise InvalidError(f"score must be an integer from 1 to 10, got {score!r}")


def check_preference(trial_a: int, trial_b: int, choice: str) -> None:
    """A preference is one of CHOICES between two different trials."""
    if choice not in CHOICES:
        raise InvalidError(f"choice must be one of {', '.join(CHOICES)}, got {choice!r}")
    if trial_a == trial_b:
        raise InvalidError(
            f"trial_a and trial_b are both {trial_a}: a trial cannot be compared with itself"
        )


def check_skipped_pair(trial_id: int, other_trial_id: int) -> None:
    """A skipped comparison is of two different trials."""
    if other_trial_id == trial_id:
        raise InvalidError("other_trial_id must differ from the trial")
