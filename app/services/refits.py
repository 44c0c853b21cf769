"""One refit of a session: database rows → `app.learning.refit.refit` → new rows.

Three steps, so that only plain data crosses into the refit process:

1. `gather_inputs` (server, a thread): the session's done trials in order, their ω and the
   context they are learned with (the robot's estimate, the true speed when the tracker
   never gave one), every live score and every live preference (with rater ids), the
   previous fit's hyperparameters (warm start) and the newest policy.
2. `compute_refit` (the refit process): the evidence fit of the reward GP, the Laplace
   posterior's latent rewards per trial and one C-REPS update (`refit`).
3. `store_refit` (server, a thread): a `reward_fits` row (hyperparameters, evidence, the ids
   of the feedback rows it used, seconds), `latent_rewards` per trial, a new
   `policy_versions` row, and, when the batch was complete, the next batch queued from
   the new policy (or the session finished at `max_trials`). One transaction.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db import models
from app.learning import answers, creps
from app.learning.jobs import plan_batch, policy_callable
from app.learning.refit import refit
from app.learning.reward import Hyperparameters
from app.services import queue, reads
from app.services.protocol import (
    parameter_space,
    policy_from_row,
    protocol_config,
    session_rng,
)
from app.services.session_config import SessionConfig


@dataclass(frozen=True)
class RefitInputs:
    """Everything one refit needs, as plain picklable data."""

    session_id: int
    config: dict[str, Any]
    trigger: str
    batch_complete: bool  # complete with no newer batch yet: the refit queues the next one
    batch_index: int
    trial_ids: list[int]
    omega: list[list[float]]
    contexts_m_per_s: list[float]
    success: list[bool]
    scores: list[answers.Score]
    preferences: list[answers.Preference]
    score_row_ids: list[int]
    preference_row_ids: list[int]
    previous_hyperparameters: dict[str, Any] | None
    policy: dict[str, Any]
    fit_number: int


@dataclass(frozen=True)
class RefitOutputs:
    """What a refit produced, as plain data (see `app.learning.refit.RefitResult`)."""

    hyperparameters: dict[str, Any]
    log_evidence: float
    latent_mean: list[float]
    latent_std: list[float]
    score_offset: float
    policy: dict[str, Any]
    update_report: dict[str, Any]
    seconds: float
    error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- conversions


NOISE_BY_RATER = "rater_noise_by_rater"
"""The key of a stored fit's noise scale κ per rater id (str(id) -> κ), beside the
hyperparameters: the positional `rater_noise_scales` follow the fit's own numbering."""


SCORE_NOISE_BY_RATER = "rater_score_noise_by_rater"
"""The key of a stored fit's noise scale of the scores per rater id, when it fitted one per
kind (`rater_noise` "per_rater_and_kind"; `NOISE_BY_RATER` then holds the comparisons')."""


def noise_by_rater(data: dict[str, Any], key: str = NOISE_BY_RATER) -> dict[int, float]:
    """A stored fit's κ by rater id (`NOISE_BY_RATER`, or the scores' with
    `SCORE_NOISE_BY_RATER`; empty without them)."""
    return {int(r): float(k) for r, k in (data.get(key) or {}).items()}


def hyperparameters_to_json(hyp: Hyperparameters) -> dict[str, Any]:
    """Every field of the GP hyperparameters, arrays as lists."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(hyp):
        value = getattr(hyp, f.name)
        out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
    return out


def hyperparameters_from_json(data: dict[str, Any]) -> Hyperparameters:
    """Inverse of `hyperparameters_to_json`; unknown keys are ignored, missing ones default."""
    names = {f.name for f in dataclasses.fields(Hyperparameters)}
    return Hyperparameters(**{k: v for k, v in data.items() if k in names})


def policy_to_json(policy: creps.LinearGaussianPolicy) -> dict[str, Any]:
    return {
        "mean_offset": policy.a.tolist(),
        "gains": policy.K.tolist(),
        "covariance": policy.Sigma.tolist(),
    }


def _policy_from_json(data: dict[str, Any]) -> creps.LinearGaussianPolicy:
    return creps.LinearGaussianPolicy(
        a=np.asarray(data["mean_offset"], dtype=np.float64),
        K=np.asarray(data["gains"], dtype=np.float64),
        Sigma=np.asarray(data["covariance"], dtype=np.float64),
    )


# --------------------------------------------------------------------------- 1. gather


class HasContexts(Protocol):
    """A trial row, or the two columns of one."""

    context_true_m_per_s: float
    context_estimated_m_per_s: float | None


def learning_context(trial: HasContexts) -> float:
    """The context a trial is learned with: the robot's estimate, else the true speed."""
    if trial.context_estimated_m_per_s is not None:
        return float(trial.context_estimated_m_per_s)
    return float(trial.context_true_m_per_s)


def gather_inputs(
    db: Session, session: models.LearningSession, *, trigger: str, batch_complete: bool
) -> RefitInputs | None:
    """The refit's inputs from the database; None if there is no feedback to learn from."""
    trials = db.scalars(
        select(models.Trial)
        .where(models.Trial.session_id == session.id, models.Trial.state == "done")
        .order_by(models.Trial.index_in_session)
    ).all()
    position = {t.id: k for k, t in enumerate(trials)}
    scores = db.scalars(
        select(models.Score)
        .join(models.Trial, models.Trial.id == models.Score.trial_id)
        .where(models.Trial.session_id == session.id, models.live_answer(models.Score))
        .order_by(models.Score.id)
    ).all()
    prefs = db.scalars(
        select(models.Preference)
        .where(models.Preference.session_id == session.id, models.live_answer(models.Preference))
        .order_by(models.Preference.id)
    ).all()
    used_scores = [s for s in scores if s.trial_id in position]
    used_prefs = [p for p in prefs if p.trial_a_id in position and p.trial_b_id in position]
    informative = [p for p in used_prefs if p.choice != "cant_tell"]
    if len(trials) < 2 or not (used_scores or informative):
        return None
    last_fit = reads.latest_fit(db, session.id)
    newest = reads.latest_policy(db, session.id)
    if newest is None:
        raise RuntimeError(f"session {session.id} has no policy version")
    n_fits = (
        db.scalar(
            select(func.count())
            .select_from(models.RewardFit)
            .where(models.RewardFit.session_id == session.id)
        )
        or 0
    )
    batch = reads.current_batch(db, session.id) or 0
    space = parameter_space()
    omega = []
    for t in trials:
        if t.params is not None:
            omega.append([float(v) for v in t.params])
        else:  # the policy was never asked: what it would have chosen at the true speed
            fn = policy_callable(
                policy_from_row(db.get_one(models.PolicyVersion, t.policy_version_id)),
                space,
                t.policy_noise,
            )
            omega.append(fn(t.context_true_m_per_s).tolist())
    return RefitInputs(
        session_id=session.id,
        config=dict(session.config),
        trigger=trigger,
        batch_complete=batch_complete,
        batch_index=int(batch),
        trial_ids=[t.id for t in trials],
        omega=omega,
        contexts_m_per_s=[learning_context(t) for t in trials],
        success=[bool((t.metrics or {}).get("success", False)) for t in trials],
        scores=[
            answers.Score(position[s.trial_id], float(s.score), s.rater_id) for s in used_scores
        ],
        preferences=[
            answers.Preference(position[p.trial_a_id], position[p.trial_b_id], p.choice, p.rater_id)
            for p in used_prefs
        ],
        score_row_ids=[s.id for s in used_scores],
        preference_row_ids=[p.id for p in used_prefs],
        previous_hyperparameters=None if last_fit is None else dict(last_fit.hyperparameters),
        policy={
            "mean_offset": newest.mean_offset,
            "gains": newest.gains,
            "covariance": newest.covariance,
            "version": newest.version,
        },
        fit_number=int(n_fits),
    )


# --------------------------------------------------------------------------- 2. compute


def compute_refit(inputs: RefitInputs) -> RefitOutputs:
    """The reward fit and policy update (`refit`), in the refit process."""
    start = time.perf_counter()
    config = SessionConfig.model_validate(inputs.config)
    protocol = protocol_config(config)
    previous = (
        None
        if inputs.previous_hyperparameters is None
        else hyperparameters_from_json(inputs.previous_hyperparameters)
    )
    if previous is not None and previous.score_model != protocol.score_model:
        previous = None
    if previous is not None:  # numbered by the last fit's raters: κ starts afresh at 1
        previous = dataclasses.replace(previous, rater_noise_scales=None)
    result = refit(
        np.asarray(inputs.omega, dtype=np.float64),
        np.asarray(inputs.contexts_m_per_s, dtype=np.float64),
        np.asarray(inputs.success, dtype=bool),
        inputs.scores,
        inputs.preferences,
        previous,
        _policy_from_json(inputs.policy),
        parameter_space(),
        protocol,
        session_rng(config, "refit", inputs.fit_number),
    )
    hyperparameters = hyperparameters_to_json(result.hyp)
    for key, by_rater in (
        (NOISE_BY_RATER, result.noise_by_rater),
        (SCORE_NOISE_BY_RATER, result.score_noise_by_rater),
    ):
        if by_rater:
            hyperparameters[key] = {str(r): k for r, k in by_rater.items()}
    return RefitOutputs(
        hyperparameters=hyperparameters,
        log_evidence=float(result.log_evidence),
        latent_mean=[float(v) for v in result.latent_mean + result.score_offset],
        latent_std=[float(v) for v in result.latent_std],
        score_offset=float(result.score_offset),
        policy=policy_to_json(result.policy),
        update_report={
            "kl": _finite(result.kl),
            "ess": _finite(result.ess),
            "success": bool(result.success),
            "reason": result.reason,
            "kl_bound": protocol.kl_bound,
            "n_artificial": len(result.artificial_rewards),
        },
        seconds=time.perf_counter() - start,
    )


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


# --------------------------------------------------------------------------- 3. store


def store_refit(
    db: Session, inputs: RefitInputs, outputs: RefitOutputs, *, queue_next: bool
) -> models.PolicyVersion:
    """Store the fit, latent rewards and the new policy; queue the next batch. One commit."""
    fit = models.RewardFit(
        session_id=inputs.session_id,
        hyperparameters=outputs.hyperparameters,
        log_evidence=outputs.log_evidence,
        feedback_rows={"scores": inputs.score_row_ids, "preferences": inputs.preference_row_ids},
        n_trials=len(inputs.trial_ids),
        seconds=outputs.seconds,
        trigger=inputs.trigger,
    )
    db.add(fit)
    db.flush()
    for trial_id, mean, std in zip(
        inputs.trial_ids, outputs.latent_mean, outputs.latent_std, strict=True
    ):
        if np.isfinite(mean) and np.isfinite(std):
            db.add(
                models.LatentReward(
                    reward_fit_id=fit.id, trial_id=trial_id, mean=float(mean), std=float(std)
                )
            )
    version = int(inputs.policy["version"]) + 1
    policy = models.PolicyVersion(
        session_id=inputs.session_id,
        version=version,
        mean_offset=outputs.policy["mean_offset"],
        gains=outputs.policy["gains"],
        covariance=outputs.policy["covariance"],
        reward_fit_id=fit.id,
        update_report=outputs.update_report,
    )
    db.add(policy)
    db.flush()
    if queue_next:
        session = db.get_one(models.LearningSession, inputs.session_id)
        queue_batch(db, session, policy, inputs.batch_index + 1)
    db.commit()
    return policy


def queue_batch(
    db: Session, session: models.LearningSession, policy: models.PolicyVersion, batch_index: int
) -> int:
    """Queue batch `batch_index` under `policy`; finish the session past max_trials.

    Returns the number of trials queued. Not committed here.
    """
    config = SessionConfig.model_validate(session.config)
    indices = config.batch_range(batch_index)
    if batch_index >= config.n_batches or len(indices) == 0:
        session.state = "finished"
        return 0
    jobs = plan_batch(
        policy_from_row(policy),
        len(indices),
        session_rng(config, "plan", batch_index),
        protocol_config(config),
    )
    queue.add_trials(
        db,
        session_id=session.id,
        policy_version_id=policy.id,
        batch_index=batch_index,
        first_index=indices.start,
        contexts_m_per_s=[j.context_m_per_s for j in jobs],
        seeds=[j.seed for j in jobs],
        noises=np.array([j.z for j in jobs]),
    )
    return len(indices)
