"""Record raters' answers: scores, preferences, skips, undo. Idempotent, never deleting.

The public face of the answer services, which callers import (`feedback.record_score`,
`feedback.Stored`, ...). The work is split by job:

- app.services.feedback_kinds: the answer kinds and what an answer says (`Stored`,
  `Choice`, the score range, client ids), checked before the database is touched, and the
  one map from kind to table and columns (`KINDS`);
- app.services.feedback_record: recording a score, preference or skip idempotently by
  its client id, in a SAVEPOINT, committed or left to the group writer (`commit=False`);
- app.services.feedback_undo: undo of the rater's last live answer;
- app.services.feedback_stored: reading stored answers back (retries, undo responses).

Every answer is one `submissions` row plus its feedback row, committed in one transaction
before the caller acknowledges it; a retry with the same client id stores nothing new;
nothing is ever deleted (details in app.services.feedback_record).
"""

from __future__ import annotations

# Re-exported deliberately: these are the names callers use (app/api/feedback.py,
# app/api/schemas.py, app/services/watching.py, app/services/synthetic.py, tests).
from app.services.feedback_kinds import CHOICES, MAX_CLIENT_ID_LENGTH, Choice, Stored, Timing
from app.services.feedback_record import record_preference, record_score, record_skip
from app.services.feedback_stored import stored_answer
from app.services.feedback_undo import undo_last

__all__ = [
    "CHOICES",
    "MAX_CLIENT_ID_LENGTH",
    "Choice",
    "Stored",
    "Timing",
    "record_preference",
    "record_score",
    "record_skip",
    "stored_answer",
    "undo_last",
]
