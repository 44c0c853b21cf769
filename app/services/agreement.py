"""A session's agreement figures, from its live answers (app.learning.agreement).

Live: the answers as they stand, withdrawn and replaced ones left out; blinded repeats
(app.services.repeats) are not answers between raters, only each rater's self-consistency,
a live repeat against the live answer it repeats. Raters are named by their ids. Beside
each rater's agreement, its noise scale κ in the newest reward fit when the session fits
one per rater (`rater_noise` "per_rater"). Synthetic raters count as raters: a
demonstration session shows their agreement like anybody's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session, aliased

from app.db import models
from app.learning.agreement import (
    RatedComparison,
    RatedScore,
    SelfConsistency,
    comparison_agreement,
    rater_agreement,
    rater_flags,
    score_alpha,
    self_consistency,
)
from app.services import reads
from app.services.refits import SCORE_NOISE_BY_RATER, noise_by_rater


def _finite_or_none(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _plain(obj: Any) -> dict[str, Any]:
    """A result dataclass as a dict, NaN (undefined) as None."""
    return {k: _finite_or_none(v) for k, v in dataclasses.asdict(obj).items()}


def _repeats(
    db: Session, session_id: int
) -> tuple[list[tuple[RatedScore, RatedScore]], list[tuple[RatedComparison, RatedComparison]]]:
    """The session's live repeats, each with the live answer it repeats."""
    first, again = aliased(models.Score), aliased(models.Score)
    scores = [
        (RatedScore(rater, trial, float(v0)), RatedScore(rater, trial, float(v1)))
        for rater, trial, v0, v1 in db.execute(
            select(again.rater_id, again.trial_id, first.score, again.score)
            .join(first, first.id == again.repeat_of_id)
            .join(models.Trial, models.Trial.id == again.trial_id)
            .where(
                models.Trial.session_id == session_id,
                again.withdrawn_at.is_(None),
                first.withdrawn_at.is_(None),
            )
            .order_by(again.id)
        )
    ]
    p0, p1 = aliased(models.Preference), aliased(models.Preference)
    comparisons = [
        (RatedComparison(rater, a, b, c0), RatedComparison(rater, a, b, c1))
        for rater, a, b, c0, c1 in db.execute(
            select(p1.rater_id, p1.trial_a_id, p1.trial_b_id, p0.choice, p1.choice)
            .join(p0, p0.id == p1.repeat_of_id)
            .where(
                p1.session_id == session_id,
                p1.withdrawn_at.is_(None),
                p0.withdrawn_at.is_(None),
            )
            .order_by(p1.id)
        )
    ]
    return scores, comparisons


_CONSISTENCY_FIELDS = {
    "n_comparisons": "n_repeated_comparisons",
    "comparison_same": "repeated_comparison_same",
    "n_scores": "n_repeated_scores",
    "score_mean_abs_diff": "repeated_score_mean_abs_diff",
    "score_alpha": "repeated_score_alpha",
}
"""SelfConsistency's fields as the API names them beside a rater's agreement."""


def _consistency_of(consistency: SelfConsistency | None) -> dict[str, Any]:
    if consistency is None:
        return {"n_repeated_comparisons": 0, "n_repeated_scores": 0} | {
            name: None for name in _CONSISTENCY_FIELDS.values() if not name.startswith("n_")
        }
    plain = _plain(consistency)
    return {name: plain[field] for field, name in _CONSISTENCY_FIELDS.items()}


def session_agreement(db: Session, session_id: int) -> dict[str, Any]:
    """{"comparisons": ComparisonAgreement, "scores": ScoreAgreement, "repeats": the
    session's self-consistency (all raters' repeats pooled), "raters": [RaterAgreement
    with its self-consistency, ...]} as JSON-ready dicts (None where a figure is
    undefined); the raters are every rater of the session, in id order, with what they
    answered."""
    scores = [
        RatedScore(rater, trial, float(value))
        for rater, trial, value in db.execute(
            select(models.Score.rater_id, models.Score.trial_id, models.Score.score)
            .join(models.Rater, models.Rater.id == models.Score.rater_id)
            .where(models.Rater.session_id == session_id, models.live_answer(models.Score))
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
                models.live_answer(models.Preference),
            )
            .order_by(models.Preference.id)
        )
    ]
    per_rater = {r.rater: r for r in rater_agreement(scores, comparisons)}
    repeated_scores, repeated_comparisons = _repeats(db, session_id)
    consistency = {c.rater: c for c in self_consistency(repeated_scores, repeated_comparisons)}
    pooled = self_consistency(
        [(replace(f, rater=0), replace(a, rater=0)) for f, a in repeated_scores],
        [(replace(f, rater=0), replace(a, rater=0)) for f, a in repeated_comparisons],
    )
    newest = reads.latest_fit(db, session_id)
    stored = (newest.hyperparameters or {}) if newest else {}
    noise = noise_by_rater(stored)
    score_noise = noise_by_rater(stored, SCORE_NOISE_BY_RATER)
    rater_ids = db.scalars(
        select(models.Rater.id)
        .where(models.Rater.session_id == session_id)
        .order_by(models.Rater.id)
    ).all()
    return {
        "comparisons": _plain(comparison_agreement(comparisons)),
        "scores": _plain(score_alpha(scores)),
        "repeats": _consistency_of(pooled[0] if pooled else None),
        "raters": [
            {
                "rater_id": rid,
                **{k: v for k, v in _plain(per_rater[rid]).items() if k != "rater"},
                **_consistency_of(consistency.get(rid)),
                "noise_scale": noise.get(rid),
                "score_noise_scale": score_noise.get(rid),
                "flags": rater_flags(
                    per_rater[rid],
                    noise.get(rid),
                    consistency.get(rid),
                    score_noise_scale=score_noise.get(rid),
                ),
            }
            for rid in rater_ids
            if rid in per_rater
        ],
    }
