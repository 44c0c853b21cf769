"""Read-only routes for the pages: a session's trial table, its raters' feedback over time,
and the calling rater itself (so a returning rater's stored token can be checked)."""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response
from pydantic import BaseModel, Field
from sqlalchemy import select

from app.api import cookies
from app.api.deps import (
    AdminDep,
    CallerDep,
    DbDep,
    RaterDep,
    check_session_access,
    get_session_or_404,
)
from app.api.responses import BY_ID, ROLE, errors
from app.api.schemas import IdPath, Me
from app.db import models
from app.services import agreement, answer_counts, reads, session_config, watching

router = APIRouter(prefix="/api", tags=["dashboard"])


class TrialRow(BaseModel):
    id: int
    index_in_session: int
    batch_index: int
    policy_version: int
    state: models.TrialState
    context_true_m_per_s: float
    dynamic: bool | None
    success: bool | None
    failure_kind: str | None
    peak_human_force_n: float | None
    handover_duration_s: float | None
    n_scores: int
    mean_score: float | None
    n_preferences: int = Field(
        description="live preferences the trial takes part in, as A or as B "
        "(app.services.answer_counts)"
    )
    latent_reward_mean: float | None


class RaterActivity(BaseModel):
    id: int
    name: str
    is_synthetic: bool
    n_scores: int
    n_preferences: int
    n_skips: int
    answered_at: list[dt.datetime]  # live scores and preferences, oldest first
    n_before_watched: int = Field(
        description=(
            "live scores and preferences that came sooner after serving than the replay takes "
            "to watch (app.services.watching)"
        )
    )
    n_not_served: int = Field(
        description=(
            "live scores and preferences about items not served to the rater (timing unknown)"
        )
    )
    n_rapid: int = Field(description="live answers within 1 s of the rater's previous answer")
    median_served_to_answer_s: float | None
    flags: list[str] = Field(
        description="why the rater's timing looks careless (app.services.watching."
        "timing_flags): many answers before their replay could have been watched"
    )


class ComparisonAgreementOut(BaseModel):
    n_pairs: int = Field(description="pairs of trials answered by two raters or more")
    n_answers: int = Field(description='the live answers about them ("can\'t tell" left out)')
    observed: float | None = Field(
        description="the share of ordered pairs of answers about one pair that agree "
        "(null without such a pair)"
    )
    alpha: float | None = Field(
        description="Krippendorff's alpha (nominal) of the same answers: 1 agreement, 0 "
        "chance, below 0 systematic disagreement (null when undefined)"
    )


class ScoreAgreementOut(BaseModel):
    n_trials: int = Field(description="trials scored by two raters or more")
    n_scores: int = Field(description="the live scores of them")
    alpha: float | None = Field(
        description="Krippendorff's alpha (ordinal, 1-10) of those scores (null when undefined)"
    )


class RepeatConsistencyOut(BaseModel):
    n_repeated_comparisons: int = Field(
        description='blinded repeats of comparisons, answered both times (not "can\'t tell")'
    )
    repeated_comparison_same: float | None = Field(
        description="the share of them answered the same way both times"
    )
    n_repeated_scores: int = Field(description="blinded repeats of scores")
    repeated_score_mean_abs_diff: float | None = Field(
        description="mean |first score - repeated score|"
    )
    repeated_score_alpha: float | None = Field(
        description="Krippendorff's alpha (ordinal) of the first and repeated scores "
        "(test-retest; null when undefined)"
    )


class RaterAgreementOut(RepeatConsistencyOut):
    rater_id: int
    n_comparisons: int = Field(
        description="the rater's answers about pairs on which the other raters agree"
    )
    comparison_match: float | None = Field(
        description="the share of them that match the others' most frequent answer"
    )
    n_scores: int = Field(description="the rater's scores of trials the others scored too")
    score_mean_abs_diff: float | None = Field(
        description="mean |score - the others' mean score| over those trials"
    )
    score_rank_correlation: float | None = Field(
        description="Spearman's rho with the others' mean score (3 trials or more)"
    )
    noise_scale: float | None = Field(
        description="the rater's noise scale in the newest reward fit, relative to the "
        "others' (geometric mean 1; null unless the session's rater_noise is per_rater, or "
        "its comparisons' with per_rater_and_kind)"
    )
    score_noise_scale: float | None = Field(
        description="the noise scale of the rater's scores in the newest reward fit, "
        "relative to the others' (null unless the session's rater_noise is "
        "per_rater_and_kind)"
    )
    flags: list[str] = Field(
        description="why the rater's answers look careless (app.learning.agreement."
        "rater_flags): comparisons that match the others' no better than chance, repeats "
        "that match its own first answers no better than chance, or a large fitted noise "
        "scale; empty when none applies"
    )


class AgreementOut(BaseModel):
    comparisons: ComparisonAgreementOut
    scores: ScoreAgreementOut
    repeats: RepeatConsistencyOut = Field(
        description="every rater's blinded repeats pooled: how consistently the session's "
        "raters answer the same item twice"
    )
    raters: list[RaterAgreementOut] = Field(
        description="each rater with live answers, against the consensus of the others"
    )


class ProtocolPresetOut(BaseModel):
    name: str
    why: str = Field(description="why it is offered, with the figure behind it")
    config: dict[str, Any] = Field(description="the session config fields it sets")


@router.get("/protocol-presets", response_model=list[ProtocolPresetOut])
def list_protocol_presets() -> list[ProtocolPresetOut]:
    """The protocol presets a session's `protocol_preset` names (app/learning/presets.py):
    "paper" (as published) and "recommended" (ours, the best measured). Public."""
    return [
        ProtocolPresetOut(name=name, why=why, config=fields)
        for name, why, fields in session_config.protocol_presets()
    ]


@router.get("/me", response_model=Me, responses=errors(*ROLE))
def me(rater: RaterDep, request: Request, response: Response) -> Me:
    """The rater whose token came with the request (401 for an unknown token). A page's
    rater cookie is set again with a fresh max-age (app/api/cookies.py)."""
    cookies.renew_cookie(response, request)
    return Me(id=rater.id, name=rater.name, session_id=rater.session_id)


@router.get(
    "/sessions/{session_id}/trials", response_model=list[TrialRow], responses=errors(*ROLE, *BY_ID)
)
def session_trials(session_id: IdPath, db: DbDep, _: AdminDep) -> list[TrialRow]:
    """Admin: every trial of the session with its outcome, live feedback counts and the
    newest fit's latent reward, in the order they were made."""
    get_session_or_404(db, session_id)
    versions = dict(
        db.execute(
            select(models.PolicyVersion.id, models.PolicyVersion.version).where(
                models.PolicyVersion.session_id == session_id
            )
        ).all()
    )
    trials = db.scalars(
        select(models.Trial)
        .where(models.Trial.session_id == session_id)
        .order_by(models.Trial.index_in_session)
    ).all()
    ids = [t.id for t in trials]
    scores: dict[int, list[int]] = {t: [] for t in ids}
    for trial_id, score in db.execute(
        select(models.Score.trial_id, models.Score.score).where(
            models.Score.trial_id.in_(ids), models.live_answer(models.Score)
        )
    ):
        scores[trial_id].append(score)
    prefs = answer_counts.comparisons_of_trials(db, session_id)
    latent = reads.latest_latent_means(db, session_id)
    rows = []
    for t in trials:
        m = t.metrics or {}
        given = scores[t.id]
        rows.append(
            TrialRow(
                id=t.id,
                index_in_session=t.index_in_session,
                batch_index=t.batch_index,
                policy_version=versions.get(t.policy_version_id, -1),
                state=t.state,
                context_true_m_per_s=t.context_true_m_per_s,
                dynamic=m.get("dynamic"),
                success=m.get("success"),
                failure_kind=m.get("failure_kind"),
                peak_human_force_n=m.get("peak_human_force_n"),
                handover_duration_s=m.get("handover_duration_s"),
                n_scores=len(given),
                mean_score=sum(given) / len(given) if given else None,
                n_preferences=prefs.get(t.id, 0),
                latent_reward_mean=latent.get(t.id),
            )
        )
    return rows


@router.get(
    "/sessions/{session_id}/raters",
    response_model=list[RaterActivity],
    responses=errors(*ROLE, *BY_ID),
)
def session_raters(session_id: IdPath, db: DbDep, caller: CallerDep) -> list[RaterActivity]:
    """Each rater of the session with its live answers (counts and times); a rater sees
    only itself."""
    check_session_access(caller, session_id)
    get_session_or_404(db, session_id)
    query = select(models.Rater).where(models.Rater.session_id == session_id)
    if caller.rater is not None:
        query = query.where(models.Rater.id == caller.rater.id)
    raters = db.scalars(query.order_by(models.Rater.id)).all()
    ids = [r.id for r in raters]
    # The session's raters as a subquery, not a list of ids: no bound-parameter limit.
    of_raters = query.with_only_columns(models.Rater.id)
    # A fixed number of queries for the whole session, grouped by rater here (not a set of
    # queries per rater: hundreds of raters took seconds, docs/benchmarks.md#api-fuzzing).
    answered: dict[int, list[dt.datetime]] = {i: [] for i in ids}
    counts = {kind: dict.fromkeys(ids, 0) for kind in ("score", "preference", "skip")}
    live: set[int] = set()
    for kind, table in (("score", models.Score), ("preference", models.Preference)):
        for rater_id, created_at, submission_id in db.execute(
            select(table.rater_id, table.created_at, table.submission_id).where(
                table.rater_id.in_(of_raters), table.withdrawn_at.is_(None)
            )
        ):
            answered[rater_id].append(created_at)
            counts[kind][rater_id] += 1
            live.add(submission_id)
    for (rater_id,) in db.execute(
        select(models.Skip.rater_id).where(
            models.Skip.rater_id.in_(of_raters), models.Skip.withdrawn_at.is_(None)
        )
    ):
        counts["skip"][rater_id] += 1
    submissions: dict[int, list[models.Submission]] = {i: [] for i in ids}
    for submission in db.scalars(
        select(models.Submission)
        .where(models.Submission.rater_id.in_(of_raters))
        .order_by(models.Submission.id)
    ):
        submissions[submission.rater_id].append(submission)
    out = []
    for rater in raters:
        flags = watching.answer_flags(submissions[rater.id])
        judged = [s for s in submissions[rater.id] if s.id in live]
        delays = [s.served_to_answer_s for s in judged if s.served_to_answer_s is not None]
        before_watched = sum(flags[s.id].could_have_watched is False for s in judged)
        out.append(
            RaterActivity(
                id=rater.id,
                name=rater.name,
                is_synthetic=rater.is_synthetic,
                n_scores=counts["score"][rater.id],
                n_preferences=counts["preference"][rater.id],
                n_skips=counts["skip"][rater.id],
                answered_at=sorted(answered[rater.id]),
                n_before_watched=before_watched,
                n_not_served=sum(s.served_to_answer_s is None for s in judged),
                n_rapid=sum(flags[s.id].rapid for s in judged),
                median_served_to_answer_s=float(np.median(delays)) if delays else None,
                flags=watching.timing_flags(before_watched, len(judged)),
            )
        )
    return out


@router.get(
    "/sessions/{session_id}/agreement",
    response_model=AgreementOut,
    responses=errors(*ROLE, *BY_ID),
)
def session_agreement(session_id: IdPath, db: DbDep, _: AdminDep) -> AgreementOut:
    """Admin: how far the session's raters agree, from the live answers
    (app.learning.agreement): on comparisons and on scores (Krippendorff's alpha), and each
    rater against the consensus of the others."""
    get_session_or_404(db, session_id)
    return AgreementOut.model_validate(agreement.session_agreement(db, session_id))
