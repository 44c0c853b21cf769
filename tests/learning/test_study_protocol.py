"""The handover study's protocol steps and the headless study (app/learning) on analytic
stand-ins.

The simulator is not under test here: `_analytic` is a pure function of ω and s whose best
ω moves with the context, so learning has something to find; the rater's utility is that
function's value.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from scipy.stats import rankdata

from app.learning import creps, queries, raters
from app.learning.answers import Preference, Score, to_feedback
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import SimulatedTrial, plan_batch, policy_callable
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.query_choice import QueryChoice, choose_queries
from app.learning.refit import fit_reward, refit
from app.learning.study import HandoverStudy
from app.learning.study_record import study_records_as_dicts

SPACE = ParameterSpace(
    names=("stiffness_n_per_m", "slope_counts_per_n"),
    low=np.array([50.0, 0.5]),
    high=np.array([500.0, 5.0]),
    initial_mean=np.array([275.0, 2.75]),
    initial_std=np.array([112.0, 1.12]),
)
SMALL = ProtocolConfig(n_initial_trials=12, batch_size=6, n_artificial=200, restarts=0)
EVAL = EvaluationConfig(
    static_contexts_m_per_s=(0.25, 0.4), dynamic_contexts_m_per_s=(0.7, 1.1), seeds=(1, 2)
)


def _best_normalised(s: float) -> np.ndarray:
    """The stand-in's best ω in box units: stiff and soft when static, the reverse when fast."""
    return np.array([0.95 - 0.7 * (s - 0.2), 0.1 + 0.7 * (s - 0.2)])


def _analytic(
    context_m_per_s: float, policy: Callable[[float], np.ndarray], seed: int
) -> SimulatedTrial:
    """A stand-in simulator: the estimate is s + N(0, 0.02²) (seeded), u = 10 − 25‖ω' − ω*‖²."""
    estimate = context_m_per_s + 0.02 * np.random.default_rng(seed).standard_normal()
    omega = policy(estimate)
    x = (omega - SPACE.low) / (SPACE.high - SPACE.low)
    u = 10.0 - 25.0 * float(np.sum((x - _best_normalised(context_m_per_s)) ** 2))
    return SimulatedTrial(
        omega=omega, context_estimated_m_per_s=estimate, metrics={"success": True, "u": max(1.0, u)}
    )


def _utility(outcome: dict[str, Any]) -> float:
    return float(outcome["u"])


RATER = raters.SyntheticRater(utility=_utility)


def _study(seed: int, config: ProtocolConfig = SMALL) -> HandoverStudy:
    return HandoverStudy(SPACE, _analytic, seed=seed, rater=RATER, config=config, evaluation=EVAL)


# --- jobs and the policy callable ----------------------------------------------------------


def test_jobs_replay_identically_from_context_seed_and_z() -> None:
    policy = creps.LinearGaussianPolicy(
        a=np.array([250.0, 3.0]),
        K=np.array([[-50.0], [1.0]]),
        Sigma=np.array([[900.0, 5.0], [5.0, 0.4]]),
    )
    first = plan_batch(policy, 5, np.random.default_rng(7), SMALL)
    again = plan_batch(policy, 5, np.random.default_rng(7), SMALL)
    for a, b in zip(first, again, strict=True):
        assert (a.context_m_per_s, a.seed) == (b.context_m_per_s, b.seed)
        np.testing.assert_array_equal(a.z, b.z)
        ra = _analytic(a.context_m_per_s, policy_callable(policy, SPACE, a.z), a.seed)
        rb = _analytic(b.context_m_per_s, policy_callable(policy, SPACE, b.z), b.seed)
        np.testing.assert_array_equal(ra.omega, rb.omega)
        assert ra.metrics == rb.metrics
    assert len({j.seed for j in first}) == 5
    # the callable is exactly a + K ŝ + L z (inside the box), L the Cholesky factor of Σ
    job = first[0]
    expected = policy.a + policy.K[:, 0] * 0.8 + np.linalg.cholesky(policy.Sigma) @ job.z
    fn = policy_callable(policy, SPACE, job.z)
    np.testing.assert_allclose(fn(0.8), np.clip(expected, SPACE.low, SPACE.high))


def test_policy_callable_clips_to_the_box() -> None:
    policy = SPACE.initial_policy()
    high = policy_callable(policy, SPACE, np.array([50.0, -50.0]))(0.3)
    np.testing.assert_array_equal(high, [SPACE.high[0], SPACE.low[1]])
    mean = policy_callable(policy, SPACE)(1.0)
    np.testing.assert_array_equal(mean, SPACE.initial_mean)
    with pytest.raises(ValueError, match="z must be 2"):
        policy_callable(policy, SPACE, np.zeros(3))


def test_contexts_follow_the_configured_mixture() -> None:
    s = SMALL.draw_contexts(4000, np.random.default_rng(0))
    (s_lo, s_hi), (d_lo, d_hi) = SMALL.static_context_m_per_s, SMALL.dynamic_context_m_per_s
    assert s_hi <= d_lo
    static = (s >= s_lo) & (s < s_hi)
    dynamic = (s >= d_lo) & (s <= d_hi)
    assert np.all(static | dynamic)
    assert abs(dynamic.mean() - 0.5) < 0.03
    only_static = dataclasses.replace(SMALL, dynamic_fraction=0.0)
    assert np.all(only_static.draw_contexts(100, np.random.default_rng(1)) <= s_hi)


# --- feedback and queries ------------------------------------------------------------------


def test_feedback_answers_map_to_terms_and_cant_tell_carries_nothing() -> None:
    prefs = [
        Preference(1, 0, "a", "cid"),
        Preference(2, 1, "b", "bob"),
        Preference(3, 2, "equal", "cid"),
        Preference(3, 0, "cant_tell", "ann"),
    ]
    scores = [Score(0, 7.0, "ann"), Score(2, 3.0, "bob"), Score(3, 9.0, "ann")]
    fb, ids = to_feedback(4, scores, prefs)
    assert list(fb.preferred) == [1, 1] and list(fb.other) == [0, 2]
    assert list(fb.tie_a) == [3] and list(fb.tie_b) == [2]
    # the raters who scored first (the offsets are theirs), then the one who only compared
    assert ids == ["ann", "bob", "cid"] and list(fb.score_rater) == [0, 1, 0]
    assert list(fb.preference_rater) == [2, 1] and list(fb.tie_rater) == [2]
    assert (fb.n_raters, fb.n_answering_raters) == (2, 3)
    # dropping trial 1 removes every answer about it and renumbers the rest
    dropped, _ = to_feedback(4, scores, prefs, keep=[True, False, True, True])
    assert dropped.n_points == 3 and len(dropped.preferred) == 0
    assert list(dropped.score_index) == [0, 1, 2] and list(dropped.tie_a) == [2]
    with pytest.raises(ValueError, match="trial 9"):
        to_feedback(4, [Score(9, 5.0)], [])
    # an answer that carries nothing is still checked, and so is one about a dropped trial
    with pytest.raises(ValueError, match="trial 9"):
        to_feedback(4, [], [Preference(9, 0, "cant_tell")])
    with pytest.raises(ValueError, match="refers to trial 9"):  # unknown before "itself"
        to_feedback(4, [], [Preference(9, 9, "a")])
    for answer in ("cant_tell", "a"):
        with pytest.raises(ValueError, match="trial 2 with itself"):
            to_feedback(4, [], [Preference(2, 2, answer)], keep=[True, True, False, True])
    with pytest.raises(ValueError, match="answer must be one of"):
        Preference(1, 0, "maybe")


def test_query_choice_by_strategy() -> None:
    rng = np.random.default_rng(0)
    assert choose_queries(0, SMALL, rng) == QueryChoice([], True)
    assert choose_queries(5, SMALL, rng).partners == [4]
    random3 = dataclasses.replace(
        SMALL, query_strategy="random", comparisons_per_trial=3, score_every=2
    )
    choice = choose_queries(5, random3, rng)
    assert len(set(choice.partners)) == 3 and all(0 <= j < 5 for j in choice.partners)
    assert not choice.ask_score and choose_queries(6, random3, rng).ask_score
    nearest2 = dataclasses.replace(SMALL, query_strategy="nearest", comparisons_per_trial=2)
    contexts = [0.3, 1.1, 0.33, 0.9, 1.05, 0.31]
    assert choose_queries(5, nearest2, rng, contexts_m_per_s=contexts).partners == [0, 2]
    assert choose_queries(4, nearest2, rng, contexts_m_per_s=contexts).partners == [1, 3]
    with pytest.raises(ValueError, match="needs the trials' contexts"):
        choose_queries(3, nearest2, rng)
    info = dataclasses.replace(SMALL, query_strategy="information")
    # no fit yet (no feedback): nothing tells the trials apart, so the previous trial
    assert choose_queries(3, info, rng).partners == [2]
    study = _study(1, info)
    study.initial_trials()
    hyp = info.initial_hyperparameters(SPACE.n_params + 1)
    small_fit, _ = fit_reward(
        study.omega[:3], study.contexts[:3], [], [], hyp, SPACE
    )  # trials 0-2: trial 3 is not in it
    with pytest.raises(ValueError, match="needs a fit that includes trial 3"):
        choose_queries(3, info, rng, fit=small_fit)


def test_information_queries_run_in_the_study() -> None:
    study = _study(1, dataclasses.replace(SMALL, query_strategy="information"))
    study.initial_trials()
    assert all(p.a < p.b for p in study.preferences)  # A earlier, B new (the station's)
    assert len(study.preferences) == SMALL.n_initial_trials - 1


def test_eubo_queries_pick_the_partner_with_the_largest_expected_best_utility() -> None:
    config = dataclasses.replace(SMALL, query_strategy="eubo")
    study = _study(2, config)
    study.initial_trials()
    assert len(study.preferences) == config.n_initial_trials - 1
    new = study.n_trials - 1
    hyp = config.initial_hyperparameters(SPACE.n_params + 1)
    fit, _ = fit_reward(study.omega, study.contexts, study.scores, study.preferences, hyp, SPACE)
    mean, cov = fit.f_map, fit.posterior_covariance()
    eubo = [
        queries.pair_eubo(mean[new], mean[j], cov[new, new], cov[j, j], cov[new, j])
        for j in range(new)
    ]
    choice = choose_queries(new, config, np.random.default_rng(0), fit=fit)
    assert choice.partners == [int(np.argmax(eubo))]


def test_nearest_queries_in_the_study_pair_each_trial_with_its_closest_context() -> None:
    config = dataclasses.replace(SMALL, query_strategy="nearest")
    study = _study(1, config)
    study.initial_trials()
    s = study.contexts
    assert len(study.preferences) == config.n_initial_trials - 1
    for p in study.preferences:  # A: the earlier trial, B: the new one
        assert p.a < p.b
        assert abs(s[p.a] - s[p.b]) == pytest.approx(np.min(np.abs(s[: p.b] - s[p.b])))
    # closer than the paper's consecutive partners on average (contexts are drawn i.i.d.)
    near = np.mean([abs(s[p.a] - s[p.b]) for p in study.preferences])
    consecutive = np.mean(np.abs(np.diff(s)))
    assert near < 0.5 * consecutive


def test_held_hyperparameters_stay_put_and_a_lengthscale_prior_reaches_the_fit() -> None:
    study = _study(4)
    study.initial_trials()
    args = (study.omega, study.contexts, study.success > 0.5, study.scores, study.preferences)
    held_config = dataclasses.replace(
        SMALL, reward_hyperparameters="fixed", reward_lengthscale=3.0, reward_signal_std=1.0
    )
    held = refit(*args, None, study.policy, SPACE, held_config, np.random.default_rng(0))
    np.testing.assert_array_equal(held.hyp.lengthscales, np.full(SPACE.n_params + 1, 3.0))
    assert held.hyp.signal_std == 1.0 and held.success
    learned_config = dataclasses.replace(held_config, reward_hyperparameters="evidence")
    fitted = refit(*args, None, study.policy, SPACE, learned_config, np.random.default_rng(0))
    # the evidence fit starts at the held values, so it can only gain evidence
    assert fitted.log_evidence >= held.log_evidence - 1e-9
    assert not np.array_equal(fitted.hyp.lengthscales, held.hyp.lengthscales)
    per_input = dataclasses.replace(held_config, reward_lengthscales=(0.5, 2.0, 9.0))
    held3 = refit(*args, None, study.policy, SPACE, per_input, np.random.default_rng(0))
    np.testing.assert_array_equal(held3.hyp.lengthscales, [0.5, 2.0, 9.0])
    with pytest.raises(ValueError, match="2 values for 3 GP inputs"):
        dataclasses.replace(held_config, reward_lengthscales=(1.0, 2.0)).initial_hyperparameters(3)
    # a tight prior around 3 holds the fitted lengthscales near 3
    with pytest.raises(ValueError, match="lengthscale_prior needs reward_hyperparameters"):
        dataclasses.replace(held_config, lengthscale_prior=(3.0, 0.5)).validate()
    tight = dataclasses.replace(SMALL, lengthscale_prior=(3.0, 0.01))
    pulled = refit(*args, None, study.policy, SPACE, tight, np.random.default_rng(0))
    np.testing.assert_allclose(pulled.hyp.lengthscales, 3.0, rtol=0.1)


# --- refit ---------------------------------------------------------------------------------


def test_refit_respects_the_kl_bound_and_reports_latents() -> None:
    study = _study(3)
    study.initial_trials()
    before = study.policy
    result = study.refit()
    assert result.success, result.reason
    assert 0 < result.kl <= SMALL.kl_bound * 1.01
    assert 1 <= result.ess <= SMALL.n_artificial
    assert result.latent_mean.shape == result.latent_std.shape == (study.n_trials,)
    assert np.all(np.isfinite(result.latent_mean)) and np.all(result.latent_std > 0)
    # the latent reward (on the score scale) follows the true utility of the trials
    truth = np.array([o["u"] for o in study.outcomes])
    assert np.corrcoef(result.latent_mean, truth)[0, 1] > 0.5
    assert result.policy is not before
    # exploration floor: every marginal std stays at least the floor
    floor = SMALL.min_std(SPACE)
    assert np.all(np.sqrt(np.diag(result.policy.Sigma)) >= floor * (1 - 1e-9))
    # warm start: the next refit starts from these hyperparameters and stays finite
    again = refit(
        study.omega,
        study.contexts,
        study.success > 0.5,
        study.scores,
        study.preferences,
        result.hyp,
        result.policy,
        SPACE,
        SMALL,
        np.random.default_rng(0),
    )
    assert np.isfinite(again.log_evidence) and again.kl <= SMALL.kl_bound * 1.01


def test_refit_drops_failed_trials_only_when_asked() -> None:
    study = _study(4)
    study.initial_trials()
    ok = np.ones(study.n_trials, dtype=bool)
    ok[[2, 5]] = False
    cfg = dataclasses.replace(SMALL, drop_failed_trials=True)
    result = refit(
        study.omega,
        study.contexts,
        ok,
        study.scores,
        study.preferences,
        None,
        study.policy,
        SPACE,
        cfg,
        np.random.default_rng(0),
    )
    assert np.all(np.isnan(result.latent_mean[[2, 5]]))
    assert np.sum(np.isfinite(result.latent_mean)) == study.n_trials - 2
    with pytest.raises(ValueError, match="no feedback"):
        refit(
            study.omega,
            study.contexts,
            ok,
            [],
            [],
            None,
            study.policy,
            SPACE,
            SMALL,
            np.random.default_rng(0),
        )


def test_learning_improves_the_true_utility_on_the_analytic_task() -> None:
    """Over six seeds (one seed's gain varies from about 0 to 3): the mean gains clearly,
    nearly every seed gains, and in most seeds the learned mean moves the way the optimum
    does: softer stiffness and a firmer finger when fast."""
    gains, softer, firmer = [], [], []
    for seed in range(6):
        study = _study(seed)
        records = list(study.run(SMALL.n_initial_trials + 5 * SMALL.batch_size))
        assert [r.trials for r in records] == [12, 18, 24, 30, 36, 42]
        assert all(r.update_success for r in records[1:])
        gains.append(records[-1].true_utility - records[0].true_utility)
        static = np.array(records[-1].policy_mean_static)
        dynamic = np.array(records[-1].policy_mean_dynamic)
        softer.append(dynamic[0] < static[0])
        firmer.append(dynamic[1] > static[1])
    # the initial mean scores about 5.9 on this task; a working loop gains clearly
    assert np.mean(gains) > 1.0 and sum(g > 0 for g in gains) >= 5, gains
    assert sum(softer) >= 4 and sum(firmer) >= 4, (softer, firmer)


def test_an_oracle_update_weighs_the_scorers_rewards_not_the_model() -> None:
    study = _study(7)
    study.initial_trials()
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def prefers_low_stiffness(s: np.ndarray, omega: np.ndarray) -> np.ndarray:
        seen.append((s, omega))
        return -omega[:, 0] / 100.0  # the lower the stiffness, the better, whatever s is

    result = refit(
        study.omega,
        study.contexts,
        study.success > 0.5,
        study.scores,
        study.preferences,
        None,
        study.policy,
        SPACE,
        SMALL,
        np.random.default_rng(0),
        score_samples=prefers_low_stiffness,
    )
    ((s, omega),) = seen
    assert s.shape == (SMALL.n_artificial,) and omega.shape == (SMALL.n_artificial, 2)
    np.testing.assert_array_equal(result.artificial_rewards, -omega[:, 0] / 100.0)
    # the initial mean (275 N/m) is near the stand-in's static optimum: the model alone
    # would not push it down everywhere, the scorer does, at both ends of the contexts
    for c in (0.25, 1.1):
        mean = result.policy.mean(np.array([c]))[0]
        assert mean[0] < SPACE.initial_mean[0] - 20.0, (c, mean)
    with pytest.raises(ValueError, match="sample scorer must return"):
        refit(
            study.omega,
            study.contexts,
            study.success > 0.5,
            study.scores,
            study.preferences,
            None,
            study.policy,
            SPACE,
            SMALL,
            np.random.default_rng(0),
            score_samples=lambda s, w: np.zeros(3),
        )


def test_the_oracle_study_scores_simulated_samples_by_the_true_utility() -> None:
    study = HandoverStudy(
        SPACE, _analytic, seed=8, rater=RATER, config=SMALL, evaluation=EVAL, oracle=True
    )
    study.initial_trials()
    result = study.refit()
    # each artificial sample's reward is the stand-in's utility of ω held fixed at its
    # TRUE context (the oracle simulates it; the estimate does not move ω)
    x = (result.artificial_omega - SPACE.low) / (SPACE.high - SPACE.low)
    best = np.array([_best_normalised(c) for c in result.artificial_contexts])
    truth = np.maximum(1.0, 10.0 - 25.0 * np.sum((x - best) ** 2, axis=1))
    np.testing.assert_allclose(result.artificial_rewards, truth)
    fresh = HandoverStudy(
        SPACE, _analytic, seed=8, rater=RATER, config=SMALL, evaluation=EVAL, oracle=True
    )
    records = list(fresh.run(SMALL.n_initial_trials + 3 * SMALL.batch_size))
    assert records[-1].true_utility > records[0].true_utility + 1.0
    # each update reports how well the GP ranks the samples it did not weigh
    again = HandoverStudy(
        SPACE, _analytic, seed=8, rater=RATER, config=SMALL, evaluation=EVAL, oracle=True
    )
    again.initial_trials()
    record = again.update()
    last = again.last_refit
    assert last is not None
    model, _ = last.fit.predict(SPACE.gp_inputs(last.artificial_omega, last.artificial_contexts))
    np.testing.assert_allclose(last.model_rewards, model)
    ranks = [rankdata(v) for v in (model, last.artificial_rewards)]  # ties: mean rank
    assert record.model_rank_correlation == pytest.approx(np.corrcoef(*ranks)[0, 1])
    assert record.model_rank_correlation > 0.3  # the stand-in is easy to learn
    assert math.isnan(records[0].model_rank_correlation)  # the initial policy: no update
    plain = _study(8)
    list(plain.run(SMALL.n_initial_trials + SMALL.batch_size))
    assert math.isnan(plain.records[-1].model_rank_correlation)  # no truth to rank against


def test_same_seed_same_study_and_the_seed_matters() -> None:
    a, b, c = _study(5), _study(5), _study(6)
    for s in (a, b, c):
        list(s.run(SMALL.n_initial_trials + SMALL.batch_size))

    def comparable(study: HandoverStudy) -> str:  # JSON text: NaN equals NaN there
        return json.dumps(
            [
                {k: v for k, v in r.items() if k != "refit_seconds"}
                for r in study_records_as_dicts(study.records)
            ]
        )

    assert comparable(a) == comparable(b)
    np.testing.assert_array_equal(a.omega, b.omega)
    assert a.preferences == b.preferences and a.scores == b.scores
    assert not np.array_equal(a.omega, c.omega)


# --- configuration -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("n_initial_trials", 1),
        ("batch_size", 0),
        ("kl_bound", 0.0),
        ("kl_bound", float("nan")),
        ("n_artificial", 1),
        ("score_model", "poisson"),
        ("query_strategy", "psychic"),
        ("min_std_fraction", -0.1),
        ("restarts", -1),
        ("dynamic_fraction", 1.5),
        ("static_context_m_per_s", (0.4, 0.2)),
        ("rater_offset_std", 0.0),
        ("score_every", 0),
        ("comparisons_per_trial", 2.5),
        ("reward_hyperparameters", True),
        ("reward_hyperparameters", "learned"),
        ("reward_signal_std", 0.0),
        ("reward_lengthscale", float("nan")),
        ("lengthscale_prior", (0.0, 1.0)),
        ("lengthscale_prior", (1.0, float("inf"))),
        ("lengthscale_prior", (1.0, 2.0, 3.0)),
        ("reward_lengthscales", (1.0, -2.0)),
        ("reward_lengthscales", ()),
        ("reward_lengthscales", 2.0),
        ("reward_lengthscales", (True, 1.0)),
    ],
)
def test_bad_config_names_the_field(field: str, value: Any) -> None:
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(ProtocolConfig(), **{field: value}).validate()


def test_paper_defaults_and_bad_parameter_spaces() -> None:
    cfg = ProtocolConfig().validate()
    assert (cfg.n_initial_trials, cfg.batch_size, cfg.kl_bound, cfg.n_artificial) == (
        40,
        10,
        0.5,
        500,
    )
    with pytest.raises(ValueError, match="initial_mean must lie inside"):
        dataclasses.replace(SPACE, initial_mean=np.array([600.0, 1.0]))
    with pytest.raises(ValueError, match="low must be below high"):
        dataclasses.replace(SPACE, low=np.array([50.0, 6.0]))
    with pytest.raises(ValueError, match="high must be 2 finite"):
        dataclasses.replace(SPACE, high=np.array([1.0, 2.0, 3.0]))
