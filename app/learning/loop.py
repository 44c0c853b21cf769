"""The paper's study protocol on the handover, one step at a time (issue 3, "headless loop").

Kupcsik, Hsu, Lee (ISRR 2015) learn the handover controller's ω (7,) as a function of the
taker's approach speed s (m/s): 40 initial trials from the hand-tuned policy, then after every
batch of 10 trials the latent reward is re-estimated from all feedback (GP, `reward`) and
the policy is improved by contextual REPS on 500 artificial (s, ω) scored by the GP
posterior mean (`creps`). This module holds the steps as pure functions, the same ones the
rating server calls with trials and feedback read from its database, and `HandoverStudy`,
the whole protocol with a synthetic rater (`raters`) for headless experiments:

- *trial jobs* (`plan_batch`): a job is (true context s, sim seed, z (d,) standard normals),
  drawn when the batch is planned; the robot acts on its ESTIMATED context ŝ through
  `policy_callable`: ω = clip(a + K ŝ + L z, box), L Lᵀ = Σ (Kupcsik et al. 2013, eq. 5:
  a sample of π(ω | ŝ) = N(a + K ŝ, Σ) with its noise fixed in advance). So a job replays
  bit for bit from stored data.
- *feedback* (`Score`, `Preference`, `to_feedback`): scores 1-10 with rater ids (per-rater
  offsets in the GP, `reward`), preferences "a" / "b" / "equal"; "can't tell" carries none.
- *queries* (`choose_queries`): which earlier trials a new trial is compared with
  (`queries`: the paper's previous trial, random earlier ones, or the most informative one)
  and whether a score is asked for.
- *refit* (`refit`): evidence fit of the GP hyperparameters (warm start + restarts), Laplace
  MAP, per-trial latent reward mean and std, then C-REPS (ε = 0.5, 500 artificial samples,
  Kupcsik et al. 2015, Sec. 3.2) with a covariance floor; a failed update keeps the policy.
- *evaluation* (`HandoverStudy.evaluate`): the TRUE expected utility (the rater's ground
  truth of simulated outcomes) of the policy MEAN on fixed (context, seed) pairs, static and
  dynamic separately, beside the model's estimate of the same trials' latent reward.

Order inside one update follows `toy_study` (the authors' curve is read this way): refit on
all trials so far, update the policy, evaluate the new policy, run its batch with feedback.
The evaluation recorded at 40 + 10 k trials is of the policy that draws trials
40 + 10 (k − 1) + 1 .. 40 + 10 k, learned from the 40 + 10 (k − 1) trials before them; the
one at 40 is the initial policy.

Randomness: every stream is a `numpy.random.Generator` spawned from a SeedSequence keyed by
the study seed, one per purpose. Nothing here imports the simulator: `simulate` comes in as
a function argument. Pure numpy/scipy.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy.stats import spearmanr

from app.learning import creps, kernels, queries, raters
from app.learning.contexts import AUTHORS, ContextPreset
from app.learning.reward import (
    Feedback,
    HyperparameterFit,
    Hyperparameters,
    LaplaceFit,
    fit_hyperparameters,
    fit_map,
)

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
Outcome = Mapping[str, Any]

SCORE_MODELS = ("gaussian", "ordinal")
PREFERENCE_ANSWERS = ("a", "b", "equal", "cant_tell")
_STREAMS = ("plan", "feedback", "queries", "refit", "oracle")
SampleScorer = Callable[[FloatArray, FloatArray], FloatArray]


# --------------------------------------------------------------------------- the spaces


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
                raise ValueError(f"{name} must be {d} finite values (one per name), got "
                                 f"shape {arr.shape}")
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
    """Every number of the protocol; the paper's where it gives one (FIELD-NOTES §1-2).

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

    `learn_hyperparameters` False holds σ_f and ℓ at `initial_signal_std` and
    `initial_lengthscale` (or per input, `initial_lengthscales` (d + 1,)): no evidence
    fit. `lengthscale_prior` (median, log-std) puts a log-normal prior on every lengthscale
    of the evidence fit (`reward.fit_hyperparameters`).

    Covariance floor (ours): every marginal std of Σ stays at least
    `min_std_fraction` · initial_std, so exploration never collapses.
    """

    n_initial: int = 40
    batch_size: int = 10
    epsilon: float = 0.5
    n_artificial: int = 500
    ridge: float = 1e-6
    min_std_fraction: float = 0.1
    score_model: str = "gaussian"
    query_strategy: str = "consecutive"
    comparisons_per_trial: int = 1
    score_every: int = 1
    restarts: int = 1
    learn_hyperparameters: bool = True
    lengthscale_prior: tuple[float, float] | None = None
    initial_signal_std: float = 2.0
    initial_lengthscale: float = 0.5
    initial_lengthscales: tuple[float, ...] | None = None  # per input [ω, s]; overrides
    preference_noise_std: float = 1.56  # the paper's evidence-fitted σ_p (FIELD-NOTES §2)
    score_noise_std: float = 1.0
    tie_margin: float = 0.3
    rater_offset_std: float | None = 5.0
    jitter: float = 1e-4
    dynamic_fraction: float = 0.5
    static_context_m_per_s: tuple[float, float] = AUTHORS.static_m_per_s
    dynamic_context_m_per_s: tuple[float, float] = AUTHORS.dynamic_m_per_s
    drop_failed_trials: bool = False  # the authors dropped failed trials; ours keeps them

    def validate(self) -> ProtocolConfig:
        """Raise ValueError naming the first bad field; return self when all are fine."""
        positive_ints = ("n_initial", "batch_size", "n_artificial", "comparisons_per_trial",
                         "score_every")
        for name in positive_ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.n_initial < 2:
            raise ValueError(f"n_initial must be at least 2, got {self.n_initial}")
        if self.n_artificial < 2:
            raise ValueError(f"n_artificial must be at least 2, got {self.n_artificial}")
        if isinstance(self.restarts, bool) or not isinstance(self.restarts, int) or \
                self.restarts < 0:
            raise ValueError(f"restarts must be a non-negative integer, got {self.restarts!r}")
        positive = ("epsilon", "min_std_fraction", "initial_signal_std", "initial_lengthscale",
                    "preference_noise_std", "score_noise_std", "tie_margin", "jitter")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if not (math.isfinite(self.ridge) and self.ridge >= 0):
            raise ValueError(f"ridge must be >= 0, got {self.ridge!r}")
        if self.rater_offset_std is not None and not (
                math.isfinite(self.rater_offset_std) and self.rater_offset_std > 0):
            raise ValueError(f"rater_offset_std must be positive or None, got "
                             f"{self.rater_offset_std!r}")
        if not isinstance(self.learn_hyperparameters, bool):
            raise ValueError(f"learn_hyperparameters must be True or False, got "
                             f"{self.learn_hyperparameters!r}")
        if self.initial_lengthscales is not None and not _positive_finite_sequence(
                self.initial_lengthscales):
            raise ValueError(f"initial_lengthscales must be a non-empty sequence of positive "
                             f"finite numbers, got {self.initial_lengthscales!r}")
        if self.lengthscale_prior is not None and not self.learn_hyperparameters:
            raise ValueError("lengthscale_prior needs learn_hyperparameters (held "
                             "hyperparameters are not fitted)")
        if self.lengthscale_prior is not None and not (
                _positive_finite_sequence(self.lengthscale_prior)
                and len(self.lengthscale_prior) == 2):
            raise ValueError(f"lengthscale_prior must be (median, log-std), both positive "
                             f"and finite, got {self.lengthscale_prior!r}")
        if self.score_model not in SCORE_MODELS:
            raise ValueError(f"score_model must be one of {SCORE_MODELS}, got "
                             f"{self.score_model!r}")
        if self.query_strategy not in queries.STRATEGIES:
            raise ValueError(f"query_strategy must be one of {queries.STRATEGIES}, got "
                             f"{self.query_strategy!r}")
        if not 0.0 <= self.dynamic_fraction <= 1.0:
            raise ValueError(f"dynamic_fraction must lie in [0, 1], got "
                             f"{self.dynamic_fraction!r}")
        for name in ("static_context_m_per_s", "dynamic_context_m_per_s"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name} must be a range 0 < low <= high, got {(lo, hi)!r}")
        return self

    def with_contexts(self, preset: ContextPreset) -> ProtocolConfig:
        """This protocol drawing its contexts from `preset`'s static and dynamic bands."""
        return dataclasses.replace(self, static_context_m_per_s=preset.static_m_per_s,
                                   dynamic_context_m_per_s=preset.dynamic_m_per_s)

    def initial_hyperparameters(self, n_inputs: int) -> Hyperparameters:
        """The GP's starting hyperparameters over n_inputs = d + 1 normalised inputs."""
        return Hyperparameters(
            signal_std=self.initial_signal_std,
            lengthscales=(np.full(n_inputs, self.initial_lengthscale)
                          if self.initial_lengthscales is None
                          else self._lengthscales_for(n_inputs)),
            preference_noise_std=self.preference_noise_std,
            score_noise_std=self.score_noise_std, tie_margin=self.tie_margin,
            jitter=self.jitter, score_model=self.score_model,
            rater_offset_std=self.rater_offset_std)

    def _lengthscales_for(self, n_inputs: int) -> FloatArray:
        """`initial_lengthscales` as an array (n_inputs,), or ValueError for another count."""
        values = np.asarray(self.initial_lengthscales, dtype=np.float64).reshape(-1)
        if len(values) != n_inputs:
            raise ValueError(f"initial_lengthscales has {len(values)} values for {n_inputs} "
                             "GP inputs")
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
    return all(isinstance(v, int | float | np.integer | np.floating)
               and not isinstance(v, bool) and math.isfinite(float(v)) and float(v) > 0
               for v in values)


# --------------------------------------------------------------------------- trial jobs


@dataclass(frozen=True, eq=False)
class TrialJob:
    """One trial to run: true context s (m/s), simulator seed, policy noise z (d,) ~ N(0, I)."""

    context_m_per_s: float
    seed: int
    z: FloatArray


@dataclass(frozen=True, eq=False)
class PolicyCallable:
    """ŝ ↦ ω = clip(a + K ŝ + L z, [low, high]) (d,), L = chol(Σ): one fixed sample of π.

    A plain picklable object (arrays only), so it can go to a worker process.
    """

    a: FloatArray
    K: FloatArray
    L: FloatArray
    z: FloatArray
    low: FloatArray
    high: FloatArray

    def __call__(self, estimated_context_m_per_s: float) -> FloatArray:
        s = float(estimated_context_m_per_s)
        omega = self.a + self.K[:, 0] * s + self.L @ self.z
        return np.asarray(np.clip(omega, self.low, self.high))


def policy_callable(policy: creps.LinearGaussianPolicy, space: ParameterSpace,
                    z: npt.ArrayLike | None = None) -> PolicyCallable:
    """The policy sample with noise z (d,) as a callable of the estimated context (m/s);
    z None (or zeros) gives the policy mean, clipped."""
    d = space.n_params
    if policy.n_params != d or policy.n_context != 1:
        raise ValueError(f"policy must map a scalar context to {d} parameters")
    z_arr = np.zeros(d) if z is None else np.asarray(z, dtype=np.float64).reshape(-1)
    if z_arr.shape != (d,) or not np.all(np.isfinite(z_arr)):
        raise ValueError(f"z must be {d} finite values")
    return PolicyCallable(a=policy.a.copy(), K=policy.K.copy(),
                          L=np.asarray(np.linalg.cholesky(policy.Sigma), dtype=np.float64),
                          z=z_arr,
                          low=np.array(space.low), high=np.array(space.high))


def plan_batch(policy: creps.LinearGaussianPolicy, n: int, rng: np.random.Generator,
               config: ProtocolConfig) -> list[TrialJob]:
    """n jobs: contexts from the config's mixture, seeds in [0, 2³¹), z ~ N(0, I_d) each.

    The policy enters only through its dimension d: the jobs with the policy version they
    were planned under replay the trials exactly (`policy_callable`).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    contexts = config.draw_contexts(n, rng)
    seeds = rng.integers(0, 2**31, size=n)
    z = rng.standard_normal((n, policy.n_params))
    return [TrialJob(float(c), int(s), z[i].copy()) for i, (c, s) in
            enumerate(zip(contexts, seeds, strict=True))]


# --------------------------------------------------------------------------- feedback


@dataclass(frozen=True)
class Score:
    """A 1-10 score of trial `trial` by rater `rater` (any hashable id)."""

    trial: int
    value: float
    rater: Any = 0


@dataclass(frozen=True)
class Preference:
    """A comparison of trials a and b: answer "a", "b", "equal" or "cant_tell"."""

    a: int
    b: int
    answer: str
    rater: Any = 0

    def __post_init__(self) -> None:
        if self.answer not in PREFERENCE_ANSWERS:
            raise ValueError(f"answer must be one of {PREFERENCE_ANSWERS}, got "
                             f"{self.answer!r}")


def to_feedback(n_trials: int, scores: Sequence[Score], preferences: Sequence[Preference],
                keep: npt.ArrayLike | None = None) -> tuple[Feedback, list[Any]]:
    """The GP's `Feedback` over n_trials points and the rater ids in offset order.

    "a" makes a ≻ b, "b" makes b ≻ a, "equal" a tie term, "cant_tell" nothing. keep (n,)
    bool drops trials (and every answer about them) and renumbers the rest in order.
    """
    kept = np.ones(n_trials, dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    if kept.shape != (n_trials,):
        raise ValueError(f"keep must have shape ({n_trials},)")
    new_index = np.cumsum(kept) - 1
    def ok(i: int) -> bool:
        if not 0 <= i < n_trials:
            raise ValueError(f"feedback refers to trial {i}, but there are only {n_trials}")
        return bool(kept[i])
    preferred, other, tie_a, tie_b = [], [], [], []
    for p in preferences:
        kept_pair = ok(p.a) & ok(p.b)  # raises for an unknown trial
        if p.a == p.b:
            raise ValueError(f"a preference compares trial {p.a} with itself")
        if not kept_pair or p.answer == "cant_tell":
            continue
        a, b = int(new_index[p.a]), int(new_index[p.b])
        if p.answer == "a":
            preferred.append(a)
            other.append(b)
        elif p.answer == "b":
            preferred.append(b)
            other.append(a)
        else:
            tie_a.append(a)
            tie_b.append(b)
    rated = [s for s in scores if ok(s.trial)]
    rater_ids = list(dict.fromkeys(s.rater for s in rated))
    number = {r: i for i, r in enumerate(rater_ids)}
    fb = Feedback(
        n_points=int(kept.sum()),
        preferred=np.asarray(preferred, dtype=np.int64),
        other=np.asarray(other, dtype=np.int64),
        tie_a=np.asarray(tie_a, dtype=np.int64), tie_b=np.asarray(tie_b, dtype=np.int64),
        score_index=np.asarray([new_index[s.trial] for s in rated], dtype=np.int64),
        score_value=np.asarray([s.value for s in rated], dtype=np.float64),
        score_rater=np.asarray([number[s.rater] for s in rated], dtype=np.int64))
    return fb, rater_ids


# --------------------------------------------------------------------------- queries


@dataclass(frozen=True)
class QueryChoice:
    """What to ask about the new trial: the earlier trials to compare it with, and whether
    to ask for a score."""

    partners: list[int]
    ask_score: bool


def choose_queries(new: int, config: ProtocolConfig, rng: np.random.Generator, *,
                   fit: LaplaceFit | None = None,
                   contexts_m_per_s: npt.ArrayLike | None = None) -> QueryChoice:
    """Queries for trial `new` (its index among all trials).

    "consecutive": the previous trial (the paper); "random": `comparisons_per_trial`
    distinct earlier trials uniformly; "nearest": the `comparisons_per_trial` earlier trials
    whose context (`contexts_m_per_s` (≥ new + 1,), the contexts learned with) is closest to
    the new one's (`queries.nearest_context_pairs`); "information" / "eubo": the earlier
    trial j with the largest expected information (BALD, `queries.most_informative_pair`)
    / the largest EUBO (`queries.best_eubo_pair`) under `fit`, a Laplace fit
    over at least the first new + 1 trials (the new one known through the prior only).
    A score is asked for when new mod score_every = 0.
    """
    ask = new % config.score_every == 0
    if new < 1:
        return QueryChoice([], ask)
    if config.query_strategy == "consecutive":
        return QueryChoice([queries.consecutive_pair(new)[1]], ask)
    if config.query_strategy == "random":
        pairs = queries.random_earlier_pairs(new, config.comparisons_per_trial, rng)
        return QueryChoice([j for _, j in pairs], ask)
    if config.query_strategy == "nearest":
        if contexts_m_per_s is None:
            raise ValueError("the nearest strategy needs the trials' contexts")
        pairs = queries.nearest_context_pairs(new, contexts_m_per_s,
                                              config.comparisons_per_trial)
        return QueryChoice([j for _, j in pairs], ask)
    if fit is None:
        raise ValueError(f"the {config.query_strategy} strategy needs a fit that includes "
                         "the new trial")
    (_, j), _ = queries.choose_pair(fit, [(new, j) for j in range(new)],
                                    config.query_strategy)
    return QueryChoice([j], ask)


# --------------------------------------------------------------------------- refit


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
    unless `score_samples` scored them); seconds: wall time.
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


def fit_reward(omega: npt.ArrayLike, contexts_m_per_s: npt.ArrayLike,
               scores: Sequence[Score], preferences: Sequence[Preference],
               hyp: Hyperparameters, space: ParameterSpace, *,
               keep: npt.ArrayLike | None = None) -> tuple[LaplaceFit, Feedback]:
    """The Laplace fit at fixed hyperparameters over the kept trials (no evidence fit)."""
    x, fb = reward_data(omega, contexts_m_per_s, scores, preferences, space, keep=keep)
    return fit_map(x, fb, hyp), fb


def reward_data(omega: npt.ArrayLike, contexts_m_per_s: npt.ArrayLike,
                scores: Sequence[Score], preferences: Sequence[Preference],
                space: ParameterSpace, *, keep: npt.ArrayLike | None = None
                ) -> tuple[FloatArray, Feedback]:
    """The GP's inputs x (n_kept, d + 1) of the kept trials (keep (n,) bool; None: all) and
    their feedback, renumbered over the kept trials (`to_feedback`)."""
    om = np.asarray(omega, dtype=np.float64).reshape(-1, space.n_params)
    fb, _ = to_feedback(len(om), scores, preferences, keep)
    kept = np.ones(len(om), dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    return space.gp_inputs(om[kept], np.asarray(contexts_m_per_s, dtype=np.float64)[kept]), fb


def fit_reward_model(x: FloatArray, feedback: Feedback, previous_hyp: Hyperparameters | None,
                     config: ProtocolConfig, rng: np.random.Generator) -> HyperparameterFit:
    """The protocol's reward GP on inputs x (n, d + 1) (`ParameterSpace.gp_inputs`).

    σ_f, ℓ maximise the Laplace evidence from previous_hyp (None: the config's initial
    values) and `config.restarts` random starts, plus the log prior of ℓ when
    `config.lengthscale_prior` is set; with `config.learn_hyperparameters` False they are
    held at the config's initial values and only the MAP is found.
    """
    if config.learn_hyperparameters:
        start = previous_hyp or config.initial_hyperparameters(x.shape[1])
        return fit_hyperparameters(x, feedback, start, rng=rng, restarts=config.restarts,
                                   lengthscale_prior=config.lengthscale_prior)
    fixed = config.initial_hyperparameters(x.shape[1])
    held = fit_map(x, feedback, fixed)
    return HyperparameterFit(hyp=fixed, fit=held, restarts=0, log_evidence=held.log_evidence)


def refit(omega: npt.ArrayLike, contexts_m_per_s: npt.ArrayLike, success: npt.ArrayLike,
          scores: Sequence[Score], preferences: Sequence[Preference],
          previous_hyp: Hyperparameters | None, policy: creps.LinearGaussianPolicy,
          space: ParameterSpace, config: ProtocolConfig, rng: np.random.Generator, *,
          score_samples: SampleScorer | None = None) -> RefitResult:
    """Reward refit and policy update from all trials so far (protocol: refit).

    omega (n, d): the ω each trial used; contexts_m_per_s (n,): the context the trial is
    learned with (the robot's estimate); success (n,) bool: used only when
    config.drop_failed_trials. previous_hyp: the warm start (None: the config's initial
    hyperparameters).

    1. σ_f, ℓ maximise the Laplace evidence −S(f̂) − ½ log|I + K W| (`fit_hyperparameters`;
       plus the log prior of ℓ with `config.lengthscale_prior`), or are held at the
       config's initial values when `config.learn_hyperparameters` is False.
    2. Latent rewards: f̂ and sqrt(diag((K⁻¹ + W)⁻¹)) at the trials.
    3. C-REPS: N = n_artificial contexts from the config's mixture, ω ~ π(ω | s) clipped to
       the box, R = the posterior mean of f at [ω, s] (the paper); maximise E_d[R] subject
       to KL(d ‖ uniform) ≤ ε (Kupcsik et al. 2013, eqs. 6-8) with the covariance floor
       `config.min_std(space)`. A failed update keeps `policy`.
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
        raise ValueError(f"omega ({n}, d), contexts ({s.shape}) and success ({ok.shape}) "
                         "must describe the same trials")
    if not (np.all(np.isfinite(om)) and np.all(np.isfinite(s))):
        raise ValueError("omega and contexts must be finite")
    keep = ok if config.drop_failed_trials else np.ones(n, dtype=bool)
    if keep.sum() < 2:
        raise ValueError("need at least 2 trials to refit")
    x, fb = reward_data(om, s, scores, preferences, space, keep=keep)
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

    art_s = config.draw_contexts(config.n_artificial, rng)
    art_omega = policy.sample(art_s, rng, space.low, space.high)
    model_r, _ = fit.predict(space.gp_inputs(art_omega, art_s))
    if score_samples is None:
        art_r = model_r
    else:
        art_r = np.asarray(score_samples(art_s, art_omega), dtype=np.float64).reshape(-1)
        if art_r.shape != (len(art_s),) or not np.all(np.isfinite(art_r)):
            raise ValueError(f"score_samples must return {len(art_s)} finite rewards, got "
                             f"shape {art_r.shape}")
    update = creps.update(policy, art_s, art_omega, art_r, epsilon=config.epsilon,
                          ridge=config.ridge, min_std=config.min_std(space))
    return RefitResult(
        hyp=fitted.hyp, fit=fit, latent_mean=latent_mean, latent_std=latent_std,
        score_offset=offset, log_evidence=fitted.log_evidence, policy=update.policy,
        kl=update.kl, ess=update.ess, success=update.success, reason=update.reason,
        artificial_contexts=art_s, artificial_omega=art_omega, artificial_rewards=art_r,
        model_rewards=model_r, seconds=time.perf_counter() - start)


# --------------------------------------------------------------------------- the study


@dataclass(frozen=True, eq=False)
class SimulatedTrial:
    """What a simulator returns for one job: ω it used (d,) or None (the policy was never
    asked, e.g. the hand was lost first), the robot's estimated context (m/s) or None, and
    the outcome metrics (sim's `Metrics.as_dict()`)."""

    omega: FloatArray | None
    estimated_context_m_per_s: float | None
    metrics: dict[str, Any]


class Simulate(Protocol):
    """simulate(true context m/s, policy ŝ ↦ ω (d,), seed) -> SimulatedTrial."""

    def __call__(self, context_m_per_s: float, policy: Callable[[float], FloatArray],
                 seed: int) -> SimulatedTrial: ...


MapFn = Callable[..., Iterable[SimulatedTrial]]


@dataclass(frozen=True)
class EvaluationConfig:
    """Fixed evaluation set: each context × each seed (the same for every study seed, so
    curves of different seeds are paired), static and dynamic contexts (the `authors`
    preset's by default, `for_preset` for another), and the two contexts of the policy-mean
    report.

    The policy MEAN is evaluated on every (context, seed). With `explore` the policy WITH
    its exploration noise is evaluated too, on the same (context, seed) pairs with one fixed
    z (d,) each (`exploration_z`, the same z at every evaluation: common random numbers):
    that is the expected utility of newly drawn trials, the quantity of the authors' curve
    (FIELD-NOTES §2: "the mean latent reward of newly drawn trials").
    """

    static_contexts_m_per_s: tuple[float, ...] = AUTHORS.eval_static_m_per_s
    dynamic_contexts_m_per_s: tuple[float, ...] = AUTHORS.eval_dynamic_m_per_s
    seeds: tuple[int, ...] = (910_001, 910_002, 910_003)
    report_static_m_per_s: float = AUTHORS.report_static_m_per_s
    report_dynamic_m_per_s: float = AUTHORS.report_dynamic_m_per_s
    explore: bool = True

    @classmethod
    def for_preset(cls, preset: ContextPreset, **fields: Any) -> EvaluationConfig:
        """The evaluation at `preset`'s contexts (other fields as given)."""
        return cls(static_contexts_m_per_s=preset.eval_static_m_per_s,
                   dynamic_contexts_m_per_s=preset.eval_dynamic_m_per_s,
                   report_static_m_per_s=preset.report_static_m_per_s,
                   report_dynamic_m_per_s=preset.report_dynamic_m_per_s, **fields)

    def exploration_z(self, n_params: int) -> FloatArray:
        """(n_jobs, d) fixed standard normals, one row per evaluation job."""
        rng = np.random.default_rng(np.random.SeedSequence([0xE7A1, *self.seeds]))
        return rng.standard_normal((len(self.jobs()), n_params))

    def jobs(self) -> list[tuple[float, int, bool]]:
        """(context, seed, dynamic) of every evaluation trial, static ones first."""
        out = [(c, s, False) for c in self.static_contexts_m_per_s for s in self.seeds]
        return out + [(c, s, True) for c in self.dynamic_contexts_m_per_s for s in self.seeds]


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
    ranks what C-REPS weighs; NaN otherwise).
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


def study_seed_sequence(seed: int) -> np.random.SeedSequence:
    """The root SeedSequence of a study seed (same seed, same numbers in any process)."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.SeedSequence([0x4A0D, seed])


class HandoverStudy:
    """The paper's protocol end to end with a synthetic rater, one step at a time.

    Call `initial_trials()` once, then `update()` per batch; `records` holds one
    `BatchRecord` each. `simulate` runs one job (see `Simulate`); `map_fn(simulate,
    contexts, policies, seeds)` maps it over a batch (default: the builtin map; pass a
    process pool's map to run a batch in parallel; simulate must then be picklable).
    Trials: omega (n, d), contexts (n,) used for learning (the estimate, or the true
    context when there is none), outcomes (n,) metrics dicts, jobs (n,).

    With `oracle`, every update scores its artificial samples by the rater's TRUE utility
    of one simulated handover each (`oracle_rewards`) instead of the GP: the ceiling of
    the protocol for any reward model, as the toy task's oracle. It costs n_artificial
    simulations per update.
    """

    def __init__(self, space: ParameterSpace, simulate: Simulate, *, seed: int,
                 rater: raters.SyntheticRater | None = None,
                 config: ProtocolConfig | None = None,
                 evaluation: EvaluationConfig | None = None,
                 map_fn: MapFn | None = None, oracle: bool = False) -> None:
        self.space = space
        self.simulate = simulate
        self.seed = seed
        self.rater = rater or raters.SyntheticRater()
        self.config = (config or ProtocolConfig()).validate()
        self.evaluation = evaluation or EvaluationConfig()
        self.map_fn: MapFn = map_fn or map
        self.oracle = oracle
        streams = study_seed_sequence(seed).spawn(len(_STREAMS))
        self._rng = {k: np.random.default_rng(ss) for k, ss in zip(_STREAMS, streams,
                                                                   strict=True)}
        self.policy = space.initial_policy()
        self.hyp: Hyperparameters | None = None
        self.last_refit: RefitResult | None = None
        self.jobs: list[TrialJob] = []
        self._omega: list[FloatArray] = []
        self._contexts: list[float] = []
        self.outcomes: list[dict[str, Any]] = []
        self.scores: list[Score] = []
        self.preferences: list[Preference] = []
        self.records: list[BatchRecord] = []

    # ---------------------------------------------------------------- state

    @property
    def n_trials(self) -> int:
        return len(self.outcomes)

    @property
    def omega(self) -> FloatArray:
        """(n, d) ω used by each trial."""
        return np.asarray(self._omega, dtype=np.float64).reshape(-1, self.space.n_params)

    @property
    def contexts(self) -> FloatArray:
        """(n,) context each trial is learned with, m/s."""
        return np.asarray(self._contexts, dtype=np.float64)

    @property
    def success(self) -> FloatArray:
        """(n,) 1.0 for successful trials, 0.0 otherwise."""
        return np.asarray([float(o["success"]) for o in self.outcomes])

    # ---------------------------------------------------------------- steps

    def _simulate_all(self, contexts: Sequence[float], policies: Sequence[PolicyCallable],
                      seeds: Sequence[int]) -> list[SimulatedTrial]:
        return list(self.map_fn(self.simulate, list(contexts), list(policies), list(seeds)))

    def run_batch(self, n: int) -> tuple[int, int, int, float]:
        """Plan n jobs under the current policy, simulate them, then give the rater's
        feedback trial by trial. Returns (preferences, ties, scores, success rate)."""
        jobs = plan_batch(self.policy, n, self._rng["plan"], self.config)
        policies = [policy_callable(self.policy, self.space, job.z) for job in jobs]
        results = self._simulate_all([j.context_m_per_s for j in jobs], policies,
                                     [j.seed for j in jobs])
        counts = [0, 0, 0]
        for job, fn, res in zip(jobs, policies, results, strict=True):
            estimated = res.estimated_context_m_per_s
            context = job.context_m_per_s if estimated is None else float(estimated)
            omega = fn(context) if res.omega is None else np.asarray(res.omega, np.float64)
            self.jobs.append(job)
            self._omega.append(omega)
            self._contexts.append(context)
            self.outcomes.append(dict(res.metrics))
            for k, c in enumerate(self.give_feedback(self.n_trials - 1)):
                counts[k] += c
        rate = float(np.mean([bool(r.metrics["success"]) for r in results])) if n else math.nan
        return counts[0], counts[1], counts[2], rate

    def give_feedback(self, new: int) -> tuple[int, int, int]:
        """The synthetic rater's answers about trial `new` (protocol: queries).
        Returns (preferences, ties, scores) given."""
        rng = self._rng["feedback"]
        fit = None
        if self.config.query_strategy in queries.PAIR_CRITERIA and new > 0:
            hyp = self.hyp or self.config.initial_hyperparameters(self.space.n_params + 1)
            fit, _ = fit_reward(self.omega[:new + 1], self.contexts[:new + 1], self.scores,
                                self.preferences, hyp, self.space)
        choice = choose_queries(new, self.config, self._rng["queries"], fit=fit,
                                contexts_m_per_s=self.contexts)
        n_pref = n_tie = n_score = 0
        for j in choice.partners:
            answer = self.rater.compare(self.outcomes[new], self.outcomes[j], rng)
            self.preferences.append(Preference(new, j, answer))
            n_tie += answer == "equal"
            n_pref += answer != "equal"
        if choice.ask_score:
            value = self.rater.score(self.outcomes[new], rng)
            if value is not None:
                self.scores.append(Score(new, float(value)))
                n_score += 1
        return n_pref, n_tie, n_score

    def oracle_rewards(self, contexts_m_per_s: FloatArray, omega: FloatArray) -> FloatArray:
        """R (N,): the rater's true utility of one handover per artificial sample, simulated
        at its (true) context s (N,) with ω (N, d) held fixed (whatever the estimate), on
        seeds from the study's oracle stream."""
        seeds = self._rng["oracle"].integers(0, 2**31, size=len(contexts_m_per_s))
        zero = np.zeros(self.space.n_params)
        fns = [PolicyCallable(a=np.asarray(w, dtype=np.float64), K=np.zeros((len(w), 1)),
                              L=np.zeros((len(w), len(w))), z=zero, low=self.space.low,
                              high=self.space.high) for w in omega]
        results = self._simulate_all([float(c) for c in contexts_m_per_s], fns,
                                     [int(s) for s in seeds])
        return np.array([self.rater.utility(r.metrics) for r in results])

    def refit(self) -> RefitResult:
        """`refit` on everything so far; adopts the new hyperparameters and policy."""
        result = refit(self.omega, self.contexts, self.success > 0.5, self.scores,
                       self.preferences, self.hyp, self.policy, self.space, self.config,
                       self._rng["refit"],
                       score_samples=self.oracle_rewards if self.oracle else None)
        self.hyp = result.hyp
        self.policy = result.policy
        self.last_refit = result
        return result

    def policy_mean(self, context_m_per_s: float) -> FloatArray:
        """The current policy mean at a context, clipped to the box (d,)."""
        return policy_callable(self.policy, self.space)(context_m_per_s)

    def evaluate(self) -> dict[str, float]:
        """True utility, latent estimate and success on the fixed evaluation set (see
        `EvaluationConfig`) for the policy mean and, with `explore`, the exploring policy;
        keys as in `BatchRecord` (NaN where not measured)."""
        jobs = self.evaluation.jobs()
        fns = [policy_callable(self.policy, self.space)] * len(jobs)
        explore = self.evaluation.explore
        if explore:
            fns = fns + [policy_callable(self.policy, self.space, z)
                         for z in self.evaluation.exploration_z(self.space.n_params)]
            jobs = jobs + jobs
        results = self._simulate_all([c for c, _, _ in jobs], fns, [s for _, s, _ in jobs])
        utility = np.array([self.rater.utility(r.metrics) for r in results])
        dynamic = np.array([d for _, _, d in jobs])
        ok = np.array([float(bool(r.metrics["success"])) for r in results])
        latent = np.full(len(jobs), np.nan)
        if self.last_refit is not None:
            contexts = [c if r.estimated_context_m_per_s is None else
                        float(r.estimated_context_m_per_s) for (c, _, _), r in
                        zip(jobs, results, strict=True)]
            omega = np.array([fn(c) if r.omega is None else r.omega for fn, c, r in
                              zip(fns, contexts, results, strict=True)])
            mean, _ = self.last_refit.fit.predict(self.space.gp_inputs(omega, contexts))
            latent = mean + self.last_refit.score_offset
        n_mean = len(self.evaluation.jobs())
        part = np.arange(len(jobs)) < n_mean  # True: the mean's trials

        def avg(values: FloatArray, mask: npt.NDArray[np.bool_]) -> float:
            return float(np.mean(values[mask])) if mask.any() else math.nan
        return {
            "true_utility": avg(utility, part),
            "true_utility_static": avg(utility, part & ~dynamic),
            "true_utility_dynamic": avg(utility, part & dynamic),
            "latent_reward": avg(latent, part),
            "latent_reward_static": avg(latent, part & ~dynamic),
            "latent_reward_dynamic": avg(latent, part & dynamic),
            "eval_success_rate": avg(ok, part),
            "true_utility_exploring": avg(utility, ~part),
            "true_utility_exploring_static": avg(utility, ~part & ~dynamic),
            "true_utility_exploring_dynamic": avg(utility, ~part & dynamic),
            "eval_success_rate_exploring": avg(ok, ~part),
        }

    def _record(self, batch: tuple[int, int, int, float], result: RefitResult | None,
                figures: dict[str, float]) -> BatchRecord:
        n_pref, n_tie, n_score, rate = batch
        record = BatchRecord(
            trials=self.n_trials, batch_success_rate=rate, n_preferences=n_pref,
            n_ties=n_tie, n_scores=n_score,
            policy_mean_static=[float(v) for v in
                                self.policy_mean(self.evaluation.report_static_m_per_s)],
            policy_mean_dynamic=[float(v) for v in
                                 self.policy_mean(self.evaluation.report_dynamic_m_per_s)],
            kl=None if result is None else float(result.kl),
            ess=None if result is None else float(result.ess),
            update_success=None if result is None else bool(result.success),
            reason="" if result is None else result.reason,
            refit_seconds=0.0 if result is None else result.seconds,
            model_rank_correlation=(
                float(spearmanr(result.model_rewards, result.artificial_rewards)[0])
                if result is not None and self.oracle else math.nan), **figures)
        self.records.append(record)
        return record

    # ---------------------------------------------------------------- the loop

    def initial_trials(self) -> BatchRecord:
        """The n_initial trials of the initial policy with feedback, and its evaluation."""
        if self.n_trials:
            raise RuntimeError("the initial trials have already been run")
        figures = self.evaluate()
        batch = self.run_batch(self.config.n_initial)
        return self._record(batch, None, figures)

    def update(self) -> BatchRecord:
        """One update: refit + C-REPS, evaluate the new policy, run its batch with feedback
        (protocol order: see the module docstring)."""
        if not self.n_trials:
            raise RuntimeError("run the initial trials first")
        result = self.refit()
        figures = self.evaluate()
        batch = self.run_batch(self.config.batch_size)
        return self._record(batch, result, figures)

    def run(self, n_trials: int) -> Iterator[BatchRecord]:
        """Initial trials, then updates while fewer than n_trials have run; yields records."""
        if n_trials < self.config.n_initial:
            raise ValueError(f"n_trials must be at least n_initial = {self.config.n_initial}")
        yield self.initial_trials()
        while self.n_trials < n_trials:
            yield self.update()


def study_records_as_dicts(records: Sequence[BatchRecord]) -> list[dict[str, Any]]:
    """Records as plain dicts (JSON-able)."""
    return [dict(vars(r)) for r in records]


__all__ = [
    "BatchRecord",
    "EvaluationConfig",
    "HandoverStudy",
    "ParameterSpace",
    "PolicyCallable",
    "Preference",
    "ProtocolConfig",
    "QueryChoice",
    "RefitResult",
    "Score",
    "SimulatedTrial",
    "TrialJob",
    "choose_queries",
    "fit_reward",
    "fit_reward_model",
    "plan_batch",
    "policy_callable",
    "refit",
    "reward_data",
    "study_records_as_dicts",
    "to_feedback",
]
