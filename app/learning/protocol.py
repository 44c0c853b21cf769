"""The study protocol's spaces and numbers: where ω lives and every setting of the protocol.

Kupcsik, Hsu, Lee (ISRR 2015) learn the handover controller's ω (7,) as a function of the
taker's approach speed s (m/s): 40 initial trials from the hand-tuned policy, then after every
batch of 10 trials the latent reward is re-estimated from all feedback (GP, `reward`) and
the policy is improved by contextual REPS on 500 artificial (s, ω) scored by the GP
posterior mean (`creps`). This module holds what every step of that protocol reads:

- `ParameterSpace`: the box [low, high] (d,) ω lives in, the context range the GP
  normalises s with, the GP's normalised inputs x = [ω, s] (n, d + 1) and the initial
  policy π_0(ω | s) = N(initial_mean, diag(initial_std²)), K = 0;
- `ProtocolConfig`: every number of the protocol (the paper's where it gives one), validated
  by name (`validate`), with the GP's starting hyperparameters, the covariance floor and the
  context distribution trials and artificial samples are drawn from.

The steps themselves: `jobs` (trial jobs), `answers` (feedback), `query_choice` (queries),
`refit` (reward fit and policy update), `study` (the headless study). Pure numpy.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from app.learning import creps, kernels, queries
from app.learning.contexts import AUTHORS, ContextPreset
from app.learning.reward import SCORE_MODELS, Hyperparameters, ScoreModel

FloatArray = npt.NDArray[np.float64]

RewardHyperparameters = Literal["evidence", "fixed"]
"""How the reward GP gets σ_f and ℓ: fitted on the evidence, or held at the config's values."""
REWARD_HYPERPARAMETERS: tuple[RewardHyperparameters, ...] = get_args(RewardHyperparameters)
RaterNoise = Literal["shared", "per_rater", "per_rater_and_kind"]
"""One comparison and score noise for every rater (the paper), a noise scale per rater
fitted on the evidence beside σ_f and ℓ (ours: a careless rater's answers weigh less), or
two per rater, one for its comparisons and one for its scores (ours: a rater careless in
one kind of answer weighs less in that kind)."""
RATER_NOISE: tuple[RaterNoise, ...] = get_args(RaterNoise)


@dataclass(frozen=True, eq=False)
class ParameterSpace:
    """The box ω lives in and the initial policy (built by the caller from sim.params.PARAMS).

    names (d,); low, high, initial_mean, initial_std: (d,); context_low_m_per_s,
    context_high_m_per_s: the context range the GP normalises s with (the simulator's
    0.1-1.6 m/s).
    """

    names: tuple[str, ...]
    low: FloatArray
    high: FloatArray
    initial_mean: FloatArray
    initial_std: FloatArray
    context_low_m_per_s: float = 0.1
    context_high_m_per_s: float = 1.6

    def __post_init__(self) -> None:
        d = len(self.names)
        for name in ("low", "high", "initial_mean", "initial_std"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.shape != (d,) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"{name} must be {d} finite values (one per name), got shape {arr.shape}"
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if d < 1:
            raise ValueError("names must name at least one parameter")
        if np.any(self.low >= self.high):
            raise ValueError("low must be below high in every dimension")
        if np.any((self.initial_mean < self.low) | (self.initial_mean > self.high)):
            raise ValueError("initial_mean must lie inside the box")
        if np.any(self.initial_std <= 0):
            raise ValueError("initial_std must be > 0 in every dimension")
        if not self.context_low_m_per_s < self.context_high_m_per_s:
            raise ValueError("context_low_m_per_s must be below context_high_m_per_s")

    @property
    def n_params(self) -> int:
        """d, the dimension of ω."""
        return len(self.names)

    def clip(self, omega: npt.ArrayLike) -> FloatArray:
        """ω (..., d) clipped into the box, as the authors clipped every sample."""
        return np.clip(np.asarray(omega, dtype=np.float64), self.low, self.high)

    def gp_inputs(self, omega: npt.ArrayLike, contexts_m_per_s: npt.ArrayLike) -> FloatArray:
        """Normalised GP inputs x = [ω, s] (n, d + 1) for ω (n, d) and s (n,): each
        dimension mapped from its box to [0, 1] (`kernels.normalise`)."""
        om = np.asarray(omega, dtype=np.float64).reshape(-1, self.n_params)
        s = np.asarray(contexts_m_per_s, dtype=np.float64).reshape(-1, 1)
        low = np.r_[self.low, self.context_low_m_per_s]
        high = np.r_[self.high, self.context_high_m_per_s]
        return kernels.normalise(np.hstack([om, s]), low, high)

    def initial_policy(self) -> creps.LinearGaussianPolicy:
        """π_0(ω | s) = N(initial_mean, diag(initial_std²)), K = 0 (the authors' start)."""
        return creps.LinearGaussianPolicy.initial(self.initial_mean, self.initial_std)


@dataclass(frozen=True)
class ProtocolConfig:
    """Every number of the protocol; the paper's where it gives one (docs/sources.md).

    Context distribution: with probability `dynamic_fraction` a dynamic approach
    s ~ U(dynamic_context_m_per_s), else a static one s ~ U(static_context_m_per_s); the
    default bands are the `authors` preset of app/learning/contexts.py (the paper's four
    levels, half static and half dynamic, as the authors drew them). The same distribution
    draws the 500 artificial contexts of the policy update. `with_contexts` takes a preset.

    Scores (ours): a score is asked for on every `score_every`-th trial (1: every trial,
    the rater decides whether to answer: the synthetic one mostly for very good or very bad
    trials, as the paper's raters did).

    GP (ours where the paper fits or is silent): σ_p, σ_a, τ fixed; σ_a = 1 on the raw
    scale is the paper's; σ_p = 1.56 is the value the authors' evidence fit found on their
    handover data: the GP sees only [ω, ŝ], so the person's variation from trial to trial
    is noise to it, and a smaller σ_p (0.7, near the rater's own comparison noise) fitted
    that noise (3 seeds, 100 trials: exploring utility 6.71 with 0.7, 7.08 with 1.56);
    σ_f and the lengthscales are re-fitted on the evidence at every
    refit from the previous fit (warm start) and `restarts` random starts. Scores' unknown
    mean is a per-rater latent offset with prior std `rater_offset_std` (the zero-mean
    prior otherwise pulls every latent reward towards 0 instead of the scores' mean).

    `reward_hyperparameters` "fixed" holds σ_f and ℓ at `reward_signal_std` and
    `reward_lengthscale` (or per input, `reward_lengthscales` (d + 1,)): no evidence fit
    ("evidence", the default, fits them starting from these values). `lengthscale_prior`
    (median, log-std) puts a log-normal prior on every lengthscale of the evidence fit
    (`reward.fit_hyperparameters`).

    `rater_noise` "per_rater" (ours) fits each rater's noise scale κ_r on the evidence
    (`reward.fit_hyperparameters(learn_rater_noise=True)`), with σ_f and ℓ or, when they are
    "fixed", alone: relative to the others' (geometric mean 1), under a N(0, 1) prior on
    log κ_r; "per_rater_and_kind" fits two per rater, its comparisons' and its scores'
    (`Hyperparameters.rater_noise_by_kind`), each kind relative to the others'.

    Covariance floor (ours): every marginal std of Σ stays at least
    `min_std_fraction` · initial_std, so exploration never collapses.
    """

    n_initial_trials: int = 40
    batch_size: int = 10
    kl_bound: float = 0.5
    n_artificial: int = 500
    ridge: float = 1e-6
    min_std_fraction: float = 0.1
    score_model: ScoreModel = "gaussian"
    query_strategy: queries.QueryStrategy = "consecutive"
    comparisons_per_trial: int = 1
    score_every: int = 1
    restarts: int = 1
    reward_hyperparameters: RewardHyperparameters = "evidence"
    lengthscale_prior: tuple[float, float] | None = None
    reward_signal_std: float = 2.0
    reward_lengthscale: float = 0.5
    reward_lengthscales: tuple[float, ...] | None = None  # per input [ω, s]; overrides
    preference_noise_std: float = 1.56  # the paper's evidence-fitted σ_p (docs/sources.md)
    score_noise_std: float = 1.0
    tie_margin: float = 0.3
    rater_offset_std: float | None = 5.0
    jitter: float = 1e-4
    dynamic_fraction: float = 0.5
    static_context_m_per_s: tuple[float, float] = AUTHORS.static_m_per_s
    dynamic_context_m_per_s: tuple[float, float] = AUTHORS.dynamic_m_per_s
    drop_failed_trials: bool = False  # the authors dropped failed trials; ours keeps them
    rater_noise: RaterNoise = "shared"

    def validate(self) -> ProtocolConfig:
        """Raise ValueError naming the first bad field; return self when all are fine."""
        positive_ints = (
            "n_initial_trials",
            "batch_size",
            "n_artificial",
            "comparisons_per_trial",
            "score_every",
        )
        for name in positive_ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.n_initial_trials < 2:
            raise ValueError(f"n_initial_trials must be at least 2, got {self.n_initial_trials}")
        if self.n_artificial < 2:
            raise ValueError(f"n_artificial must be at least 2, got {self.n_artificial}")
        if (
            isinstance(self.restarts, bool)
            or not isinstance(self.restarts, int)
            or self.restarts < 0
        ):
            raise ValueError(f"restarts must be a non-negative integer, got {self.restarts!r}")
        positive = (
            "kl_bound",
            "min_std_fraction",
            "reward_signal_std",
            "reward_lengthscale",
            "preference_noise_std",
            "score_noise_std",
            "tie_margin",
            "jitter",
        )
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be >= 0, got {self.ridge!r}")
        if self.rater_offset_std is not None and not (
            math.isfinite(self.rater_offset_std) and self.rater_offset_std > 0
        ):
            raise ValueError(
                f"rater_offset_std must be positive or None, got {self.rater_offset_std!r}"
            )
        if self.reward_hyperparameters not in REWARD_HYPERPARAMETERS:
            raise ValueError(
                f"reward_hyperparameters must be one of {REWARD_HYPERPARAMETERS}, "
                f"got {self.reward_hyperparameters!r}"
            )
        if self.reward_lengthscales is not None and not _positive_finite_sequence(
            self.reward_lengthscales
        ):
            raise ValueError(
                f"reward_lengthscales must be a non-empty sequence of positive "
                f"finite numbers, got {self.reward_lengthscales!r}"
            )
        if self.rater_noise not in RATER_NOISE:
            raise ValueError(f"rater_noise must be one of {RATER_NOISE}, got {self.rater_noise!r}")
        if self.lengthscale_prior is not None and self.reward_hyperparameters != "evidence":
            raise ValueError(
                'lengthscale_prior needs reward_hyperparameters "evidence" (held '
                "hyperparameters are not fitted)"
            )
        if self.lengthscale_prior is not None and not (
            _positive_finite_sequence(self.lengthscale_prior) and len(self.lengthscale_prior) == 2
        ):
            raise ValueError(
                f"lengthscale_prior must be (median, log-std), both positive "
                f"and finite, got {self.lengthscale_prior!r}"
            )
        if self.score_model not in SCORE_MODELS:
            raise ValueError(f"score_model must be one of {SCORE_MODELS}, got {self.score_model!r}")
        if self.query_strategy not in queries.STRATEGIES:
            raise ValueError(
                f"query_strategy must be one of {queries.STRATEGIES}, got {self.query_strategy!r}"
            )
        if not 0.0 <= self.dynamic_fraction <= 1.0:
            raise ValueError(f"dynamic_fraction must lie in [0, 1], got {self.dynamic_fraction!r}")
        for name in ("static_context_m_per_s", "dynamic_context_m_per_s"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name} must be a range 0 < low <= high, got {(lo, hi)!r}")
        return self

    def with_contexts(self, preset: ContextPreset) -> ProtocolConfig:
        """This protocol drawing its contexts from `preset`'s static and dynamic bands."""
        return dataclasses.replace(
            self,
            static_context_m_per_s=preset.static_m_per_s,
            dynamic_context_m_per_s=preset.dynamic_m_per_s,
        )

    def initial_hyperparameters(self, n_inputs: int) -> Hyperparameters:
        """The GP's starting hyperparameters over n_inputs = d + 1 normalised inputs."""
        return Hyperparameters(
            signal_std=self.reward_signal_std,
            lengthscales=(
                np.full(n_inputs, self.reward_lengthscale)
                if self.reward_lengthscales is None
                else self._lengthscales_for(n_inputs)
            ),
            preference_noise_std=self.preference_noise_std,
            score_noise_std=self.score_noise_std,
            tie_margin=self.tie_margin,
            jitter=self.jitter,
            score_model=self.score_model,
            rater_offset_std=self.rater_offset_std,
            rater_noise_by_kind=self.rater_noise == "per_rater_and_kind",
        )

    def _lengthscales_for(self, n_inputs: int) -> FloatArray:
        """`reward_lengthscales` as an array (n_inputs,), or ValueError for another count."""
        values = np.asarray(self.reward_lengthscales, dtype=np.float64).reshape(-1)
        if len(values) != n_inputs:
            raise ValueError(
                f"reward_lengthscales has {len(values)} values for {n_inputs} GP inputs"
            )
        return values

    def min_std(self, space: ParameterSpace) -> FloatArray:
        """The covariance floor (d,): min_std_fraction · initial_std."""
        return np.asarray(self.min_std_fraction * space.initial_std)

    def draw_contexts(self, n: int, rng: np.random.Generator) -> FloatArray:
        """n true approach speeds (n,) m/s from the context mixture (see the class doc)."""
        dynamic = rng.uniform(size=n) < self.dynamic_fraction
        u = rng.uniform(size=n)
        lo_s, hi_s = self.static_context_m_per_s
        lo_d, hi_d = self.dynamic_context_m_per_s
        return np.where(dynamic, lo_d + (hi_d - lo_d) * u, lo_s + (hi_s - lo_s) * u)


def _positive_finite_sequence(values: Any) -> bool:
    """A non-empty list or tuple of real numbers (not booleans), each positive and finite."""
    if not isinstance(values, list | tuple) or not values:
        return False
    return all(
        isinstance(v, int | float | np.integer | np.floating)
        and not isinstance(v, bool)
        and math.isfinite(float(v))
        and float(v) > 0
        for v in values
    )
