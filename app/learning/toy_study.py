"""The authors' study loop on the toy cannon task (docs/sources.md).

Kupcsik, Hsu, Lee (ISRR 2015) learn the cannon's launch-angle policy from simulated
preferences and scores: a GP latent reward over x = [ω, s] is fitted to the feedback, the
policy is improved by contextual REPS on artificial samples scored by one sample of the GP's
posterior, new trials are run with the new policy and get feedback in turn. This module runs
that loop exactly as the authors' code runs it (docs/sources.md):

- *policy*: π(ω | s) = N(a + A s, σ²), a = π/4, A = 0, σ = 0.2 (`toy_cannon`); every sample
  clipped to the launch box [1°, 89°].
- *schedule*: 40 initial trials with s ~ U[2, 10], then 30 updates of 5 trials each with
  s ~ N(5, 1.5) (`ToyCannonSchedule`): 190 trials.
- *evaluation*: after the initial trials and after every update, the policy mean on 30 fixed
  contexts with one noisy shot each (`evaluate_authors`) and noise-free on a dense grid
  (`evaluate_dense`), recorded at the trial counts 40, 45, ..., 190.
- *feedback*: a preference compares r_i + N(0, 0.1²) with r_j + N(0, 0.1²) (the trials'
  observed rewards), new trial i against trial i − 1 ("consecutive"), against 1 or 3 random
  earlier trials ("random1", "random3") or against the most informative earlier trial
  ("info", ours); absolute feedback r + N(0, 0.1²) on every k-th trial (global trial index
  i with i mod k = 0). The initial trials get feedback by the same design as they come in.
- *reward model*: GP over x normalised with the box ω ∈ [1°, 89°], s ∈ [0, 12]; σ_a = 0.1
  fixed, jitter 1e-4; σ_f, the lengthscales and σ_p re-optimised on the Laplace evidence at
  every update (3 restarts, warm start from the previous update's fit for σ_f and ℓ; σ_p
  starts every update from the authors' value, `authors_preference_noise_start`: the
  scores' interquartile range / √2, or 2 without scores).
- *policy update*: 500 artificial (s, ω), s ~ N(5, 1.5), ω from the current policy (clipped),
  scored by ONE joint sample of the GP posterior at the 500 points
  (`joint_posterior_sample`; "oracle": by the true `expected_reward` instead), then C-REPS
  with ε = 0.75 and a covariance floor of 0.01 rad; a failed update keeps the policy
  (our "+floor2" / "+floor2eps1.5" settings change the floor and ε, see below).

Our reward model, the settings ending in "+ours" (e.g. "consecutive+abs5+ours"): σ_p fixed
at the simulated comparison noise 0.1 (`StudyConfig.preference_noise_std`, the true value,
which the authors did not give their model) and the artificial samples scored by the
posterior mean instead of a sample. Everything else is as in the authors' rows, with the same
random numbers (`Design.stream_key`).

Where the notes are silent, our choices (each marked "ours" where it is made):
- Order inside one update: fit the reward model on all trials so far, update the policy, run
  the 5 new trials with the new policy, give their feedback, evaluate the new policy. So the
  evaluation at 40 + 5k trials is of the policy learned from 40 + 5(k − 1) trials.
- Scores are given on the authors' reward scale r + 4 (their code's reward adds
  `AUTHORS_REWARD_OFFSET`); this matters only because the GP prior mean is 0. Evaluations
  are raw r. `StudyConfig.score_offset` sets it.
- Every random number comes from generators spawned from a `numpy.random.SeedSequence` keyed
  by (setting name, seed), one stream per purpose; the 30 evaluation contexts come from the
  seed alone, so every setting is evaluated on the same contexts for a given seed. A setting
  with "+ours" or a policy-update suffix (below) is keyed by its base name: same initial
  trials, same noise, so the suffix's effect is seen seed by seed. The joint posterior
  sample has a stream of its own, so it changes no other number.

Policy-update settings (ours, measured with our reward model "+ours"). On the 15 seeds the
spread of those GP-driven settings came from two failures of the update, not of the feedback
designs:
- exploration collapse: the policy std reaches the 0.01 rad floor (below the cannon's 1°
  angle noise) while the slope A is still wrong. Samples that close together differ in
  expected reward by less than the shot and comparison noise, so the GP cannot rank them
  (rank correlation with the true reward fell from 0.95 to 0.55-0.85) and the mean stops
  moving; the evaluation over s ∈ [2, 10] punishes the wrong slope that the update contexts
  s ~ N(5, 1.5) hardly see. "+floor2" floors the std at `EXPLORATION_FLOOR_RAD`, twice the
  execution noise. The evaluation uses the policy mean, so the floor costs it nothing.
- a policy straddling both solutions of the task (low shots a ≈ 0.05, A ≈ 0.055; lobs a ≈ 1.6,
  A ≈ −0.063): with ε = 0.75 the weights stay spread over both, the Gaussian M-step averages
  them into a mean between the branches and the std grows to 0.5 rad for tens of updates.
  "+floor2eps1.5" also widens the KL bound to `WIDE_KL_BOUND`, so the weights commit to one
  branch sooner; the floor keeps the faster-shrinking std from collapsing (the authors'
  oracle with ε = 1.5 and the 0.01 floor stalled on some seeds). Measured on 15 seeds it
  rescues the straddling info+abs5+ours seed but is not robust: with preferences alone one seed
  stepped to a ≈ −1.2, where most samples are clipped to 1° and the GP extrapolates. The
  floor alone ("+floor2") is the change that holds up
  (docs/results/2026-12-17-toy-cannon.md).

The loop shape (`ToyStudy.initial_trials`, then `ToyStudy.update` repeatedly) is the one the
real study will drive; its parts (`run_trials`, `fit_reward_model`, `improve_policy`,
`evaluate`) are callable one at a time. Pure numpy/scipy.

Why about 660 lines: this is the toy task's own study framework, which issue 14 replaces by
the toy task plugged into the one protocol engine; it is kept whole, as the recorded toy
results were made with it, until that replacement reproduces them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from app.learning import creps, kernels, queries
from app.learning import toy_cannon as tc
from app.learning.reward import (
    Feedback,
    HyperparameterFit,
    Hyperparameters,
    LaplaceFit,
    fit_hyperparameters,
    fit_map,
)

FloatArray = npt.NDArray[np.float64]

PREFERENCE_DESIGNS = ("consecutive", "random1", "random3", "info")
PAPER_SETTINGS: tuple[str, ...] = (
    "consecutive+abs5",
    "random1+abs5",
    "random3+abs5",
    "consecutive",
    "random1",
    "random3",
    "abs-only-1",
    "abs-only-3",
    "abs-only-5",
)
"""The nine rows of the paper's table; they run the authors' reward model (`Design`)."""
OURS_SUFFIX = "+ours"
SETTINGS: tuple[str, ...] = (
    *PAPER_SETTINGS,
    "oracle",
    "info+abs5",
    *(name + OURS_SUFFIX for name in PAPER_SETTINGS),
    "info+abs5+ours",
    "random3+abs5+ours+floor2",
    "random3+abs5+ours+floor2eps1.5",
    "info+abs5+ours+floor2eps1.5",
    "random3+ours+floor2eps1.5",
    "info+abs5+ours+floor2",
    "random3+ours+floor2",
)
"""Every setting name `ToyStudy` and `run` accept (protocol: feedback designs, oracle).

A name is `<feedback design>[+ours][<policy-update suffix>]`. Without "+ours" the reward
model is the authors' (σ_p learned, one joint posterior sample scores the artificial
samples); "+ours" (module docstring) fixes σ_p at the true comparison noise and scores them
with the posterior mean. Suffixes of ours change only the policy update: "+floor2" raises
the C-REPS covariance floor from 0.01 rad to `EXPLORATION_FLOOR_RAD` (2°, twice the
cannon's angle noise); "+floor2eps1.5" also sets the KL bound ε to `WIDE_KL_BOUND`."""

EXPLORATION_FLOOR_RAD = 2.0 * tc.ANGLE_NOISE_STD_RAD
"""Policy std floor of the "+floor2" settings (ours): twice the 1° execution noise."""
WIDE_KL_BOUND = 1.5
"""C-REPS KL bound of the "+floor2eps1.5" settings (ours; the protocol's is 0.75)."""
# suffix -> (covariance floor, ε); the longest suffix is matched first
_POLICY_SUFFIXES: dict[str, tuple[float, float | None]] = {
    "+floor2eps1.5": (EXPLORATION_FLOOR_RAD, WIDE_KL_BOUND),
    "+floor2": (EXPLORATION_FLOOR_RAD, None),
}

# GP input box (protocol: reward model): ω ∈ [1°, 89°] (rad), s ∈ [0, 12] (terrain extent).
INPUT_LOW: FloatArray = np.array([tc.ANGLE_MIN_RAD, tc.X_MIN])
INPUT_HIGH: FloatArray = np.array([tc.ANGLE_MAX_RAD, tc.X_MAX])
# Scores are the (offset) raw reward, about −12 .. 0 before the offset: a wide stated range.
SCORE_RANGE = (-20.0, 10.0)
# one stream per purpose; a new one goes last (spawned children keep their index)
_STREAMS = ("trials", "feedback", "hyperparameters", "artificial", "evaluation", "posterior")
_EVAL_CONTEXT_TAG = 0x70C0  # keys the evaluation contexts' seed apart from other streams


@dataclass(frozen=True)
class Design:
    """A setting decoded: preference design (or None), score period k (or None), oracle,
    the reward model (the authors' unless `ours_model`) and our policy-update changes."""

    name: str
    preference: str | None
    score_every: int | None
    oracle: bool = False
    ours_model: bool = False  # "+ours": σ_p fixed at the true noise, posterior mean
    min_std_rad: float | None = None  # None: the config's floor; else this one (ours)
    kl_bound: float | None = None  # None: the config's KL bound; else this one (ours)

    @property
    def learn_preference_noise(self) -> bool:
        """σ_p learned on the evidence (the authors' model), not fixed (ours)."""
        return not self.oracle and not self.ours_model

    @property
    def posterior_sample(self) -> bool:
        """The artificial samples are scored by one joint posterior sample (the authors'
        model), not by the posterior mean (ours)."""
        return not self.oracle and not self.ours_model

    @property
    def stream_key(self) -> str:
        """The name that keys the run's random numbers: the setting without "+ours" and
        without a policy-update suffix (`_POLICY_SUFFIXES`), so that every variant of a
        feedback design shares its streams (a paired comparison seed by seed)."""
        return _split_suffixes(self.name)[0]

    @property
    def comparisons_per_trial(self) -> int:
        """Earlier trials each new trial is compared with (0 without preferences)."""
        return {"consecutive": 1, "random1": 1, "random3": 3, "info": 1}.get(
            self.preference or "", 0
        )


def _split_suffixes(name: str) -> tuple[str, bool, str | None]:
    """(feedback design, "+ours" present, policy-update suffix or None) of a name."""
    policy = next((suffix for suffix in _POLICY_SUFFIXES if name.endswith(suffix)), None)
    base = name.removesuffix(policy) if policy else name
    ours = base.endswith(OURS_SUFFIX)
    return base.removesuffix(OURS_SUFFIX), ours, policy


def parse_setting(name: str) -> Design:
    """Decode a setting name (`SETTINGS`); ValueError naming the known ones otherwise."""
    if name not in SETTINGS:
        raise ValueError(f"unknown setting {name!r}; known settings: {', '.join(SETTINGS)}")
    if name == "oracle":
        return Design(name, None, None, oracle=True)
    base, ours, policy = _split_suffixes(name)
    floor, kl_bound = _POLICY_SUFFIXES[policy] if policy else (None, None)
    if base.startswith("abs-only-"):
        return Design(name, None, int(base.removeprefix("abs-only-")), ours_model=ours)
    pref, _, score = base.partition("+")
    return Design(
        name,
        pref,
        int(score.removeprefix("abs")) if score else None,
        ours_model=ours,
        min_std_rad=floor,
        kl_bound=kl_bound,
    )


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


def authors_preference_noise_start(
    score_values: npt.ArrayLike, without_scores: float = 2.0
) -> float:
    """The authors' starting σ_p for the evidence search (their toy-task code): the
    interquartile range of the scores divided by √2, σ_p⁰ = (q₀.₇₅ − q₀.₂₅)/√2, or
    `without_scores` when there are no scores (or they have no spread).

    score_values (q,). Quartiles as MATLAB's `quantile` computes them (the "hazen" rule,
    plotting positions (k − ½)/q).
    """
    values = np.asarray(score_values, dtype=np.float64).reshape(-1)
    if len(values) == 0:
        return without_scores
    q25, q75 = np.quantile(values, [0.25, 0.75], method="hazen")
    start = float(q75 - q25) / math.sqrt(2.0)
    return start if start > 0.0 else without_scores


def joint_posterior_sample(
    fit: LaplaceFit, x: FloatArray, rng: np.random.Generator, max_jitter_steps: int = 6
) -> FloatArray:
    """One draw f* ~ N(μ*, Σ*) of the latent rewards at x (m, D), jointly over the m points
    (the authors' scores of the artificial samples).

    μ*, Σ* (m,), (m, m): `LaplaceFit.predict_joint`. f* = μ* + L z with z ~ N(0, I_m) and
    L the Cholesky factor of Σ* + δ I; δ starts at the GP's jitter and grows tenfold while
    the factorisation fails (Σ* is PSD only up to rounding). After `max_jitter_steps`
    failures the factor comes from the eigendecomposition with negative eigenvalues set
    to 0. Exactly m standard normals are drawn from rng either way.
    """
    mean, cov = fit.predict_joint(x)
    z = rng.standard_normal(len(mean))
    jitter = fit.hyp.jitter
    for _ in range(max_jitter_steps):
        try:
            chol = np.linalg.cholesky(cov + jitter * np.eye(len(mean)))
        except np.linalg.LinAlgError:
            jitter *= 10.0
            continue
        return np.asarray(mean + chol @ z)
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    return np.asarray(mean + eigenvectors @ (np.sqrt(np.maximum(eigenvalues, 0.0)) * z))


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

    def __init__(self, setting: str, seed: int, config: StudyConfig | None = None) -> None:
        self.design = parse_setting(setting)
        self.seed = seed
        self.config = config or StudyConfig()
        # a suffixed setting of ours draws the same numbers as its base setting, so the two
        # differ only by the policy update (a paired comparison seed by seed)
        streams = study_seed_sequence(self.design.stream_key, seed).spawn(len(_STREAMS))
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

    def _comparison_partners(self, new: int) -> list[int]:
        """Earlier trials the new trial is compared with (protocol: preference designs)."""
        design = self.design.preference
        if design is None or new < 1:
            return []
        if design == "consecutive":
            return [queries.consecutive_pair(new)[1]]
        if design in ("random1", "random3"):
            k = self.design.comparisons_per_trial
            return [j for _, j in queries.random_earlier_pairs(new, k, self._rng["feedback"])]
        # "info" (ours): the most informative (new, j) under the current hyperparameters,
        # with the new trial in the fit (its latent reward known only through the prior).
        fit = fit_map(self.gp_inputs(self._omega, self._contexts), self.feedback(new + 1), self.hyp)
        (_, j), _ = queries.most_informative_pair(fit, [(new, j) for j in range(new)])
        return [j]

    def _give_feedback(self, new: int) -> None:
        """Simulated feedback on trial `new` (protocol: feedback).

        Preference: r_new + N(0, σ²) against r_j + N(0, σ²), fresh noise per comparison;
        score: r_new + offset + N(0, σ²) when new mod k = 0.
        """
        rng = self._rng["feedback"]
        noise = self.config.comparison_noise_std
        for j in self._comparison_partners(new):
            mine = self._rewards[new] + noise * rng.standard_normal()
            theirs = self._rewards[j] + noise * rng.standard_normal()
            winner, loser = (new, j) if mine > theirs else (j, new)
            self._preferred.append(winner)
            self._other.append(loser)
        k = self.design.score_every
        if k is not None and new % k == 0:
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
        if self.design.oracle:
            raise RuntimeError("the oracle setting has no reward model")
        start = time.perf_counter()
        initial = self.hyp
        if self.design.learn_preference_noise:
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
            learn_preference_noise=self.design.learn_preference_noise,
        )
        self.hyp, self.fit = result.hyp, result.fit
        self._tick("hyperparameters", start)
        return result

    def artificial_samples(self) -> tuple[FloatArray, FloatArray]:
        """(n_artificial,) contexts s ~ N(5, 1.5) and (n_artificial,) ω from the current
        policy, clipped to [1°, 89°] (protocol: policy update)."""
        rng = self._rng["artificial"]
        sched = self.config.schedule
        s = rng.normal(
            sched.update_context_mean, math.sqrt(sched.update_context_var), self.config.n_artificial
        )
        omega = self.policy.sample(s, rng, tc.ANGLE_MIN_RAD, tc.ANGLE_MAX_RAD)[:, 0]
        return s, omega

    def improve_policy(self) -> creps.UpdateResult:
        """One C-REPS step on artificial samples (protocol: policy update).

        Rewards at the samples (`fit_reward_model` must have run): one joint posterior
        sample (`joint_posterior_sample`, the authors' model) or the posterior mean
        ("+ours"); for the oracle `expected_reward` (the cannon's angle noise averaged).
        A failed update keeps the policy and is counted.
        """
        s, omega = self.artificial_samples()
        start = time.perf_counter()
        if self.design.oracle:
            rewards = tc.expected_reward(omega, s)
        else:
            if self.fit is None:
                raise RuntimeError("fit the reward model before improving the policy")
            x = self.gp_inputs(omega, s)
            if self.design.posterior_sample:
                rewards = joint_posterior_sample(self.fit, x, self._rng["posterior"])
            else:
                rewards, _ = self.fit.predict(x)
        self._tick("scoring", start)
        start = time.perf_counter()
        result = creps.update(
            self.policy,
            s,
            omega[:, None],
            rewards,
            epsilon=self.kl_bound,
            ridge=self.config.ridge,
            min_std=self.min_std_rad,
        )
        self._tick("creps", start)
        self.policy = result.policy
        self.n_updates += 1
        if not result.success:
            self.n_failed_updates += 1
        self.update_reasons.append(result.reason)
        return result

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
        if self.design.min_std_rad is not None:
            return self.design.min_std_rad
        return self.config.min_std_rad

    @property
    def kl_bound(self) -> float:
        """The C-REPS KL bound of this run: the setting's own ("+floor2eps1.5", ours) or the
        config's (protocol: policy update)."""
        return self.design.kl_bound if self.design.kl_bound is not None else self.config.kl_bound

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
        if not self.design.oracle:
            self.fit_reward_model()
        result = self.improve_policy()
        self.run_trials(self.config.schedule.update_contexts(self._rng["trials"]))
        self.evaluate()
        return result

    def result(self, seconds: float = float("nan")) -> StudyResult:
        """The run so far as a `StudyResult`."""
        a, A = self.policy_mean_coefficients()
        return StudyResult(
            setting=self.design.name,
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
