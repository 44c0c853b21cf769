"""A session's agreement figures, from its live answers (app.learning.agreement).

Live: the answers as they stand, withdrawn and replaced ones left out. Raters are named by
their ids. Beside each rater's agreement, its noise scale κ in the newest reward fit when
the session fits one per rater (`rater_noise` "per_rater"). Synthetic raters count as
raters: a demonstration session shows their agreement like anybody's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.learning.agreement import (
    RatedComparison,
    RatedScore,
    comparison_agreement,
    rater_agreement,
    rater_flags,
    score_alpha,
)
from app.services import reads
from app.services.refits import noise_by_rater


def _finite_or_none(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _plain(obj: Any) -> dict[str, Any]:
    """A result dataclass as a dict, NaN (undefined) as None."""
    return {k: _finite_or_none(v) for k, v in dataclasses.asdict(obj).items()}


def session_agreement(db: Session, session_id: int) -> dict[str, Any]:
    """{"comparisons": ComparisonAgreement, "scores": ScoreAgreement, "raters":
    [RaterAgreement, ...]} as JSON-ready dicts (None where a figure is undefined); the
    raters are every rater of the session, in id order, with what they answered."""
    scores = [
        RatedScore(rater, trial, float(value))
        for rater, trial, value in db.execute(
            select(models.Score.rater_id, models.Score.trial_id, models.Score.score)
            .join(models.Rater, models.Rater.id == models.Score.rater_id)
            .where(models.Rater.session_id == session_id, models.Score.withdrawn_at.is_(None))
            .order_by(models.Score.id)
        )
    ]
    comparisons = [
        RatedComparison(rater, a, b, choice)
        for rater, a, b, choice in db.execute(
            select(
                models.Preference.rater_id,
                models.Preference.trial_a_id,
                models.Preference.trial_b_id,
                models.Preference.choice,
            )
            .where(
                models.Preference.session_id == session_id,
                models.Preference.withdrawn_at.is_(None),
            )
            .order_by(models.Preference.id)
        )
    ]
    per_rater = {r.rater: r for r in rater_agreement(scores, comparisons)}
    newest = reads.latest_fit(db, session_id)
    noise = noise_by_rater(newest.hyperparameters or {}) if newest else {}
    rater_ids = db.scalars(
        select(models.Rater.id)
        .where(models.Rater.session_id == session_id)
        .order_by(models.Rater.id)
    ).all()
    return {
        "comparisons": _plain(comparison_agreement(comparisons)),
        "scores": _plain(score_alpha(scores)),
        "raters": [
            {
                "rater_id": rid,
                **{k: v for k, v in _plain(per_rater[rid]).items() if k != "rater"},
                "noise_scale": noise.get(rid),
                "flags": rater_flags(per_rater[rid], noise.get(rid)),
            }
            for rid in rater_ids
            if rid in per_rater
        ],
    }
