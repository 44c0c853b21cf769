"""The authors' toy-task study loop (FIELD-NOTES §2 protocol) and its benchmark, kept short.

Every threshold below is a property of the protocol (the initial policy scores about −4.2 on
the dense evaluation; learning must beat it clearly), not a number read off our own output.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from app.learning import toy_cannon as tc
from app.learning import toy_study as ts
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
        ("random3+abs5+floor2eps1.5", sum(min(3, i) for i in range(40)), 8),
        ("random3+floor2eps1.5", sum(min(3, i) for i in range(40)), 0),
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


def test_every_known_setting_parses() -> None:
    for name in ts.SETTINGS:
        design = ts.parse_setting(name)
        assert design.name == name
        assert design.oracle == (name == "oracle")


@pytest.mark.parametrize(
    ("name", "base", "floor", "epsilon"),
    [
        ("random3+abs5+floor2", "random3+abs5", 2.0, None),
        ("random3+abs5+floor2eps1.5", "random3+abs5", 2.0, 1.5),
        ("info+abs5+floor2eps1.5", "info+abs5", 2.0, 1.5),
        ("random3+floor2eps1.5", "random3", 2.0, 1.5),
    ],
)
def test_policy_update_suffixes_change_only_the_update(
    name: str, base: str, floor: float, epsilon: float | None
) -> None:
    design, plain = ts.parse_setting(name), ts.parse_setting(base)
    assert (design.preference, design.score_every) == (plain.preference, plain.score_every)
    assert design.stream_key == base
    # the floor is twice the cannon's 1° angle noise
    assert design.min_std_rad == pytest.approx(floor * tc.ANGLE_NOISE_STD_RAD)
    assert design.epsilon == epsilon
    study = ts.ToyStudy(name, 3)
    assert study.min_std_rad == pytest.approx(floor * math.pi / 180.0)
    assert study.epsilon == (epsilon if epsilon is not None else study.config.epsilon)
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
        assert study.design.stream_key == name
        assert study.min_std_rad == study.config.min_std_rad == 0.01
        assert study.epsilon == study.config.epsilon == 0.75


def test_wide_kl_update_meets_its_bound_and_the_floor() -> None:
    study = ts.ToyStudy("random3+abs5+floor2eps1.5", 1)
    study.initial_trials()
    for _ in range(4):
        study.fit_reward_model()
        result = study.improve_policy()
        assert result.success
        # the dual's KL constraint is active at ε = 1.5 (within the solver's slack)
        assert result.kl == pytest.approx(ts.WIDE_EPSILON, rel=1e-2)
        std = math.sqrt(float(study.policy.Sigma[0, 0]))
        assert std >= ts.EXPLORATION_FLOOR_RAD * (1.0 - 1e-9)
        study.run_trials(study.config.schedule.update_contexts(study._rng["trials"]))


# --- 6. the benchmark ----------------------------------------------------------------------


def test_benchmark_returns_the_documented_dict_and_table() -> None:
    result = run_benchmark(["oracle", "consecutive+abs5"], seeds=1, workers=2, max_updates=1)
    json.dumps(result)  # JSON-able
    names = [s["name"] for s in result["settings"]]
    assert names == ["oracle", "consecutive+abs5"]
    for s in result["settings"]:
        assert {"name", "evaluations", "mean", "std", "dense_mean", "dense_std", "curve_mean",
                "per_seed", "paper"} <= set(s)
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
