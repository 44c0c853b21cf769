"""The paper's study protocol end to end with a synthetic rater, headless (issue 3).

Kupcsik, Hsu, Lee (ISRR 2015): 40 initial trials from the hand-tuned policy, then after
every batch of 10 trials the latent reward is re-estimated from all feedback and the policy
is improved by contextual REPS. `HandoverStudy` runs that protocol one step at a time with
the steps of `jobs` (trial jobs), `query_choice` and `answers` (the synthetic rater's
feedback, `raters`) and `refit`, and records each batch (`BatchRecord`):

- *evaluation* (`HandoverStudy.evaluate`, `EvaluationConfig`): the TRUE expected utility
  (the rater's ground truth of simulated outcomes) of the policy MEAN on fixed (context,
  seed) pairs, static and dynamic separately, beside the model's estimate of the same
  trials' latent reward.

Order inside one update follows `toy_study` (the authors' curve is read this way): refit on
all trials so far, update the policy, evaluate the new policy, run its batch with feedback.
The evaluation recorded at 40 + 10 k trials is of the policy that draws trials
40 + 10 (k − 1) + 1 .. 40 + 10 k, learned from the 40 + 10 (k − 1) trials before them; the
one at 40 is the initial policy.

Randomness: the protocol's numbers come from generators keyed by the study seed, a purpose
and indices (`streams.protocol_rng`), the server's keys: batch k's plan from ("plan", k),
the k-th refit's from ("refit", k), the queries about trial i from ("queries", i), the
synthetic rater's comparison of trials j < i from ("compare", j, i, RATER_SEED) and its score
of trial i from ("score", i, RATER_SEED). So the same seed and config draw the same trials,
answers and updates here and through the server (`handover experiment --through-server`).
Only the oracle's simulations draw from a stream of the study seed (`study_seed_sequence`).
Preferences are stored as the station asks them: A = the earlier trial, B = the new one.
Nothing here imports the simulator: `simulate` comes in as a function argument
(`jobs.Simulate`). Pure numpy/scipy.

The evaluation set is `app.learning.evaluation.EvaluationConfig` and the record of each
step `app.learning.study_record.BatchRecord`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.stats import spearmanr

from app.learning import queries, raters
from app.learning.answers import Preference, Score, feedback_before
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import (
    MapFn,
    PolicyCallable,
    Simulate,
    SimulatedTrial,
    TrialJob,
    plan_batch,
    policy_callable,
)
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.query_choice import choose_queries
from app.learning.rater_panel import PanelRater, raters_of
from app.learning.refit import RefitResult, fit_reward, refit
from app.learning.reward import Hyperparameters
from app.learning.streams import protocol_rng
from app.learning.study_record import BatchRecord

FloatArray = npt.NDArray[np.float64]

# The synthetic rater's own seed, the last index of its keys (the server's synthetic rater
# takes one per run; 0 answers as this study's rater does).
RATER_SEED = 0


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

    def __init__(
        self,
        space: ParameterSpace,
        simulate: Simulate,
        *,
        seed: int,
        rater: raters.SyntheticRater | None = None,
        config: ProtocolConfig | None = None,
        evaluation: EvaluationConfig | None = None,
        map_fn: MapFn | None = None,
        oracle: bool = False,
        panel: Sequence[PanelRater] | None = None,
        raters_per_trial: int = 1,
    ) -> None:
        self.space = space
        self.simulate = simulate
        self.seed = seed
        self.rater = rater or raters.SyntheticRater()
        # None: `rater` answers everything (answers of rater 0); else panel raters in turn,
        # `raters_per_trial` of them on each trial (rater_panel.raters_of)
        self.panel = list(panel) if panel else None
        if self.panel is None and raters_per_trial != 1:
            raise ValueError(f"raters_per_trial {raters_per_trial} needs a panel of raters")
        if self.panel is not None:
            raters_of(self.panel, 0, raters_per_trial)  # checks k against the panel
        self.raters_per_trial = raters_per_trial
        self.config = (config or ProtocolConfig()).validate()
        self.evaluation = evaluation or EvaluationConfig()
        self.map_fn: MapFn = map_fn or map
        self.oracle = oracle
        self._oracle_rng = np.random.default_rng(study_seed_sequence(seed))
        self._n_batches = 0  # batches planned so far: the next one's plan key
        self._n_refits = 0  # refits so far: the next one's key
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

    def _simulate_all(
        self, contexts: Sequence[float], policies: Sequence[PolicyCallable], seeds: Sequence[int]
    ) -> list[SimulatedTrial]:
        return list(self.map_fn(self.simulate, list(contexts), list(policies), list(seeds)))

    def run_batch(self, n: int) -> tuple[int, int, int, float]:
        """Plan n jobs under the current policy, simulate them, then give the rater's
        feedback trial by trial. Returns (preferences, ties, scores, success rate)."""
        jobs = plan_batch(
            self.policy, n, protocol_rng(self.seed, "plan", self._n_batches), self.config
        )
        self._n_batches += 1
        policies = [policy_callable(self.policy, self.space, job.z) for job in jobs]
        results = self._simulate_all(
            [j.context_m_per_s for j in jobs], policies, [j.seed for j in jobs]
        )
        counts = [0, 0, 0]
        for job, fn, res in zip(jobs, policies, results, strict=True):
            estimated = res.context_estimated_m_per_s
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
        """The synthetic rater's answers about trial `new` (protocol: queries); with a
        panel, each of its `raters_per_trial` raters' (`rater_panel.raters_of`), to the same
        queries, each with draws of its own. Returns (preferences, ties, scores) given."""
        fit = None
        before = feedback_before(new, self.scores, self.preferences)
        if self.config.query_strategy in queries.PAIR_CRITERIA and before is not None:
            hyp = self.hyp or self.config.initial_hyperparameters(self.space.n_params + 1)
            fit, _ = fit_reward(  # the last refit's κ by rater: this fit numbers them anew
                self.omega[: new + 1],
                self.contexts[: new + 1],
                *before,
                hyp,
                self.space,
                noise_by_rater=None if self.last_refit is None else self.last_refit.noise_by_rater,
                score_noise_by_rater=(
                    None if self.last_refit is None else self.last_refit.score_noise_by_rater
                ),
            )
        choice = choose_queries(
            new,
            self.config,
            protocol_rng(self.seed, "queries", new),
            fit=fit,
            contexts_m_per_s=self.contexts,
        )
        n_pref = n_tie = n_score = 0
        panel_raters: list[PanelRater | None] = (
            [None]
            if self.panel is None
            else list(raters_of(self.panel, new, self.raters_per_trial))
        )
        for r, who in enumerate(panel_raters):
            name: Any = 0 if who is None else who.name
            # the r-th rater's own draws; the first rater's keys are the single rater's
            extra = () if r == 0 else (r,)
            for j in choice.partners:
                rng = protocol_rng(self.seed, "compare", j, new, RATER_SEED, *extra)
                a, b = self.outcomes[j], self.outcomes[new]
                answer = (
                    self.rater.compare(a, b, rng)
                    if who is None
                    else who.compare(self.rater, a, b, rng)
                )
                self.preferences.append(Preference(j, new, answer, name))  # A earlier, B new
                n_tie += answer == "equal"
                n_pref += answer != "equal"
            if choice.ask_score:
                rng = protocol_rng(self.seed, "score", new, RATER_SEED, *extra)
                outcome = self.outcomes[new]
                value = (
                    self.rater.score(outcome, rng)
                    if who is None
                    else who.score(self.rater, outcome, rng)
                )
                if value is not None:
                    self.scores.append(Score(new, float(value), name))
                    n_score += 1
        return n_pref, n_tie, n_score

    def oracle_rewards(self, contexts_m_per_s: FloatArray, omega: FloatArray) -> FloatArray:
        """R (N,): the rater's true utility of one handover per artificial sample, simulated
        at its (true) context s (N,) with ω (N, d) held fixed (whatever the estimate), on
        seeds from the study's oracle stream."""
        seeds = self._oracle_rng.integers(0, 2**31, size=len(contexts_m_per_s))
        zero = np.zeros(self.space.n_params)
        fns = [
            PolicyCallable(
                a=np.asarray(w, dtype=np.float64),
                K=np.zeros((len(w), 1)),
                L=np.zeros((len(w), len(w))),
                z=zero,
                low=self.space.low,
                high=self.space.high,
            )
            for w in omega
        ]
        results = self._simulate_all(
            [float(c) for c in contexts_m_per_s], fns, [int(s) for s in seeds]
        )
        return np.array([self.rater.utility(r.metrics) for r in results])

    def refit(self) -> RefitResult:
        """`refit` on everything so far; adopts the new hyperparameters and policy."""
        previous = self.hyp  # its κ (if any) number the last refit's raters: start afresh
        if previous is not None and previous.rater_noise_scales is not None:
            previous = dataclasses.replace(previous, rater_noise_scales=None)
        result = refit(
            self.omega,
            self.contexts,
            self.success > 0.5,
            self.scores,
            self.preferences,
            previous,
            self.policy,
            self.space,
            self.config,
            protocol_rng(self.seed, "refit", self._n_refits),
            score_samples=self.oracle_rewards if self.oracle else None,
        )
        self._n_refits += 1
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
            fns = fns + [
                policy_callable(self.policy, self.space, z)
                for z in self.evaluation.exploration_z(self.space.n_params)
            ]
            jobs = jobs + jobs
        results = self._simulate_all([c for c, _, _ in jobs], fns, [s for _, s, _ in jobs])
        utility = np.array([self.rater.utility(r.metrics) for r in results])
        dynamic = np.array([d for _, _, d in jobs])
        ok = np.array([float(bool(r.metrics["success"])) for r in results])
        latent = np.full(len(jobs), np.nan)
        if self.last_refit is not None:
            contexts = [
                c if r.context_estimated_m_per_s is None else float(r.context_estimated_m_per_s)
                for (c, _, _), r in zip(jobs, results, strict=True)
            ]
            omega = np.array(
                [
                    fn(c) if r.omega is None else r.omega
                    for fn, c, r in zip(fns, contexts, results, strict=True)
                ]
            )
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

    def _record(
        self,
        batch: tuple[int, int, int, float],
        result: RefitResult | None,
        figures: dict[str, float],
        answers_at_refit: dict[str, int] | None = None,
    ) -> BatchRecord:
        n_pref, n_tie, n_score, rate = batch
        record = BatchRecord(
            trials=self.n_trials,
            batch_success_rate=rate,
            n_preferences=n_pref,
            n_ties=n_tie,
            n_scores=n_score,
            policy_mean_static=[
                float(v) for v in self.policy_mean(self.evaluation.report_static_m_per_s)
            ],
            policy_mean_dynamic=[
                float(v) for v in self.policy_mean(self.evaluation.report_dynamic_m_per_s)
            ],
            kl=None if result is None else float(result.kl),
            ess=None if result is None else float(result.ess),
            update_success=None if result is None else bool(result.success),
            reason="" if result is None else result.reason,
            refit_seconds=0.0 if result is None else result.seconds,
            model_rank_correlation=(
                float(spearmanr(result.model_rewards, result.artificial_rewards)[0])
                if result is not None and self.oracle
                else math.nan
            ),
            rater_noise_scales=(
                {}
                if result is None or self.panel is None
                else {str(r): float(k) for r, k in result.noise_by_rater.items()}
            ),
            rater_score_noise_scales=(
                {}
                if result is None or self.panel is None
                else {str(r): float(k) for r, k in result.score_noise_by_rater.items()}
            ),
            rater_answers=answers_at_refit or {},
            **figures,
        )
        self.records.append(record)
        return record

    # ---------------------------------------------------------------- the loop

    def initial_trials(self) -> BatchRecord:
        """The n_initial_trials initial trials of the initial policy with feedback, and its
        evaluation."""
        if self.n_trials:
            raise RuntimeError("the initial trials have already been run")
        figures = self.evaluate()
        batch = self.run_batch(self.config.n_initial_trials)
        return self._record(batch, None, figures)

    def update(self) -> BatchRecord:
        """One update: refit + C-REPS, evaluate the new policy, run its batch with feedback
        (protocol order: see the module docstring)."""
        if not self.n_trials:
            raise RuntimeError("run the initial trials first")
        result = self.refit()
        answers = self._answers_by_rater()
        figures = self.evaluate()
        batch = self.run_batch(self.config.batch_size)
        return self._record(batch, result, figures, answers)

    def _answers_by_rater(self) -> dict[str, int]:
        """With a panel, the answers (scores and comparisons) each panel rater has given so
        far, by name; empty without a panel."""
        if self.panel is None:
            return {}
        given = {r.name: 0 for r in self.panel}
        for rater in [s.rater for s in self.scores] + [p.rater for p in self.preferences]:
            given[str(rater)] += 1
        return given

    def run(self, n_trials: int) -> Iterator[BatchRecord]:
        """Initial trials, then updates while fewer than n_trials have run; yields records."""
        if n_trials < self.config.n_initial_trials:
            raise ValueError(
                f"n_trials must be at least n_initial_trials = {self.config.n_initial_trials}"
            )
        yield self.initial_trials()
        while self.n_trials < n_trials:
            yield self.update()
