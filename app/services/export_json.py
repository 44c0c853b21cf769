"""The JSON export of a session (format `handover-lab-session/1`): everything to reanalyse
or re-import it.

It holds every row of the session — withdrawn feedback included, with rater ids, timestamps
and client ids, and each answer's timing and flags (`app.services.watching`: how long after
serving it came, how long its replay takes to watch, whether it could have been watched, and
whether it came within a second of the rater's previous answer) — the policy versions, the
reward fits with the ids of the feedback rows each used, the latent rewards per fit, and
the raters' agreement as the live answers give it (`app.services.agreement`; derived, so an
import recomputes it rather than reading it). Tokens and file paths are never exported.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services import agreement, watching
from app.services.export_format import FIT_FIELDS, FORMAT, POLICY_FIELDS, TRIAL_FIELDS


def _value(v: Any) -> Any:
    return v.isoformat() if isinstance(v, dt.datetime) else v


def _row(obj: Any, names: tuple[str, ...]) -> dict[str, Any]:
    return {n: _value(getattr(obj, n)) for n in names}


def export_session(db: Session, session: models.LearningSession) -> dict[str, Any]:
    """The whole session as one JSON-ready dict (see the module docstring)."""
    sid = session.id
    trials = db.scalars(
        select(models.Trial)
        .where(models.Trial.session_id == sid)
        .order_by(models.Trial.index_in_session)
    ).all()
    trial_ids = [t.id for t in trials]
    raters = db.scalars(
        select(models.Rater).where(models.Rater.session_id == sid).order_by(models.Rater.id)
    ).all()
    rater_ids = [r.id for r in raters]
    subs = {
        s.id: s
        for s in db.scalars(
            select(models.Submission).where(models.Submission.rater_id.in_(rater_ids))
        )
    }

    flags = watching.answer_flags(list(subs.values()))

    def sub(row: Any) -> dict[str, Any]:
        s = subs[row.submission_id]
        out = {"client_id": s.client_id, "submitted_at": _value(s.created_at)}
        if s.id in flags:
            f = flags[s.id]
            out |= {
                "served_to_answer_s": s.served_to_answer_s,
                "watch_s": s.watch_s,
                "could_have_watched": f.could_have_watched,
                "after_previous_answer_s": f.after_previous_s,
                "rapid": f.rapid,
            }
        return out

    scores = db.scalars(
        select(models.Score).where(models.Score.trial_id.in_(trial_ids)).order_by(models.Score.id)
    ).all()
    prefs = db.scalars(
        select(models.Preference)
        .where(models.Preference.session_id == sid)
        .order_by(models.Preference.id)
    ).all()
    skips = db.scalars(
        select(models.Skip).where(models.Skip.rater_id.in_(rater_ids)).order_by(models.Skip.id)
    ).all()
    undos = db.scalars(
        select(models.Undo).where(models.Undo.rater_id.in_(rater_ids)).order_by(models.Undo.id)
    ).all()
    fits = db.scalars(
        select(models.RewardFit)
        .where(models.RewardFit.session_id == sid)
        .order_by(models.RewardFit.id)
    ).all()
    latents = db.scalars(
        select(models.LatentReward).where(models.LatentReward.trial_id.in_(trial_ids))
    ).all()
    return {
        "format": FORMAT,
        "exported_at": dt.datetime.now(dt.UTC).isoformat(),
        "session": {
            "id": sid,
            "name": session.name,
            "state": session.state,
            "config": session.config,
            "created_at": _value(session.created_at),
        },
        "raters": [
            {
                "id": r.id,
                "name": r.name,
                "is_synthetic": r.is_synthetic,
                "created_at": _value(r.created_at),
            }
            for r in raters
        ],
        "policy_versions": [
            _row(p, POLICY_FIELDS)
            for p in db.scalars(
                select(models.PolicyVersion)
                .where(models.PolicyVersion.session_id == sid)
                .order_by(models.PolicyVersion.version)
            )
        ],
        "trials": [_row(t, TRIAL_FIELDS) for t in trials],
        "scores": [
            {
                "id": s.id,
                "rater_id": s.rater_id,
                "trial_id": s.trial_id,
                "score": s.score,
                "created_at": _value(s.created_at),
                "withdrawn_at": _value(s.withdrawn_at),
                "replaced_by_id": s.replaced_by_id,
                "repeat_of_id": s.repeat_of_id,
                **sub(s),
            }
            for s in scores
        ],
        "preferences": [
            {
                "id": p.id,
                "rater_id": p.rater_id,
                "trial_a_id": p.trial_a_id,
                "trial_b_id": p.trial_b_id,
                "choice": p.choice,
                "created_at": _value(p.created_at),
                "withdrawn_at": _value(p.withdrawn_at),
                "replaced_by_id": p.replaced_by_id,
                "repeat_of_id": p.repeat_of_id,
                **sub(p),
            }
            for p in prefs
        ],
        "skips": [
            {
                "id": k.id,
                "rater_id": k.rater_id,
                "trial_id": k.trial_id,
                "other_trial_id": k.other_trial_id,
                "created_at": _value(k.created_at),
                "withdrawn_at": _value(k.withdrawn_at),
                **sub(k),
            }
            for k in skips
        ],
        "undos": [
            {
                "id": u.id,
                "rater_id": u.rater_id,
                "target_kind": u.target_kind,
                "target_id": u.target_id,
                "created_at": _value(u.created_at),
                **sub(u),
            }
            for u in undos
        ],
        "reward_fits": [_row(f, FIT_FIELDS) for f in fits],
        "latent_rewards": [
            {"reward_fit_id": r.reward_fit_id, "trial_id": r.trial_id, "mean": r.mean, "std": r.std}
            for r in latents
        ],
        "agreement": agreement.session_agreement(db, sid),
    }
