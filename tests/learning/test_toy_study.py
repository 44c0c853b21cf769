"""The authors' toy-task study loop (docs/sources.md) and its benchmark, kept short.

Every threshold below is a property of the protocol (the initial policy scores about −4.2 on
the dense evaluation; learning must beat it clearly), not a number read off our own output.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest

from app.learning import creps, kernels
from app.learning import toy_cannon as tc
from app.learning import toy_settings as tset
from app.learning import toy_study as ts
from app.learning.reward import (
    LaplaceFit,
    authors_preference_noise_start,
    fit_map,
    joint_posterior_sample,
)
from bench.toy_cannon import PAPER_RESULTS, format_table, run_benchmark

INITIAL_DENSE = tc.evaluate_dense(tc.INITIAL_A_RAD, tc.INITIAL_A_SLOPE_RAD_PER_UNIT)


def _comparable(result: ts.StudyResult) -> dict[str, object]:
    """Everything of a result but its timings."""
    fields = dataclasses.asdict(result)
    fields.pop("seconds")
    fields.pop("phase_seconds")
    return fields


# --- 1. reproducibility --------------------------------------------------------------------


def test_same_setting_and_seed_give_identical_runs() -> None:
    first = ts.run("random1+abs5", 3, max_updates=2)
    second = ts.run("random1+abs5", 3, max_updates=2)
    assert _comparable(first) == _comparable(second)
    assert first.evaluations == [40, 45, 50]
    other_seed = ts.run("random1+abs5", 4, max_updates=2)
    assert other_seed.authors_reward != first.authors_reward  # the seed does matter


def test_streams_depend_on_setting_and_seed_only() -> None:
    a = ts.ToyStudy("random1+abs5", 5)
    b = ts.ToyStudy("random1+abs5", 5)
    c = ts.ToyStudy("random3+abs5", 5)
    a.initial_trials()
    b.initial_trials()
    c.initial_trials()
    np.testing.assert_array_equal(a.rewards, b.rewards)
    assert not np.array_equal(a.contexts, c.contexts)
    # the evaluation contexts are fixed per seed and shared by every setting
    np.testing.assert_array_equal(a.eval_contexts, c.eval_contexts)
    assert a.eval_contexts.shape == (30,)
    assert np.all((a.eval_contexts >= 2.0) & (a.eval_contexts <= 10.0))


# --- 2./3. learning ------------------------------------------------------------------------


def test_oracle_learns_clearly() -> None:
    result = ts.run("oracle", 0, max_updates=12)
    assert result.dense_reward[0] == pytest.approx(INITIAL_DENSE)
    assert abs(INITIAL_DENSE + 4.2) < 0.05
    assert result.dense_reward[-1] > INITIAL_DENSE + 2.5
    assert result.authors_reward[-1] > result.authors_reward[0] + 2.0
    assert result.n_failed_updates == 0


def test_consecutive_with_scores_learns() -> None:
    result = ts.run("consecutive+abs5", 0, max_updates=6)
    assert result.evaluations == list(range(40, 71, 5))
    assert result.dense_reward[-1] > INITIAL_DENSE + 1.0


# --- 4. feedback counts --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("setting", "preferences", "scores"),
    [
        ("consecutive", 39, 0),
        ("random1", 39, 0),
        ("random3", sum(min(3, i) for i in range(40)), 0),  # 3 per trial where possible
        ("consecutive+abs5", 39, 8),
        ("random3+abs5", sum(min(3, i) for i in range(40)), 8),
        ("info+abs5", 39, 8),
        ("random3+abs5+ours+floor2eps1.5", sum(min(3, i) for i in range(40)), 8),
        ("random3+ours+floor2eps1.5", sum(min(3, i) for i in range(40)), 0),
        ("consecutive+abs5+ours", 39, 8),
        ("abs-only-1", 0, 40),
        ("abs-only-3", 0, 14),  # trials 0, 3, ..., 39
        ("abs-only-5", 0, 8),
        ("oracle", 0, 0),
    ],
)
def test_feedback_counts_after_the_initial_trials(
    setting: str, preferences: int, scores: int
) -> None:
    study = ts.ToyStudy(setting, 1)
    study.initial_trials()
    assert study.n_trials == 40
    assert (study.n_preferences, study.n_scores) == (preferences, scores)
    assert study.evaluations == [40]
    fb = study.feedback()
    pairs = list(zip(fb.preferred.tolist(), fb.other.tolist(), strict=True))
    # every comparison involves the newest trial of its time and an earlier one
    assert all(a != b for a, b in pairs)
    if setting.startswith("consecutive"):
        assert sorted(tuple(sorted(p)) for p in pairs) == [(i - 1, i) for i in range(1, 40)]
    if setting.startswith("random3"):
        per_trial: dict[int, set[int]] = {}
        for a, b in pairs:
            new, old = max(a, b), min(a, b)
            per_trial.setdefault(new, set()).add(old)
        assert all(len(v) == min(3, k) for k, v in per_trial.items())  # distinct partners


def test_feedback_continues_by_the_design_during_updates() -> None:
    study = ts.ToyStudy("consecutive+abs5", 2)
    study.initial_trials()
    study.update()
    assert study.n_trials == 45
    assert study.n_preferences == 44
    assert study.n_scores == 9  # trial 40 is the only multiple of 5 among 40..44
    assert study.evaluations == [40, 45]


def test_preferences_follow_the_noisy_true_rewards() -> None:
    study = ts.ToyStudy("random3", 0)
    study.initial_trials()
    fb = study.feedback()
    gap = study.rewards[fb.preferred] - study.rewards[fb.other]
    # comparison noise is 0.1 per trial: a gap beyond 0.6 (> 4 sd of the difference) never flips
    assert np.all(gap > -0.6)
    assert np.mean(gap > 0) > 0.9


def test_scores_are_the_noisy_reward_on_the_authors_scale() -> None:
    study = ts.ToyStudy("abs-only-1", 0)
    study.initial_trials()
    fb = study.feedback()
    resid = fb.score_value - (study.rewards[fb.score_index] + tc.AUTHORS_REWARD_OFFSET)
    assert np.std(resid) == pytest.approx(0.1, rel=0.35)
    assert abs(np.mean(resid)) < 0.1


# --- 5. setting names ----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["bogus", "consecutive+abs4", "abs-only-2", ""])
def test_unknown_setting_names_raise(name: str) -> None:
    with pytest.raises(ValueError, match=r"known settings: .*consecutive\+abs5"):
        ts.run(name, 0, max_updates=0)
    with pytest.raises(ValueError):
        run_benchmark([name], seeds=1, workers=1, max_updates=0)


def test_every_known_setting_is_its_row() -> None:
    for name in tset.SETTINGS:
        setting = tset.toy_setting(name)
        assert setting.name == name
        assert tset.toy_setting(setting) is setting
        assert setting.oracle == (name == "oracle")
        assert setting.stream_key in tset.TOY_SETTINGS


@pytest.mark.parametrize(
    ("name", "base", "floor", "kl_bound"),
    [
        ("random3+abs5+ours+floor2", "random3+abs5+ours", 2.0, None),
        ("random3+abs5+ours+floor2eps1.5", "random3+abs5+ours", 2.0, 1.5),
        ("info+abs5+ours+floor2eps1.5", "info+abs5+ours", 2.0, 1.5),
        ("random3+ours+floor2eps1.5", "random3+ours", 2.0, 1.5),
    ],
)
def test_policy_update_suffixes_change_only_the_update(
    name: str, base: str, floor: float, kl_bound: float | None
) -> None:
    design, plain = tset.toy_setting(name), tset.toy_setting(base)
    query = ("query_strategy", "comparisons_per_trial", "score_every")
    assert [getattr(design, q) for q in query] == [getattr(plain, q) for q in query]
    assert design.reward_model == plain.reward_model == "ours"
    assert design.stream_key == plain.stream_key == base.removesuffix("+ours")
    # the floor is twice the cannon's 1° angle noise
    assert design.min_std_rad == pytest.approx(floor * tc.ANGLE_NOISE_STD_RAD)
    assert design.kl_bound == kl_bound
    study = ts.ToyStudy(name, 3)
    assert study.min_std_rad == pytest.approx(floor * math.pi / 180.0)
    assert study.kl_bound == (kl_bound if kl_bound is not None else study.config.kl_bound)
    # same random streams as the base setting: identical initial trials and feedback
    other = ts.ToyStudy(base, 3)
    study.initial_trials()
    other.initial_trials()
    np.testing.assert_array_equal(study.rewards, other.rewards)
    np.testing.assert_array_equal(study.feedback().preferred, other.feedback().preferred)
    assert study.authors_reward == other.authors_reward


def test_the_paper_settings_keep_the_protocol_update() -> None:
    for name in [*PAPER_RESULTS, "oracle", "info+abs5"]:
        study = ts.ToyStudy(name, 0)
        assert study.setting.stream_key == name
        assert study.min_std_rad == study.config.min_std_rad == 0.01
        assert study.kl_bound == study.config.kl_bound == 0.75


def test_wide_kl_update_meets_its_bound_and_the_floor() -> None:
    study = ts.ToyStudy("random3+abs5+ours+floor2eps1.5", 1)
    study.initial_trials()
    for _ in range(4):
        study.fit_reward_model()
        result = study.improve_policy()
        assert result.success
        # the dual's KL constraint is active at ε = 1.5 (within the solver's slack)
        assert result.kl == pytest.approx(tset.WIDE_KL_BOUND, rel=1e-2)
        std = math.sqrt(float(study.policy.Sigma[0, 0]))
        assert std >= tset.EXPLORATION_FLOOR_RAD * (1.0 - 1e-9)
        study.run_trials(study.config.schedule.update_contexts(study._rng["trials"]))


# --- 6. the benchmark ----------------------------------------------------------------------


def test_benchmark_returns_the_documented_dict_and_table() -> None:
    result = run_benchmark(["oracle", "consecutive+abs5"], seeds=1, workers=2, max_updates=1)
    json.dumps(result)  # JSON-able
    names = [s["name"] for s in result["settings"]]
    assert names == ["oracle", "consecutive+abs5"]
    for s in result["settings"]:
        assert {
            "name",
            "evaluations",
            "mean",
            "std",
            "dense_mean",
            "dense_std",
            "curve_mean",
            "per_seed",
            "paper",
        } <= set(s)
        assert s["evaluations"] == [40, 45]
        assert len(s["curve_mean"]) == 2
        (seed,) = s["per_seed"]
        assert {"seed", "a", "A", "authors", "dense", "failed_updates"} <= set(seed)
        assert s["mean"] == pytest.approx(seed["authors"])
        assert s["std"] == 0.0
        assert all(math.isfinite(v) for v in (seed["a"], seed["A"], s["dense_mean"]))
    oracle, cons = result["settings"]
    assert oracle["paper"] is None
    assert cons["paper"] == {"mean": -0.48, "std": 0.20}
    # the pool changes nothing: the same job in this process gives the same numbers
    alone = ts.run("consecutive+abs5", 0, max_updates=1)
    assert cons["per_seed"][0]["authors"] == alone.authors_reward[-1]
    assert cons["per_seed"][0]["a"] == alone.final_a

    table = format_table(result)
    assert "oracle" in table and "consecutive+abs5" in table
    mean, std = PAPER_RESULTS["consecutive+abs5"]
    assert f"{mean:.2f} ± {std:.2f}" in table


def test_first_reaching_the_target() -> None:
    from bench.toy_cannon import TARGET_REWARD, first_reaching

    assert PAPER_RESULTS["consecutive+abs5"][0] == TARGET_REWARD
    evals = [40, 45, 50, 55]
    assert first_reaching(evals, [-4.0, -0.5, -0.48, -0.3]) == 50  # "at least", inclusive
    assert first_reaching(evals, [-4.0, -0.3, -0.6, -0.3]) == 45  # the first time, not the last
    assert first_reaching(evals, [-4.0, -1.0, -0.6, -0.49]) is None


# --- 7. the authors' reward model (σ_p learned, one joint posterior sample) and ours --------


def _small_fit() -> tuple[ts.ToyStudy, LaplaceFit]:
    """The MAP after the 40 initial trials of random3+abs5, at the starting hyperparameters."""
    study = ts.ToyStudy("random3+abs5", 0)
    study.initial_trials()
    fit = fit_map(study.gp_inputs(study.omega, study.contexts), study.feedback(), study.hyp)
    return study, fit


def _reference_moments(fit: LaplaceFit, x_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of f* written out from the model, not from predict_joint:
    f* | f ~ N(K*ᵀK⁻¹f, K** − K*ᵀK⁻¹K*) and f ~ N(f̂, Σ), Σ the Laplace covariance, so
    E f* = K*ᵀK⁻¹f̂ and Cov f* = K** − K*ᵀK⁻¹K* + K*ᵀK⁻¹ Σ K⁻¹K*."""
    hyp = fit.hyp
    k_star = kernels.se_ard(fit.x, x_new, hyp.signal_std, hyp.lengthscales)
    k_ss = kernels.se_ard(x_new, x_new, hyp.signal_std, hyp.lengthscales)
    a = np.linalg.solve(fit.k, k_star)  # K⁻¹K*
    return a.T @ fit.f_map, k_ss - k_star.T @ a + a.T @ fit.posterior_covariance() @ a


# Normalised (ω, s): two copies of one point, a close neighbour, a point far from every trial
# (ω near 1°, where the initial policy never shoots) and one among the trials.
X_NEW = np.array([[0.5, 0.5], [0.5, 0.5], [0.52, 0.47], [0.03, 0.9], [0.5, 0.2]])


def test_joint_predictive_moments_are_the_laplace_posterior_at_new_points() -> None:
    _, fit = _small_fit()
    mean, cov = fit.predict_joint(X_NEW)
    ref_mean, ref_cov = _reference_moments(fit, X_NEW)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    np.testing.assert_allclose(cov, ref_cov, atol=1e-6)
    # the pointwise prediction is its diagonal
    point_mean, point_var = fit.predict(X_NEW)
    np.testing.assert_allclose(mean, point_mean, atol=1e-12)
    np.testing.assert_allclose(np.diag(cov), point_var, atol=1e-10)
    # the test points are informative: correlated neighbours, one point hardly constrained
    assert cov[0, 2] > 0.5 * math.sqrt(cov[0, 0] * cov[2, 2])
    assert cov[3, 3] > 10.0 * cov[0, 0]


@pytest.mark.parametrize("jitter_steps", [6, 0])  # Cholesky with jitter; eigen fallback
def test_joint_posterior_sample_has_the_predictive_mean_and_covariance(jitter_steps: int) -> None:
    _, fit = _small_fit()
    ref_mean, ref_cov = _reference_moments(fit, X_NEW)
    rng = np.random.default_rng(7)
    n = 4000
    draws = np.array(
        [joint_posterior_sample(fit, X_NEW, rng, max_jitter_steps=jitter_steps) for _ in range(n)]
    )
    sd = np.sqrt(np.diag(ref_cov) + fit.hyp.jitter)
    assert np.all(np.abs(draws.mean(axis=0) - ref_mean) < 5.0 * sd / math.sqrt(n))
    emp = np.cov(draws, rowvar=False)
    # standard error of a sample covariance entry: √((σ_ii σ_jj + σ_ij²) / n)
    se = np.sqrt((np.outer(sd**2, sd**2) + ref_cov**2) / n)
    assert np.all(np.abs(emp - ref_cov) < 5.0 * se + 2.0 * fit.hyp.jitter)
    # jointly drawn: the two copies of one point agree to the jitter, though each varies
    assert np.max(np.abs(draws[:, 0] - draws[:, 1])) < 0.1
    assert np.std(draws[:, 0]) > 0.05


def test_joint_posterior_sample_is_seeded() -> None:
    _, fit = _small_fit()
    first = joint_posterior_sample(fit, X_NEW, np.random.default_rng(3))
    again = joint_posterior_sample(fit, X_NEW, np.random.default_rng(3))
    other = joint_posterior_sample(fit, X_NEW, np.random.default_rng(4))
    np.testing.assert_array_equal(first, again)
    assert not np.allclose(first, other)


def test_authors_preference_noise_start() -> None:
    # quartiles by MATLAB's rule on 1..8: positions (k − ½)/8 -> q25 = 2.5, q75 = 6.5
    assert authors_preference_noise_start(np.arange(1.0, 9.0)) == pytest.approx(
        4.0 / math.sqrt(2.0)
    )
    assert authors_preference_noise_start([]) == 2.0  # no scores: the authors' 2
    assert authors_preference_noise_start([3.0, 3.0]) == 2.0  # no spread


@pytest.mark.parametrize("truth", [0.3, 3.0])
def test_preference_noise_is_learned_towards_the_simulated_noise(truth: float) -> None:
    """σ_p starts at the authors' value (about 1.35 here) and the evidence moves it towards
    the comparison noise the feedback was simulated with, below or above the start."""
    config = ts.StudyConfig(comparison_noise_std=truth)
    study = ts.ToyStudy("random3+abs5", 1, config)
    study.initial_trials()
    start = authors_preference_noise_start(study.feedback().score_value)
    assert 0.6 < start < 2.0  # between the two truths, so each must move its own way
    study.fit_reward_model()
    learned = study.hyp.preference_noise_std
    assert abs(math.log(learned / truth)) < 0.5 * abs(math.log(start / truth))
    assert (learned - start) * (truth - start) > 0


def _captured_update_rewards(
    setting: str, monkeypatch: pytest.MonkeyPatch
) -> tuple[ts.ToyStudy, np.ndarray, np.ndarray, np.ndarray]:
    """One fit and one policy update; the rewards C-REPS got and the posterior mean and
    variance at the same artificial samples."""
    seen: dict[str, np.ndarray] = {}
    update = creps.update

    def spy(
        policy: creps.LinearGaussianPolicy,
        s: np.ndarray,
        omega: np.ndarray,
        rewards: np.ndarray,
        **kwargs: Any,
    ) -> creps.UpdateResult:
        seen.update(s=s, omega=omega[:, 0], rewards=rewards)
        return update(policy, s, omega, rewards, **kwargs)

    monkeypatch.setattr(creps, "update", spy)
    study = ts.ToyStudy(setting, 2)
    study.initial_trials()
    study.fit_reward_model()
    study.improve_policy()
    assert study.fit is not None
    mean, var = study.fit.predict(study.gp_inputs(seen["omega"], seen["s"]))
    return study, seen["rewards"], mean, var


@pytest.mark.parametrize("name", tset.PAPER_SETTINGS)
def test_paper_names_are_the_authors_model_and_ours_are_named(name: str) -> None:
    paper, ours = tset.toy_setting(name), tset.toy_setting(name + "+ours")
    assert paper.learn_preference_noise and paper.posterior_sample
    assert (paper.reward_model, ours.reward_model) == ("authors", "ours")
    assert not ours.learn_preference_noise and not ours.posterior_sample
    query = ("query_strategy", "comparisons_per_trial", "score_every")
    assert [getattr(ours, q) for q in query] == [getattr(paper, q) for q in query]
    assert ours.stream_key == paper.stream_key == name
    assert name in PAPER_RESULTS and name + "+ours" not in PAPER_RESULTS


def test_the_paper_row_learns_sigma_p_and_scores_with_a_posterior_sample(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    study, rewards, mean, var = _captured_update_rewards("consecutive+abs5", monkeypatch)
    assert study.hyp.preference_noise_std != study.config.preference_noise_std
    assert not np.allclose(rewards, mean)
    assert np.all(np.abs(rewards - mean) < 6.0 * np.sqrt(var + study.hyp.jitter))


def test_the_ours_row_keeps_sigma_p_and_scores_with_the_posterior_mean(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    study, rewards, mean, _ = _captured_update_rewards("consecutive+abs5+ours", monkeypatch)
    assert study.hyp.preference_noise_std == study.config.preference_noise_std == 0.1
    np.testing.assert_array_equal(rewards, mean)


def test_a_setting_of_ones_own_runs_a_strategy_the_table_never_had() -> None:
    """A setting is data: a row not in the table, with the protocol's "nearest" strategy
    (which no toy setting names), compares each new trial with the earlier trial of the
    closest context and draws the trials of the setting whose streams it names."""
    mine = tset.ToySetting("nearest+abs5", "nearest", 5, streams_of="consecutive+abs5")
    study = ts.ToyStudy(mine, 4)
    study.initial_trials()
    reference = ts.ToyStudy("consecutive+abs5", 4)
    reference.initial_trials()
    np.testing.assert_array_equal(study.contexts, reference.contexts)
    np.testing.assert_array_equal(study.rewards, reference.rewards)
    s = study.contexts
    pairs = [
        frozenset(p) for p in zip(study.feedback().preferred, study.feedback().other, strict=True)
    ]
    nearest = [frozenset((i, int(np.argmin(np.abs(s[:i] - s[i]))))) for i in range(1, len(s))]
    assert pairs == nearest
    assert pairs != [frozenset((i, i - 1)) for i in range(1, len(s))]
    np.testing.assert_array_equal(study.feedback().score_index, np.arange(0, len(s), 5))
