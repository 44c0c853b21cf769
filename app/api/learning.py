"""What a session has learned, for the researcher: its learning curve and its policies."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter
from sqlalchemy import select

from app.api import schemas
from app.api.deps import AdminDep, DbDep, get_session_or_404
from app.api.responses import BY_ID, ROLE, errors
from app.api.schemas import IdPath
from app.db import models
from app.services import answer_counts, reads
from app.services.protocol import parameter_space, policy_from_row
from app.services.session_config import SessionConfig

router = APIRouter(prefix="/api/sessions", tags=["sessions"])


@router.get(
    "/{session_id}/curve", response_model=list[schemas.CurvePoint], responses=errors(*ROLE, *BY_ID)
)
def learning_curve(session_id: IdPath, db: DbDep, _: AdminDep) -> list[schemas.CurvePoint]:
    """Per policy version: its batch's latent reward (newest fit) with spread, success,
    feedback counts."""
    get_session_or_404(db, session_id)
    latent = reads.latest_latent_means(db, session_id)
    points = []
    for policy in db.scalars(
        select(models.PolicyVersion)
        .where(models.PolicyVersion.session_id == session_id)
        .order_by(models.PolicyVersion.version)
    ):
        trials = db.scalars(
            select(models.Trial).where(models.Trial.policy_version_id == policy.id)
        ).all()
        if not trials:
            continue
        values = [latent[t.id] for t in trials if t.id in latent]
        done = [t for t in trials if t.state == "done"]
        successes = [bool((t.metrics or {}).get("success")) for t in done]
        ids = [t.id for t in trials]
        n_scores = answer_counts.live_scores_for(db, ids)
        n_prefs = answer_counts.comparisons_for(db, ids)
        points.append(
            schemas.CurvePoint(
                policy_version=policy.version,
                batch_index=trials[0].batch_index,
                n_trials=len(trials),
                latent_reward_mean=float(np.mean(values)) if values else None,
                latent_reward_std=float(np.std(values)) if values else None,
                success_rate=float(np.mean(successes)) if successes else None,
                n_scores=n_scores,
                n_preferences=n_prefs,
            )
        )
    return points


@router.get(
    "/{session_id}/policies",
    response_model=list[schemas.PolicyOut],
    responses=errors(*ROLE, *BY_ID),
)
def policies(session_id: IdPath, db: DbDep, _: AdminDep) -> list[schemas.PolicyOut]:
    """Every policy version with its mean at a static and a dynamic approach speed (the
    session's preset's report speeds, or the middle of each of its own bands)."""
    session = get_session_or_404(db, session_id)
    report = SessionConfig.model_validate(session.config).contexts.report_contexts_m_per_s()
    space = parameter_space()
    out = []
    for row in db.scalars(
        select(models.PolicyVersion)
        .where(models.PolicyVersion.session_id == session_id)
        .order_by(models.PolicyVersion.version)
    ):
        policy = policy_from_row(row)
        means = space.clip(policy.mean(np.array(report)))
        out.append(
            schemas.PolicyOut(
                version=row.version,
                created_at=row.created_at,
                reward_fit_id=row.reward_fit_id,
                mean_offset=list(row.mean_offset),
                gains=[list(r) for r in row.gains],
                covariance=[list(r) for r in row.covariance],
                update_report=row.update_report,
                param_names=list(space.names),
                static_m_per_s=report[0],
                dynamic_m_per_s=report[1],
                mean_at_static=means[0].tolist(),
                mean_at_dynamic=means[1].tolist(),
            )
        )
    return out
