"""What the headless study records after the initial trials and after each update
(`BatchRecord`, app.learning.study.HandoverStudy), and the records as JSON-able dicts."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass
class BatchRecord:
    """The study's state after the initial trials or one update (JSON-able fields).

    trials: trials run when this policy's batch is done (40, 50, ...); true_utility*:
    the rater's ground truth of the policy mean's evaluation trials (1-10; all, static,
    dynamic); latent_reward*: the model's posterior mean of the same trials' latent reward
    on the score scale (NaN before the first fit); eval_success_rate: success of the mean's
    evaluation trials; true_utility_exploring*, eval_success_rate_exploring: the same for
    the policy with its exploration noise (NaN unless `EvaluationConfig.explore`);
    batch_success_rate: success of the batch's (exploring) trials;
    n_preferences, n_ties, n_scores: feedback given in the batch; policy_mean_static /
    _dynamic: the policy mean ω (d,) at the two report contexts; kl, ess, update_success,
    reason: the C-REPS report of the update that made this policy (None for the initial);
    model_rank_correlation: in an oracle study, Spearman's ρ between the GP's posterior mean
    and the true utility on that update's artificial samples (how well the reward model
    ranks what C-REPS weighs; NaN otherwise); rater_noise_scales, rater_answers: with a
    panel, each panel rater's noise scale κ in the refit that made this policy (its
    comparisons' when the fit has one per kind; empty without per-rater noise), its
    scores' κ in rater_score_noise_scales (empty unless one per kind), and the answers
    (scores and comparisons, ties included) it had given by then, by rater name (empty
    without a panel and for the initial policy).
    """

    trials: int
    true_utility: float
    true_utility_static: float
    true_utility_dynamic: float
    latent_reward: float
    latent_reward_static: float
    latent_reward_dynamic: float
    eval_success_rate: float
    true_utility_exploring: float
    true_utility_exploring_static: float
    true_utility_exploring_dynamic: float
    eval_success_rate_exploring: float
    batch_success_rate: float
    n_preferences: int
    n_ties: int
    n_scores: int
    policy_mean_static: list[float]
    policy_mean_dynamic: list[float]
    kl: float | None = None
    ess: float | None = None
    update_success: bool | None = None
    reason: str = ""
    refit_seconds: float = 0.0
    model_rank_correlation: float = math.nan
    rater_noise_scales: dict[str, float] = field(default_factory=dict)
    rater_score_noise_scales: dict[str, float] = field(default_factory=dict)
    rater_answers: dict[str, int] = field(default_factory=dict)


def study_records_as_dicts(records: Sequence[BatchRecord]) -> list[dict[str, Any]]:
    """Records as plain dicts (JSON-able)."""
    return [dict(vars(r)) for r in records]
