"""A synthetic rater inside a session: answers what the server asks, as a simulated person.

For demonstrations and smoke runs of the loop: the admin lets it answer the open items of a
session (`POST /api/sessions/{id}/synthetic-rater`). It is an ordinary rater row marked
`is_synthetic`, asks `tasks.next_item` like a person's browser does, and answers through the
same feedback functions, so its answers are stored, exported and learned from like anyone
else's. Its judgement is `app.learning.raters.SyntheticRater` on the trial's outcome metrics
(the ground-truth utility documented there); a score it does not bother to give becomes a
skip. Its random numbers are the headless study's (`app.learning.streams`): the comparison
of trials i < j from ("compare", i, j, seed) and the score of trial i from ("score", i,
seed), i and j their indices in the session and `seed` the run's (0: the study's rater).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.learning.raters import SyntheticRater
from app.learning.streams import protocol_rng
from app.services import feedback, sessions, tasks
from app.services.holds import HoldBook
from app.services.session_config import SessionConfig

SYNTHETIC_RATER_NAME = "synthetic rater"


@dataclass(frozen=True)
class SyntheticRun:
    rater_id: int
    scores: int
    preferences: int
    skips: int
    reason: str

    @property
    def answers(self) -> int:
        return self.scores + self.preferences + self.skips


def synthetic_rater_row(db: Session, session: models.LearningSession) -> models.Rater:
    """The session's synthetic rater, made on first use."""
    row = db.scalar(
        select(models.Rater)
        .where(models.Rater.session_id == session.id, models.Rater.is_synthetic.is_(True))
        .order_by(models.Rater.id)
        .limit(1)
    )
    if row is None:
        row, _ = sessions.add_rater(db, session=session, name=SYNTHETIC_RATER_NAME, synthetic=True)
    return row


def answer_open_items(
    open_writer: Callable[[], AbstractContextManager[Session]],
    holds: HoldBook,
    session_id: int,
    *,
    max_answers: int,
    seed: int,
    hold_seconds: float,
    person: SyntheticRater | None = None,
) -> SyntheticRun:
    """Answer the session's open items until the server says wait (or max_answers).

    Each answer is its own short write (`open_writer()` gives a writer session, e.g. under
    the server's write gate), so raters' answers go in between the synthetic ones.
    """
    person = person or SyntheticRater()
    with open_writer() as db:
        session = db.get_one(models.LearningSession, session_id)
        rater = synthetic_rater_row(db, session)
        config = SessionConfig.model_validate(session.config)
    counts = {"score": 0, "preference": 0, "skip": 0}
    reason = "max_answers"
    for _ in range(max_answers):
        with open_writer() as db:
            kind = _answer_one(
                db, holds, session_id, rater, person, (config.seed, seed), hold_seconds
            )
        if kind.startswith("wait:"):
            reason = kind.removeprefix("wait:")
            break
        counts[kind] += 1
    return SyntheticRun(rater.id, counts["score"], counts["preference"], counts["skip"], reason)


def _answer_one(
    db: Session,
    holds: HoldBook,
    session_id: int,
    rater: models.Rater,
    person: SyntheticRater,
    seeds: tuple[int, int],
    hold_seconds: float,
) -> str:
    """Ask for the next item and answer it; return the kind stored, or "wait:<reason>".
    Each answer is committed by the feedback service, then its hold is released (so that
    other raters may have the trial)."""
    session = db.get_one(models.LearningSession, session_id)
    item = tasks.next_item(
        db, holds=holds, session=session, rater=rater, hold_seconds=hold_seconds, refitting=False
    )
    if isinstance(item, tasks.Wait):
        return f"wait:{item.reason}"
    served = holds.served(rater.id, item.kind, item.trial_id, item.other_trial_id)
    repeat = served is not None and served[1].repeat
    kind = _answer(
        db, item, rater, person, seeds, client_id=f"synthetic-{uuid.uuid4().hex}", repeat=repeat
    )
    holds.release(rater.id, item.trial_id)
    return kind


def _answer(
    db: Session,
    item: tasks.Item,
    rater: models.Rater,
    person: SyntheticRater,
    seeds: tuple[int, int],
    client_id: str,
    repeat: bool = False,
) -> str:
    """Judge the item as `person` and store (commit) the answer; return its kind. `seeds`:
    the session's seed and the run's (module docstring). A blinded repeat (`repeat`) is
    judged afresh, from a stream of its own: the person's noise, not a memory, decides
    whether it answers as before."""
    session_seed, run_seed = seeds
    again = " repeat" if repeat else ""
    trial = db.get_one(models.Trial, item.trial_id)
    if item.kind == "compare":
        assert item.other_trial_id is not None
        earlier = db.get_one(models.Trial, item.other_trial_id)
        rng = protocol_rng(
            session_seed,
            f"compare{again}",
            earlier.index_in_session,
            trial.index_in_session,
            run_seed,
        )
        choice = person.compare(earlier.metrics or {}, trial.metrics or {}, rng)
        feedback.record_preference(
            db,
            rater=rater,
            trial_a=earlier.id,
            trial_b=trial.id,
            choice=choice,
            client_id=client_id,
            repeat=repeat,
        )
        return "preference"
    rng = protocol_rng(session_seed, f"score{again}", trial.index_in_session, run_seed)
    score = person.score(trial.metrics or {}, rng)
    if score is None:
        feedback.record_skip(
            db, rater=rater, trial_id=trial.id, other_trial_id=None, client_id=client_id
        )
        return "skip"
    feedback.record_score(
        db, rater=rater, trial_id=trial.id, score=score, client_id=client_id, repeat=repeat
    )
    return "score"
