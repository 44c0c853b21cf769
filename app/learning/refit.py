"""One refit of the protocol: the reward GP on all feedback so far, then one C-REPS update.

`reward_data` builds the GP's inputs x = [ω, s] (n_kept, d + 1) and feedback (`answers`);
`fit_reward_model` fits σ_f, ℓ on the Laplace evidence (warm start + restarts, optional
log-normal prior on ℓ) or holds them; `fit_reward` is the Laplace MAP at fixed
hyperparameters. `refit`: evidence fit, Laplace MAP, per-trial latent reward mean and std,
then C-REPS (ε = 0.5, 500 artificial samples, Kupcsik et al. 2015, Sec. 3.2) with a
covariance floor (`policy_update`); a failed update keeps the policy. The rating server
calls the same functions with trials and feedback read from its database. Pure numpy/scipy.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from app.learning import creps
from app.learning.answers import Preference, Score, to_feedback
from app.learning.policy_update import SampleScorer, improve_policy
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.reward import (
    Feedback,
    HyperparameterFit,
    Hyperparameters,
    LaplaceFit,
    fit_hyperparameters,
    fit_map,
)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class RefitResult:
    """One refit of the protocol.

    hyp, fit: the evidence-fitted hyperparameters and the Laplace fit at them;
    latent_mean, latent_std (n,): posterior mean and std of each trial's latent reward f
    (NaN for trials dropped from the fit); score_offset: the mean of the raters' fitted
    offsets (f + score_offset is on the 1-10 scale; 0 without offsets); log_evidence;
    policy: the new policy (the old one when the update failed); kl, ess, success, reason:
    the C-REPS report; artificial_contexts (N,), artificial_omega (N, d),
    artificial_rewards (N,): the samples the update weighed and their rewards;
    model_rewards (N,): the GP's posterior mean at the same samples (the rewards themselves
    unless `score_samples` scored them); seconds: wall time; rater_ids: the raters in the
    numbering of the fit's per-rater values (`to_feedback`: the offsets over the first
    ones, `hyp.rater_noise_scales` over all, twice with `hyp.rater_noise_by_kind`).
    """

    hyp: Hyperparameters
    fit: LaplaceFit
    latent_mean: FloatArray
    latent_std: FloatArray
    score_offset: float
    log_evidence: float
    policy: creps.LinearGaussianPolicy
    kl: float
    ess: float
    success: bool
    reason: str
    artificial_contexts: FloatArray
    artificial_omega: FloatArray
    artificial_rewards: FloatArray
    model_rewards: FloatArray
    seconds: float
    rater_ids: list[Any]

    @property
    def noise_by_rater(self) -> dict[Any, float]:
        """Each rater's fitted noise scale κ by rater id: its one κ, or by kind its
        comparisons' (empty without per-rater noise)."""
        kappa = self.hyp.rater_noise_scales
        if kappa is None:
            return {}
        ones = kappa[: len(self.rater_ids)]  # by kind, the comparisons' come first
        return {r: float(k) for r, k in zip(self.rater_ids, ones, strict=True)}

    @property
    def score_noise_by_rater(self) -> dict[Any, float]:
        """Each rater's fitted noise scale of its scores by rater id, when the fit has one
        per kind (`Hyperparameters.rater_noise_by_kind`); empty otherwise."""
        kappa = self.hyp.rater_noise_scales
        if kappa is None or not self.hyp.rater_noise_by_kind:
            return {}
        scores = kappa[len(self.rater_ids) :]
        return {r: float(k) for r, k in zip(self.rater_ids, scores, strict=True)}


def noise_scales_for(
    by_rater: Mapping[Any, float],
    rater_ids: Sequence[Any],
    score_by_rater: Mapping[Any, float] | None = None,
) -> FloatArray | None:
    """κ for raters in a fit's own numbering from κ by rater id (a rater it does not name:
    1): (len(rater_ids),), or with `score_by_rater` (by kind) the comparisons' then the
    scores' (2 len(rater_ids),); None for an empty mapping (one noise for everybody)."""
    if not by_rater:
        return None
    kinds = [by_rater] if not score_by_rater else [by_rater, score_by_rater]
    return np.asarray(
        [float(kind.get(r, 1.0)) for kind in kinds for r in rater_ids], dtype=np.float64
    )


def fit_reward(
    omega: npt.ArrayLike,
    contexts_m_per_s: npt.ArrayLike,
    scores: Sequence[Score],
    preferences: Sequence[Preference],
    hyp: Hyperparameters,
    space: ParameterSpace,
    *,
    keep: npt.ArrayLike | None = None,
    noise_by_rater: Mapping[Any, float] | None = None,
    score_noise_by_rater: Mapping[Any, float] | None = None,
) -> tuple[LaplaceFit, Feedback]:
    """The Laplace fit at fixed hyperparameters over the kept trials (no evidence fit).
    noise_by_rater (a refit's `RefitResult.noise_by_rater`, with its
    `score_noise_by_rater` when it fitted one per kind), when given, sets hyp's κ for this
    fit's own numbering of the raters (`noise_scales_for`)."""
    x, fb, rater_ids = reward_data(omega, contexts_m_per_s, scores, preferences, space, keep=keep)
    if noise_by_rater is not None:
        hyp = replace(
            hyp,
            rater_noise_scales=noise_scales_for(noise_by_rater, rater_ids, score_noise_by_rater),
            rater_noise_by_kind=bool(noise_by_rater and score_noise_by_rater),
        )
    return fit_map(x, fb, hyp), fb


def reward_data(
    omega: npt.ArrayLike,
    contexts_m_per_s: npt.ArrayLike,
    scores: Sequence[Score],
    preferences: Sequence[Preference],
    space: ParameterSpace,
    *,
    keep: npt.ArrayLike | None = None,
) -> tuple[FloatArray, Feedback, list[Any]]:
    """The GP's inputs x (n_kept, d + 1) of the kept trials (keep (n,) bool; None: all),
    their feedback, renumbered over the kept trials, and the rater ids in its numbering
    (`to_feedback`)."""
    om = np.asarray(omega, dtype=np.float64).reshape(-1, space.n_params)
    fb, rater_ids = to_feedback(len(om), scores, preferences, keep)
    kept = np.ones(len(om), dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    x = space.gp_inputs(om[kept], np.asarray(contexts_m_per_s, dtype=np.float64)[kept])
    return x, fb, rater_ids


def fit_reward_model(
    x: FloatArray,
    feedback: Feedback,
    previous_hyp: Hyperparameters | None,
    config: ProtocolConfig,
    rng: np.random.Generator,
) -> HyperparameterFit:
    """The protocol's reward GP on inputs x (n, d + 1) (`ParameterSpace.gp_inputs`).

    σ_f, ℓ maximise the Laplace evidence from previous_hyp (None: the config's initial
    values) and `config.restarts` random starts, plus the log prior of ℓ when
    `config.lengthscale_prior` is set; with `config.reward_hyperparameters` "fixed" they are
    held at the config's initial values and only the MAP is found, or with
    `config.rater_noise` "per_rater" only the raters' noise scales are fitted on the
    evidence.
    """
    if config.reward_hyperparameters == "evidence":
        start = replace(  # the config says how many noise scales, whatever the last fit had
            previous_hyp or config.initial_hyperparameters(x.shape[1]),
            rater_noise_by_kind=config.rater_noise == "per_rater_and_kind",
        )
        return fit_hyperparameters(
            x,
            feedback,
            start,
            rng=rng,
            restarts=config.restarts,
            lengthscale_prior=config.lengthscale_prior,
            learn_rater_noise=config.rater_noise != "shared",
        )
    fixed = config.initial_hyperparameters(x.shape[1])
    if config.rater_noise != "shared":
        return fit_hyperparameters(
            x, feedback, fixed, rng=rng, learn_rater_noise=True, learn_kernel=False
        )
    held = fit_map(x, feedback, fixed)
    return HyperparameterFit(hyp=fixed, fit=held, restarts=0, log_evidence=held.log_evidence)


def refit(
    omega: npt.ArrayLike,
    contexts_m_per_s: npt.ArrayLike,
    success: npt.ArrayLike,
    scores: Sequence[Score],
    preferences: Sequence[Preference],
    previous_hyp: Hyperparameters | None,
    policy: creps.LinearGaussianPolicy,
    space: ParameterSpace,
    config: ProtocolConfig,
    rng: np.random.Generator,
    *,
    score_samples: SampleScorer | None = None,
) -> RefitResult:
    """Reward refit and policy update from all trials so far (protocol: refit).

    omega (n, d): the ω each trial used; contexts_m_per_s (n,): the context the trial is
    learned with (the robot's estimate); success (n,) bool: used only when
    config.drop_failed_trials. previous_hyp: the warm start (None: the config's initial
    hyperparameters).

    1. σ_f, ℓ maximise the Laplace evidence −S(f̂) − ½ log|I + K W| (`fit_hyperparameters`;
       plus the log prior of ℓ with `config.lengthscale_prior`), or are held at the
       config's initial values when `config.reward_hyperparameters` is "fixed".
    2. Latent rewards: f̂ and sqrt(diag((K⁻¹ + W)⁻¹)) at the trials.
    3. C-REPS: N = n_artificial contexts from the config's mixture, ω ~ π(ω | s) clipped to
       the box, R = the posterior mean of f at [ω, s] (the paper); maximise E_d[R] subject
       to KL(d ‖ uniform) ≤ ε (Kupcsik et al. 2013, eqs. 6-8) with the covariance floor
       `config.min_std(space)` (`policy_update.improve_policy`, the step every study runs).
       A failed update keeps `policy`.
       score_samples(s (N,), ω (N, d)) -> R (N,), when given, scores the artificial samples
       instead of the GP (an oracle study: the rater's true utility of simulated outcomes,
       the ceiling for any reward model); the GP is still fitted for the latent report.
    """
    start = time.perf_counter()
    config.validate()
    om = np.asarray(omega, dtype=np.float64).reshape(-1, space.n_params)
    s = np.asarray(contexts_m_per_s, dtype=np.float64).reshape(-1)
    ok = np.asarray(success, dtype=bool).reshape(-1)
    n = len(om)
    if s.shape != (n,) or ok.shape != (n,):
        raise ValueError(
            f"omega ({n}, d), contexts ({s.shape}) and success ({ok.shape}) "
            "must describe the same trials"
        )
    if not (np.all(np.isfinite(om)) and np.all(np.isfinite(s))):
        raise ValueError("omega and contexts must be finite")
    keep = ok if config.drop_failed_trials else np.ones(n, dtype=bool)
    if keep.sum() < 2:
        raise ValueError("need at least 2 trials to refit")
    x, fb, rater_ids = reward_data(om, s, scores, preferences, space, keep=keep)
    if fb.n_terms == 0:
        raise ValueError("no feedback to fit the reward model to")
    fitted = fit_reward_model(x, fb, previous_hyp, config, rng)
    fit = fitted.fit
    n_kept = int(keep.sum())
    std = np.sqrt(np.maximum(np.diag(fit.posterior_covariance())[:n_kept], 0.0))
    latent_mean = np.full(n, np.nan)
    latent_std = np.full(n, np.nan)
    latent_mean[keep] = fit.f_map[:n_kept]
    latent_std[keep] = std
    offset = float(np.mean(fit.f_map[n_kept:])) if len(fit.f_map) > n_kept else 0.0

    def model_mean(s: FloatArray, omega: FloatArray) -> FloatArray:
        return fit.predict(space.gp_inputs(omega, s))[0]

    step = improve_policy(
        policy,
        config.draw_contexts(config.n_artificial, rng),
        rng,
        space.low,
        space.high,
        model_mean if score_samples is None else score_samples,
        kl_bound=config.kl_bound,
        ridge=config.ridge,
        min_std=config.min_std(space),
    )
    update = step.result
    model_r = step.rewards if score_samples is None else model_mean(step.contexts, step.omega)
    return RefitResult(
        hyp=fitted.hyp,
        fit=fit,
        latent_mean=latent_mean,
        latent_std=latent_std,
        score_offset=offset,
        log_evidence=fitted.log_evidence,
        policy=update.policy,
        kl=update.kl,
        ess=update.ess,
        success=update.success,
        reason=update.reason,
        artificial_contexts=step.contexts,
        artificial_omega=step.omega,
        artificial_rewards=step.rewards,
        model_rewards=model_r,
        seconds=time.perf_counter() - start,
        rater_ids=rater_ids,
    )
