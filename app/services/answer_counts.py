"""Live answers counted for the researcher's views, each count defined once.

A preference involves two trials: A, the yardstick, and B, the trial it was asked for
(app.services.tasks). Two counts follow, and each view says which it shows:

- `comparisons_of_trials`: per trial, the live preferences it takes part in, as A or as B
  (the dashboard's trial table: every comparison that shows the trial);
- `comparisons_for`: the live preferences asked for any of the given trials, i.e. whose
  B is one of them, so each preference is counted once, for the trial it judged (the
  learning curve, per batch).
"""

from __future__ import annotations

from collections.abc import Sequence

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import models

_LIVE_PREFERENCE = models.live_answer(models.Preference)


def comparisons_of_trials(db: Session, session_id: int) -> dict[int, int]:
    """trial id -> live preferences of the session with the trial as A or as B (a trial
    in none is missing)."""
    counts: dict[int, int] = {}
    for a, b in db.execute(
        select(models.Preference.trial_a_id, models.Preference.trial_b_id).where(
            models.Preference.session_id == session_id, _LIVE_PREFERENCE
        )
    ):
        counts[a] = counts.get(a, 0) + 1
        counts[b] = counts.get(b, 0) + 1
    return counts


def comparisons_for(db: Session, trial_ids: Sequence[int]) -> int:
    """The live preferences whose B trial is one of `trial_ids` (each counted once)."""
    return int(
        db.scalar(
            select(func.count(models.Preference.id)).where(
                models.Preference.trial_b_id.in_(trial_ids), _LIVE_PREFERENCE
            )
        )
        or 0
    )


def live_scores_for(db: Session, trial_ids: Sequence[int]) -> int:
    """The live scores of any of `trial_ids`."""
    return int(
        db.scalar(
            select(func.count(models.Score.id)).where(
                models.Score.trial_id.in_(trial_ids), models.live_answer(models.Score)
            )
        )
        or 0
    )
