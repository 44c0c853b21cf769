"""The authors' toy cannon task, driven by the protocol's own steps (docs/learning.md).

Kupcsik, Hsu, Lee (ISRR 2015) learn the cannon's launch-angle policy from simulated
preferences and scores: a GP latent reward over x = [ω, s] is fitted to the feedback, the
policy is improved by contextual REPS on artificial samples scored by the reward model, new
trials are run with the new policy and get feedback in turn. This module is the toy task:
its trials (`toy_cannon`), its simulated rater, its schedule and its evaluation. What to ask
about each trial is the protocol's query choice (`query_choice.choose_queries`, the
setting being its `QueryDesign`), the reward fit is the reward package's evidence search
(`reward.fit_hyperparameters`) and the policy update is the step every study runs
(`policy_update.improve_policy`). A setting is a row of data (`toy_settings.ToySetting`).
As the authors' code runs it (docs/sources.md):

- *policy*: π(ω | s) = N(a + A s, σ²), a = π/4, A = 0, σ = 0.2 (`toy_cannon`); every sample
  clipped to the launch box [1°, 89°].
- *schedule*: 40 initial trials with s ~ U[2, 10], then 30 updates of 5 trials each with
  s ~ N(5, 1.5) (`ToyCannonSchedule`): 190 trials.
- *evaluation*: after the initial trials and after every update, the policy mean on 30 fixed
  contexts with one noisy shot each (`evaluate_authors`) and noise-free on a dense grid
  (`evaluate_dense`), recorded at the trial counts 40, 45, ..., 190.
- *feedback*: a preference compares r_i + N(0, 0.1²) with r_j + N(0, 0.1²) (the trials'
  observed rewards); a score is r + offset + N(0, 0.1²). The initial trials get feedback by
  the same design as they come in.
- *reward model*: GP over x normalised with the box ω ∈ [1°, 89°], s ∈ [0, 12]; σ_a = 0.1
  fixed, jitter 1e-4; σ_f, the lengthscales and σ_p re-optimised on the Laplace evidence at
  every update (3 restarts, warm start from the previous update's fit for σ_f and ℓ; σ_p
  starts every update from the authors' value, `authors_preference_noise_start`).
  Ours ("+ours"): σ_p fixed at the simulated comparison noise 0.1.
- *policy update*: 500 artificial (s, ω), s ~ N(5, 1.5), ω from the current policy
  (clipped), scored by ONE joint sample of the GP posterior at the 500 points (the
  authors'), the posterior mean ("+ours") or the true `expected_reward` ("oracle"), then
  C-REPS with ε = 0.75 and a covariance floor of 0.01 rad; a failed update keeps the policy.

Where the authors' notes are silent, our choices:
- Order inside one update: fit the reward model on all trials so far, update the policy, run
  the 5 new trials with the new policy, give their feedback, evaluate the new policy. So the
  evaluation at 40 + 5k trials is of the policy learned from 40 + 5(k − 1) trials.
- Scores are given on the authors' reward scale r + 4 (their code's reward adds
  `AUTHORS_REWARD_OFFSET`); this matters only because the GP prior mean is 0. Evaluations
  are raw r. `StudyConfig.score_offset` sets it.
- Every random number comes from generators spawned from a `numpy.random.SeedSequence` keyed
  by (the setting's `stream_key`, seed), one stream per purpose; the 30 evaluation contexts
  come from the seed alone, so every setting is evaluated on the same contexts for a given
  seed. The joint posterior sample has a stream of its own, so it changes no other number.

Why our policy-update settings ("+floor2", "+floor2eps1.5") exist, and what they did on 15
seeds, is in docs/results/2026-12-17-toy-cannon.md. The loop (`ToyStudy.initial_trials`,
then `ToyStudy.update` repeatedly) has parts callable one at a time (`run_trials`,
`fit_reward_model`, `improve_policy`, `evaluate`). Pure numpy/scipy.

Why about 480 lines: the task's trials, its simulated rater, its schedule and its
evaluation are read together against the authors' code, step by step; what every study
shares (the query choice, the reward fit, the policy update, the settings' rows) lives in
the modules named above.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from app.learning import creps, kernels, queries
from app.learning import toy_cannon as tc
from app.learning.policy_update import SampleScorer, improve_policy
from app.learning.query_choice import choose_queries
from app.learning.reward import (
    Feedback,
    HyperparameterFit,
    Hyperparameters,
    LaplaceFit,
    authors_preference_noise_start,
    fit_hyperparameters,
    fit_map,
    joint_posterior_sample,
)
from app.learning.toy_settings import ToySetting, toy_setting

FloatArray = npt.NDArray[np.float64]

# GP input box (protocol: reward model): ω ∈ [1°, 89°] (rad), s ∈ [0, 12] (terrain extent).
INPUT_LOW: FloatArray = np.array([tc.ANGLE_MIN_RAD, tc.X_MIN])
INPUT_HIGH: FloatArray = np.array([tc.ANGLE_MAX_RAD, tc.X_MAX])
# Scores are the (offset) raw reward, about −12 .. 0 before the offset: a wide stated range.
SCORE_RANGE = (-20.0, 10.0)
# one stream per purpose; a new one goes last (spawned children keep their index)
_STREAMS = ("trials", "feedback", "hyperparameters", "artificial", "evaluation", "posterior")
_EVAL_CONTEXT_TAG = 0x70C0  # keys the evaluation contexts' seed apart from other streams


@dataclass(frozen=True)
class StudyConfig:
    """Every number of the protocol, the authors' by default (their code, docs/sources.md)."""

    schedule: tc.ToyCannonSchedule = field(default_factory=tc.ToyCannonSchedule)
    comparison_noise_std: float = 0.1  # simulated preference: r + N(0, 0.1²) per trial
    score_feedback_noise_std: float = 0.1  # simulated score: r + N(0, 0.1²)
    score_offset: float = tc.AUTHORS_REWARD_OFFSET  # ours: scores on the authors' r + 4
    preference_noise_std: float = 0.1  # "+ours": σ_p fixed (its √2 covers both trials)
    authors_preference_noise_start: float = 2.0  # the authors' σ_p start without scores
    score_noise_std: float = 0.1  # σ_a, fixed
    jitter: float = 1e-4
    initial_signal_std: float = 2.0
    initial_lengthscales: tuple[float, float] = (0.3, 0.3)
    restarts: int = 3
    n_artificial: int = 500
    kl_bound: float = 0.75
    min_std_rad: float = 0.01
    ridge: float = 1e-6

    def initial_hyperparameters(self) -> Hyperparameters:
        """The GP's starting hyperparameters (protocol: reward model)."""
        return Hyperparameters(
            signal_std=self.initial_signal_std,
            lengthscales=np.asarray(self.initial_lengthscales, dtype=np.float64),
            preference_noise_std=self.preference_noise_std,
            score_noise_std=self.score_noise_std,
            jitter=self.jitter,
        )


@dataclass(frozen=True)
class StudyResult:
    """One (setting, seed) run: evaluations at the trial counts (40, 45, ..., 190).

    authors_reward / dense_reward: `evaluate_authors` / `evaluate_dense` of the policy mean,
    one per entry of evaluations (raw r). final_a (rad), final_A (rad per unit of s): the
    last policy mean. phase_seconds: wall time per part of the loop.
    """

    setting: str
    seed: int
    evaluations: list[int]
    authors_reward: list[float]
    dense_reward: list[float]
    final_a: float
    final_A: float  # noqa: N815 - the paper's name for the policy gain
    n_failed_updates: int
    seconds: float
    phase_seconds: dict[str, float] = field(default_factory=dict)


def study_seed_sequence(setting: str, seed: int) -> np.random.SeedSequence:
    """The root SeedSequence of a (setting, seed) run: same key, same numbers in any process."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    key = setting.encode("utf-8")
    return np.random.SeedSequence([seed, len(key), *key])


def eval_contexts_seed(seed: int) -> int:
    """The integer `draw_eval_contexts` gets for a seed (shared by all settings)."""
    state = np.random.SeedSequence([_EVAL_CONTEXT_TAG, seed]).generate_state(1)
    return int(state[0])


class ToyStudy:
    """The authors' toy-task study for one (setting, seed), one step at a time.

    Call `initial_trials()` once, then `update()` up to `schedule.n_updates` times; the
    evaluations accumulate in `evaluations`, `authors_reward`, `dense_reward`. The trials are
    kept as omega (n,), contexts (n,), observed rewards (n,) and the feedback as index lists.
    """

    def __init__(
        self, setting: str | ToySetting, seed: int, config: StudyConfig | None = None
    ) -> None:
        self.setting = toy_setting(setting)
        self.seed = seed
        self.config = config or StudyConfig()
        # a suffixed setting of ours draws the same numbers as its base setting, so the two
        # differ only by the policy update (a paired comparison seed by seed)
        streams = study_seed_sequence(self.setting.stream_key, seed).spawn(len(_STREAMS))
        self._rng = {
            name: np.random.default_rng(ss) for name, ss in zip(_STREAMS, streams, strict=True)
        }
        self.eval_contexts = tc.draw_eval_contexts(
            eval_contexts_seed(seed),
            self.config.schedule.n_eval,
            self.config.schedule.eval_context_low,
            self.config.schedule.eval_context_high,
        )
        self.policy = creps.LinearGaussianPolicy.initial(tc.INITIAL_A_RAD, tc.INITIAL_SIGMA_RAD)
        self.hyp = self.config.initial_hyperparameters()
        self.fit: LaplaceFit | None = None
        self._omega: list[float] = []
        self._contexts: list[float] = []
        self._rewards: list[float] = []
        self._preferred: list[int] = []
        self._other: list[int] = []
        self._score_index: list[int] = []
        self._score_value: list[float] = []
        self.evaluations: list[int] = []
        self.authors_reward: list[float] = []
        self.dense_reward: list[float] = []
        self.n_updates = 0
        self.n_failed_updates = 0
        self.update_reasons: list[str] = []
        self.phase_seconds: dict[str, float] = {}

    # ---------------------------------------------------------------- state

    @property
    def n_trials(self) -> int:
        return len(self._rewards)

    @property
    def n_preferences(self) -> int:
        return len(self._preferred)

    @property
    def n_scores(self) -> int:
        return len(self._score_index)

    @property
    def omega(self) -> FloatArray:
        """(n,) commanded launch angles of the trials (policy samples, clipped), rad."""
        return np.asarray(self._omega, dtype=np.float64)

    @property
    def contexts(self) -> FloatArray:
        """(n,) target distances s of the trials."""
        return np.asarray(self._contexts, dtype=np.float64)

    @property
    def rewards(self) -> FloatArray:
        """(n,) observed rewards of the trials (one noisy shot each, raw r)."""
        return np.asarray(self._rewards, dtype=np.float64)

    def gp_inputs(self, omega: npt.ArrayLike, contexts: npt.ArrayLike) -> FloatArray:
        """(n, 2) normalised GP inputs of ω (n,), s (n,) (protocol: reward model box)."""
        x = np.column_stack(
            [
                np.asarray(omega, dtype=np.float64).reshape(-1),
                np.asarray(contexts, dtype=np.float64).reshape(-1),
            ]
        )
        return kernels.normalise(x, INPUT_LOW, INPUT_HIGH)

    def feedback(self, n_points: int | None = None) -> Feedback:
        """All feedback so far over the first n_points trials (default: all trials)."""
        return Feedback(
            n_points=self.n_trials if n_points is None else n_points,
            preferred=np.asarray(self._preferred, dtype=np.int64),
            other=np.asarray(self._other, dtype=np.int64),
            score_index=np.asarray(self._score_index, dtype=np.int64),
            score_value=np.asarray(self._score_value, dtype=np.float64),
            score_range=SCORE_RANGE,
        )

    def _tick(self, phase: str, start: float) -> None:
        self.phase_seconds[phase] = self.phase_seconds.get(phase, 0.0) + time.perf_counter() - start

    # ---------------------------------------------------------------- the protocol's steps

    def run_trials(self, contexts: npt.ArrayLike) -> None:
        """Run one trial per context (n,) with the current policy, each followed by feedback.

        Protocol: schedule (ω ~ π(ω | s), clipped to [1°, 89°]; one noisy shot, `reward`) and
        feedback (the new trial's preferences and score as it comes in).
        """
        rng = self._rng["trials"]
        for s in np.asarray(contexts, dtype=np.float64).reshape(-1):
            start = time.perf_counter()
            omega = float(
                self.policy.sample(np.array([s]), rng, tc.ANGLE_MIN_RAD, tc.ANGLE_MAX_RAD)[0, 0]
            )
            r = float(tc.reward(np.array([omega]), np.array([s]), rng)[0])
            self._omega.append(omega)
            self._contexts.append(float(s))
            self._rewards.append(r)
            self._tick("trials", start)
            start = time.perf_counter()
            self._give_feedback(self.n_trials - 1)
            self._tick("feedback", start)

    def _give_feedback(self, new: int) -> None:
        """Simulated feedback on trial `new` (protocol: feedback).

        What to ask comes from the protocol's query choice (`choose_queries` with the
        setting as its design; the information strategy with the new trial in a fit at the
        current hyperparameters, its latent reward known only through the prior). A
        preference compares r_new + N(0, σ²) with r_j + N(0, σ²), fresh noise per
        comparison; a score is r_new + offset + N(0, σ²).
        """
        rng = self._rng["feedback"]
        fit = None
        if self.setting.query_strategy in queries.PAIR_CRITERIA and new > 0:
            inputs = self.gp_inputs(self._omega, self._contexts)
            fit = fit_map(inputs, self.feedback(new + 1), self.hyp)
        choice = choose_queries(new, self.setting, rng, fit=fit, contexts_m_per_s=self._contexts)
        noise = self.config.comparison_noise_std
        for j in choice.partners:
            mine = self._rewards[new] + noise * rng.standard_normal()
            theirs = self._rewards[j] + noise * rng.standard_normal()
            winner, loser = (new, j) if mine > theirs else (j, new)
            self._preferred.append(winner)
            self._other.append(loser)
        if choice.ask_score:
            value = (
                self._rewards[new]
                + self.config.score_offset
                + self.config.score_feedback_noise_std * rng.standard_normal()
            )
            self._score_index.append(new)
            self._score_value.append(float(value))

    def fit_reward_model(self) -> HyperparameterFit:
        """Refit the GP to all feedback (protocol: reward model).

        σ_f and the lengthscales maximise the Laplace evidence from the previous fit's values
        (warm start) and `restarts` random starts. The authors' model learns σ_p with them,
        starting every update (in every start) from `authors_preference_noise_start` of the
        scores so far; "+ours" keeps σ_p fixed. σ_a and the jitter stay fixed.
        """
        if self.setting.oracle:
            raise RuntimeError("the oracle setting has no reward model")
        start = time.perf_counter()
        initial = self.hyp
        if self.setting.learn_preference_noise:
            initial = replace(
                initial,
                preference_noise_std=authors_preference_noise_start(
                    self._score_value, self.config.authors_preference_noise_start
                ),
            )
        result = fit_hyperparameters(
            self.gp_inputs(self._omega, self._contexts),
            self.feedback(),
            initial,
            rng=self._rng["hyperparameters"],
            restarts=self.config.restarts,
            learn_preference_noise=self.setting.learn_preference_noise,
        )
        self.hyp, self.fit = result.hyp, result.fit
        self._tick("hyperparameters", start)
        return result

    def improve_policy(self) -> creps.UpdateResult:
        """One C-REPS step on artificial samples (protocol: policy update), the step every
        study runs (`policy_update.improve_policy`).

        n_artificial contexts s ~ N(5, 1.5) and ω from the current policy, clipped to
        [1°, 89°], both from the "artificial" stream. Rewards at the samples
        (`fit_reward_model` must have run): one joint posterior sample
        (`joint_posterior_sample`, the authors' model, its own stream) or the posterior
        mean ("+ours"); for the oracle `expected_reward` (the cannon's angle noise
        averaged). A failed update keeps the policy and is counted.
        """
        start = time.perf_counter()
        rng = self._rng["artificial"]
        sched = self.config.schedule
        s = rng.normal(
            sched.update_context_mean, math.sqrt(sched.update_context_var), self.config.n_artificial
        )
        scoring_seconds = 0.0
        score = self._sample_scorer()

        def timed_score(contexts: FloatArray, omega: FloatArray) -> FloatArray:
            nonlocal scoring_seconds
            begin = time.perf_counter()
            rewards = score(contexts, omega)
            scoring_seconds += time.perf_counter() - begin
            return rewards

        step = improve_policy(
            self.policy,
            s,
            rng,
            tc.ANGLE_MIN_RAD,
            tc.ANGLE_MAX_RAD,
            timed_score,
            kl_bound=self.kl_bound,
            ridge=self.config.ridge,
            min_std=self.min_std_rad,
        )
        self.phase_seconds["scoring"] = self.phase_seconds.get("scoring", 0.0) + scoring_seconds
        self._tick("creps", start + scoring_seconds)
        result = step.result
        self.policy = result.policy
        self.n_updates += 1
        if not result.success:
            self.n_failed_updates += 1
        self.update_reasons.append(result.reason)
        return result

    def _sample_scorer(self) -> SampleScorer:
        """g(s (N,), ω (N, 1)) -> R (N,) of the setting's reward model (`improve_policy`)."""
        if self.setting.oracle:
            return lambda s, omega: tc.expected_reward(omega[:, 0], s)
        fit = self.fit
        if fit is None:
            raise RuntimeError("fit the reward model before improving the policy")
        if self.setting.posterior_sample:
            posterior = self._rng["posterior"]
            return lambda s, omega: joint_posterior_sample(fit, self.gp_inputs(omega, s), posterior)
        return lambda s, omega: fit.predict(self.gp_inputs(omega, s))[0]

    def evaluate(self) -> tuple[float, float]:
        """Evaluate the policy mean now, recorded at the current trial count (protocol:
        evaluation): (`evaluate_authors` on the fixed contexts, `evaluate_dense`)."""
        start = time.perf_counter()
        a, A = self.policy_mean_coefficients()
        authors = tc.evaluate_authors(a, A, self.eval_contexts, self._rng["evaluation"])
        dense = tc.evaluate_dense(a, A)
        self.evaluations.append(self.n_trials)
        self.authors_reward.append(authors)
        self.dense_reward.append(dense)
        self._tick("evaluation", start)
        return authors, dense

    @property
    def min_std_rad(self) -> float:
        """The C-REPS covariance floor of this run: the setting's own ("+floor2", ours) or
        the config's (protocol: policy update)."""
        if self.setting.min_std_rad is not None:
            return self.setting.min_std_rad
        return self.config.min_std_rad

    @property
    def kl_bound(self) -> float:
        """The C-REPS KL bound of this run: the setting's own ("+floor2eps1.5", ours) or the
        config's (protocol: policy update)."""
        return self.setting.kl_bound if self.setting.kl_bound is not None else self.config.kl_bound

    def policy_mean_coefficients(self) -> tuple[float, float]:
        """(a, A) of the current policy mean a + A s."""
        return float(self.policy.a[0]), float(self.policy.K[0, 0])

    # ---------------------------------------------------------------- the loop

    def initial_trials(self) -> None:
        """The 40 initial trials (s ~ U[2, 10]) with their feedback, then the first
        evaluation (protocol: schedule, evaluation at 40)."""
        if self.n_trials:
            raise RuntimeError("the initial trials have already been run")
        self.run_trials(self.config.schedule.initial_contexts(self._rng["trials"]))
        self.evaluate()

    def update(self) -> creps.UpdateResult:
        """One update: refit the reward model, C-REPS on artificial samples, 5 new trials
        (s ~ N(5, 1.5)) with the new policy and their feedback, evaluation (protocol:
        schedule; the order inside the update is ours, see the module docstring)."""
        if not self.n_trials:
            raise RuntimeError("run the initial trials first")
        if not self.setting.oracle:
            self.fit_reward_model()
        result = self.improve_policy()
        self.run_trials(self.config.schedule.update_contexts(self._rng["trials"]))
        self.evaluate()
        return result

    def result(self, seconds: float = float("nan")) -> StudyResult:
        """The run so far as a `StudyResult`."""
        a, A = self.policy_mean_coefficients()
        return StudyResult(
            setting=self.setting.name,
            seed=self.seed,
            evaluations=list(self.evaluations),
            authors_reward=list(self.authors_reward),
            dense_reward=list(self.dense_reward),
            final_a=a,
            final_A=A,
            n_failed_updates=self.n_failed_updates,
            seconds=seconds,
            phase_seconds=dict(self.phase_seconds),
        )


def run(
    setting: str, seed: int, max_updates: int | None = None, config: StudyConfig | None = None
) -> StudyResult:
    """The whole study for one (setting, seed): initial trials, then the schedule's 30
    updates (or max_updates of them) (protocol: schedule). Reproducible in any process."""
    start = time.perf_counter()
    study = ToyStudy(setting, seed, config)
    n_updates = study.config.schedule.n_updates
    if max_updates is not None:
        if max_updates < 0:
            raise ValueError(f"max_updates must be >= 0, got {max_updates}")
        n_updates = min(n_updates, max_updates)
    study.initial_trials()
    for _ in range(n_updates):
        study.update()
    return study.result(time.perf_counter() - start)
