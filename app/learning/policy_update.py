"""The protocol's policy update: C-REPS on artificial samples scored by a reward model.

Kupcsik, Hsu, Lee (2015, Sec. 3.2) improve the policy without running the robot: N
artificial contexts s (N,) are drawn, ω (N, d) ~ π(ω | s) clipped to the box [low, high],
each sample is scored by the learned reward model, R = g(s, ω) (N,), and one C-REPS step
(Kupcsik et al. 2013, eqs. 6-8) reweighs them under KL(d ‖ uniform) ≤ ε with a covariance
floor. A failed step keeps the policy (`creps.update`).

The scorer g is the reward model's choice (`SampleScorer`):
- the posterior mean of the latent reward, E[f(x)] (the handover study; ours on the toy);
- one joint sample of the posterior at all N points (the authors' toy-task code;
  `app.learning.reward.joint_posterior_sample`);
- a task's true expected reward (an oracle study: the ceiling for any reward model).

Every study of the project runs this one step: the handover study and the rating server
through `refit.refit`, the toy task through `toy_study.ToyStudy.improve_policy`. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.learning import creps

FloatArray = npt.NDArray[np.float64]
SampleScorer = Callable[[FloatArray, FloatArray], FloatArray]
"""g(s (N,), ω (N, d)) -> R (N,): the reward of each artificial sample."""


@dataclass(frozen=True, eq=False)
class PolicyUpdate:
    """One policy update: the artificial contexts (N,), samples ω (N, d) and rewards R (N,)
    it weighed, and C-REPS's report (`creps.UpdateResult`: the new policy, or the old one
    when the step failed, with its KL, ESS and reason)."""

    contexts: FloatArray
    omega: FloatArray
    rewards: FloatArray
    result: creps.UpdateResult


def improve_policy(
    policy: creps.LinearGaussianPolicy,
    contexts: npt.ArrayLike,
    rng: np.random.Generator,
    low: npt.ArrayLike,
    high: npt.ArrayLike,
    score: SampleScorer,
    *,
    kl_bound: float,
    ridge: float,
    min_std: npt.ArrayLike,
) -> PolicyUpdate:
    """One C-REPS step on artificial samples at the given contexts (module docstring).

    contexts (N,): the artificial contexts, drawn by the caller from its protocol's context
    distribution; rng draws ω (N, d) ~ N(a + K s, Σ), clipped to [low, high] (d,), and
    nothing else; score(s, ω) -> R (N,) must give N finite rewards (ValueError otherwise);
    kl_bound: ε; ridge: the relative ridge of the weighted fit; min_std (d,): the covariance
    floor.
    """
    s = np.asarray(contexts, dtype=np.float64).reshape(-1)
    omega = policy.sample(s, rng, low, high)
    rewards = np.asarray(score(s, omega), dtype=np.float64).reshape(-1)
    if rewards.shape != (len(s),) or not np.all(np.isfinite(rewards)):
        raise ValueError(
            f"the sample scorer must return {len(s)} finite rewards, got shape {rewards.shape}"
        )
    result = creps.update(policy, s, omega, rewards, epsilon=kl_bound, ridge=ridge, min_std=min_std)
    return PolicyUpdate(contexts=s, omega=omega, rewards=rewards, result=result)
