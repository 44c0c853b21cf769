"""Agreement among raters (app/learning/agreement.py) on worked examples."""

from __future__ import annotations

import math

import pytest

from app.learning.agreement import (
    RatedComparison,
    RatedScore,
    RaterAgreement,
    SelfConsistency,
    comparison_agreement,
    pair_outcome,
    rater_agreement,
    rater_flags,
    score_alpha,
    self_consistency,
)

# Krippendorff (2011), "Computing Krippendorff's Alpha-Reliability", the example with
# missing values: 4 observers, 12 units, values 1-5 (None: not coded). The paper gives
# α = 0.743 nominal, 0.815 ordinal, 0.849 interval.
KRIPPENDORFF_2011 = {
    "A": [1, 2, 3, 3, 2, 1, 4, 1, 2, None, None, None],
    "B": [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, None, 3],
    "C": [None, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, None],
    "D": [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, None],
}


def _scores(table: dict[str, list[int | None]]) -> list[RatedScore]:
    return [
        RatedScore(rater, trial, float(value))
        for rater, values in table.items()
        for trial, value in enumerate(values)
        if value is not None
    ]


def test_score_alpha_is_krippendorffs_ordinal_alpha_of_the_worked_example() -> None:
    result = score_alpha(_scores(KRIPPENDORFF_2011))
    assert result.alpha == pytest.approx(0.815, abs=5e-4)
    # unit 12 has a single value and is not pairable: 11 units, 40 values
    assert (result.n_trials, result.n_scores) == (11, 40)


def test_score_alpha_is_one_when_raters_agree_and_below_zero_when_they_reverse() -> None:
    same = {"x": [2, 5, 9, 7], "y": [2, 5, 9, 7]}
    assert score_alpha(_scores(same)).alpha == pytest.approx(1.0)
    reversed_ = {"x": [1, 4, 7, 10], "y": [10, 7, 4, 1]}
    assert score_alpha(_scores(reversed_)).alpha < 0.0


def test_score_alpha_is_undefined_without_two_raters_or_without_variation() -> None:
    assert math.isnan(score_alpha(_scores({"x": [3, 4, 5]})).alpha)
    assert math.isnan(score_alpha(_scores({"x": [6, 6], "y": [6, 6]})).alpha)
    with pytest.raises(ValueError, match=r"1\.0-10\.0"):
        score_alpha([RatedScore("x", 0, 11.0)])


def test_a_pair_shown_in_either_order_gives_the_same_outcome() -> None:
    assert pair_outcome(RatedComparison("x", 1, 2, "a")) == ((1, 2), -1)
    assert pair_outcome(RatedComparison("y", 2, 1, "b")) == ((1, 2), -1)
    assert pair_outcome(RatedComparison("y", 2, 1, "a")) == ((1, 2), 1)
    assert pair_outcome(RatedComparison("z", 2, 1, "equal")) == ((1, 2), 0)
    assert pair_outcome(RatedComparison("z", 2, 1, "cant_tell")) is None
    with pytest.raises(ValueError, match="answer must be"):
        pair_outcome(RatedComparison("z", 2, 1, "left"))
    with pytest.raises(ValueError, match="with itself"):
        pair_outcome(RatedComparison("z", 2, 2, "a"))


def test_comparison_agreement_of_a_worked_example() -> None:
    """Pair {1, 2}: trial 1 twice (once shown second), "equal" once: 2 of 6 ordered pairs of
    answers agree. Pair {3, 4}: one for each trial: 0 of 2. Pair {5, 6} has one rater and
    pair {7, 8} one informative answer: left out. P_o = 2 / 8.

    α (nominal) by hand: the coincidences are o(-1,-1) = 1, o(-1,0) = o(0,-1) = 1 from the
    first pair and o(-1,1) = o(1,-1) = 1 from the second; n_-1 = 3, n_0 = n_1 = 1, n = 5;
    α = 1 − (n − 1) Σ_{c≠k} o_ck / Σ_{c≠k} n_c n_k = 1 − 4 · 4 / (25 − 11) = −1/7."""
    answers = [
        RatedComparison("x", 1, 2, "a"),
        RatedComparison("y", 2, 1, "b"),
        RatedComparison("z", 1, 2, "equal"),
        RatedComparison("x", 3, 4, "b"),
        RatedComparison("y", 4, 3, "b"),
        RatedComparison("x", 5, 6, "a"),
        RatedComparison("x", 7, 8, "cant_tell"),
        RatedComparison("y", 7, 8, "a"),
    ]
    result = comparison_agreement(answers)
    assert (result.n_pairs, result.n_answers) == (2, 5)
    assert result.observed == pytest.approx(0.25)
    assert result.alpha == pytest.approx(-1.0 / 7.0)


def test_a_raters_later_answer_about_a_pair_replaces_its_earlier_one() -> None:
    answers = [
        RatedComparison("x", 1, 2, "a"),
        RatedComparison("x", 1, 2, "b"),
        RatedComparison("y", 1, 2, "b"),
    ]
    assert comparison_agreement(answers).observed == pytest.approx(1.0)


def test_each_rater_against_the_others_consensus() -> None:
    """Comparisons: r3 is the odd one out. On pair 1 all agree; on pair 2 r3 differs from
    r1 and r2, whose own consensus (one for, one against) is split and left out; on pair 3
    likewise. So r1 and r2 match on 1 of 1 pairs with a consensus, r3 on 1 of 3.

    Scores: r2 = r1 + 1 (same order); r3 another order. r2 against the mean of r1 and r3 on
    trials 1-4, (3.5, 6.5, 3.5, 7): mean |diff| (0.5 + 1.5 + 3.5 + 2) / 4 = 1.875; Spearman
    ranks (1, 2, 3, 4) and (1.5, 3, 1.5, 4): ρ = 3 / √(5 · 4.5)."""
    comparisons = [
        RatedComparison("r1", 1, 2, "a"),
        RatedComparison("r2", 1, 2, "a"),
        RatedComparison("r3", 2, 1, "b"),
        RatedComparison("r1", 3, 4, "b"),
        RatedComparison("r2", 4, 3, "a"),
        RatedComparison("r3", 3, 4, "a"),
        RatedComparison("r1", 5, 6, "equal"),
        RatedComparison("r2", 5, 6, "equal"),
        RatedComparison("r3", 5, 6, "b"),
    ]
    scores = _scores({"r1": [2, 4, 6, 8], "r2": [3, 5, 7, 9], "r3": [5, 9, 1, 6]})
    by_rater = {r.rater: r for r in rater_agreement(scores, comparisons)}
    assert [(by_rater[r].n_comparisons, by_rater[r].comparison_match) for r in ("r1", "r2")] == [
        (1, 1.0),
        (1, 1.0),
    ]
    assert by_rater["r3"].n_comparisons == 3
    assert by_rater["r3"].comparison_match == pytest.approx(1.0 / 3.0)
    r2 = by_rater["r2"]
    assert r2.n_scores == 4
    assert r2.score_mean_abs_diff == pytest.approx(1.875)
    assert r2.score_rank_correlation == pytest.approx(3.0 / math.sqrt(5.0 * 4.5))


def test_a_rater_alone_has_no_consensus_to_meet() -> None:
    only = rater_agreement([RatedScore("x", 1, 5.0)], [RatedComparison("x", 1, 2, "a")])
    assert len(only) == 1 and only[0].n_comparisons == 0 and only[0].n_scores == 0
    assert math.isnan(only[0].comparison_match) and math.isnan(only[0].score_mean_abs_diff)


def _agreeing(n: int, match: float) -> RaterAgreement:
    return RaterAgreement("x", n, match, 0, math.nan, math.nan)


def test_a_rater_is_flagged_when_its_comparisons_match_the_others_no_better_than_chance() -> None:
    """One-sided binomial tests against 1/2: 20 of 40 matches, p = P(X ≥ 20) = 0.56, is
    chance; 30 of 40, p = 0.0011, is not; 10 of 19 is too few to judge."""
    (reason,) = rater_flags(_agreeing(40, 0.5))
    assert "20 of 40" in reason and "p = 0.56" in reason
    assert rater_flags(_agreeing(40, 0.75)) == []
    assert rater_flags(_agreeing(19, 10 / 19)) == []


def test_a_rater_is_flagged_when_the_reward_model_fits_it_a_large_noise() -> None:
    (reason,) = rater_flags(_agreeing(5, 1.0), noise_scale=3.2)
    assert reason == "the reward model fits it 3.2 times the others' noise (its answers weigh less)"
    assert rater_flags(_agreeing(5, 1.0), noise_scale=2.9) == []


def test_with_a_noise_scale_per_kind_the_flag_names_the_careless_kind() -> None:
    (reason,) = rater_flags(_agreeing(5, 1.0), noise_scale=0.8, score_noise_scale=4.5)
    assert reason.startswith("the reward model fits its scores 4.5 times the others' noise")
    (reason,) = rater_flags(_agreeing(5, 1.0), noise_scale=3.5, score_noise_scale=1.0)
    assert "its comparisons 3.5 times" in reason
    both = rater_flags(_agreeing(5, 1.0), noise_scale=3.0, score_noise_scale=3.0)
    assert len(both) == 2
    assert rater_flags(_agreeing(5, 1.0), noise_scale=2.9, score_noise_scale=2.9) == []


def test_self_consistency_of_repeats_worked_by_hand() -> None:
    """Scores (first, repeat) = (1,1), (1,1), (2,2), (2,1): the coincidence matrix has
    o_11 = 4, o_22 = 2, o_12 = o_21 = 1, so n_1 = 5, n_2 = 3, n = 8; D_o = 2/8 and
    D_e = 2 n_1 n_2 / (n (n − 1)) = 30/56, α = 1 − D_o / D_e = 8/15 (with two adjacent
    values the ordinal metric is a constant and cancels: the nominal α)."""
    first = [RatedScore("r", t, v) for t, v in enumerate((1.0, 1.0, 2.0, 2.0))]
    again = [RatedScore("r", t, v) for t, v in enumerate((1.0, 1.0, 2.0, 1.0))]
    comparisons = [
        # the same trial better, shown in the other order: the same outcome
        (RatedComparison("r", 1, 2, "a"), RatedComparison("r", 2, 1, "b")),
        (RatedComparison("r", 3, 4, "a"), RatedComparison("r", 3, 4, "equal")),
        (RatedComparison("r", 5, 6, "cant_tell"), RatedComparison("r", 5, 6, "a")),  # left out
        (RatedComparison("q", 1, 2, "b"), RatedComparison("q", 1, 2, "b")),
    ]
    mine, other = self_consistency(list(zip(first, again, strict=True)), comparisons)
    assert mine.rater == "r" and other.rater == "q"
    assert mine.n_scores == 4 and mine.score_mean_abs_diff == pytest.approx(0.25)
    assert mine.score_alpha == pytest.approx(8 / 15)
    assert (mine.n_comparisons, mine.comparison_same) == (2, 0.5)
    assert (other.n_comparisons, other.comparison_same, other.n_scores) == (1, 1.0, 0)
    assert math.isnan(other.score_mean_abs_diff) and math.isnan(other.score_alpha)


def test_a_repeat_must_be_of_the_same_rater_and_item() -> None:
    with pytest.raises(ValueError, match="repeat of another score"):
        self_consistency([(RatedScore("r", 1, 5.0), RatedScore("r", 2, 5.0))], [])
    with pytest.raises(ValueError, match="repeat of another comparison"):
        self_consistency([], [(RatedComparison("r", 1, 2, "a"), RatedComparison("q", 1, 2, "a"))])


def _consistency(n: int, same: int) -> SelfConsistency:
    return SelfConsistency("r", n, same / n, 0, math.nan, math.nan)


def test_a_rater_is_flagged_when_its_repeats_match_its_first_answers_no_better_than_chance() -> (
    None
):
    nobody_else = RaterAgreement("r", 0, math.nan, 0, math.nan, math.nan)
    (flag,) = rater_flags(nobody_else, consistency=_consistency(8, 5))  # p = 0.36
    assert "repeats its own comparisons no more often than chance (5 of 8" in flag
    assert rater_flags(nobody_else, consistency=_consistency(8, 8)) == []  # p = 0.004
    assert rater_flags(nobody_else, consistency=_consistency(7, 0)) == []  # too few repeats
