"""How far raters agree about the same handovers (ours; issue 16).

The inputs are plain answers, `RatedScore` (rater, trial, 1-10 value) and `RatedComparison`
(rater, the trials shown as A and B, the answer "a" / "b" / "equal" / "cant_tell"); "can't
tell" says nothing about the pair and is left out everywhere. A comparison's answer is read
as an outcome of the unordered pair {i, j}, i < j: i better, equal, or j better, so two
raters shown the pair in opposite orders agree when they chose the same trial.

Session figures:
- `comparison_agreement`: over the pairs answered by at least two raters, the observed
  agreement P_o = Σ_u Σ_c n_uc (n_uc − 1) / Σ_u n_u (n_u − 1) (n_u answers about pair u,
  n_uc of them outcome c: the share of ordered pairs of answers about one pair that agree,
  as in Krippendorff 2011, the coincidence matrix's diagonal), and Krippendorff's α
  (nominal) over the same answers, which corrects P_o for the agreement the outcomes'
  overall frequencies give by chance;
- `score_alpha`: Krippendorff's α (ordinal, values 1-10) over the raters × trials matrix of
  scores: 1 for perfect agreement, 0 for agreement at chance, below 0 for systematic
  disagreement (Krippendorff 2011, "Computing Krippendorff's Alpha-Reliability").

Per rater (`rater_agreement`), against the consensus of the others only (leave-one-out, so
a rater never agrees with itself):
- comparisons: the share of the rater's answers about pairs the others also answered that
  match the others' most frequent outcome (pairs where the others split evenly between
  outcomes are left out);
- scores: on trials the others also scored, the mean absolute difference to the others'
  mean score, and (three trials or more) the Spearman correlation with it, which a rater
  who uses another part of the scale but orders the trials alike still gets high.

Per rater against itself (`self_consistency`), on blinded repeats (an item asked of the
rater again later, app.services.repeats): the share of repeated comparisons given the same
outcome both times, and for repeated scores the mean |first − repeat| and Krippendorff's α
(ordinal) with the first and the repeated answers as two coders (test-retest reliability).

Flags (`rater_flags`, ours): a rater whose comparisons match the others' consensus no more
often than a coin would (one-sided binomial test of the matches against 1/2, p ≥ 0.05, from
`MIN_ANSWERS_TO_FLAG` such answers on); whose repeated comparisons repeat its own first
outcome no more often than a coin would (the same test, from `MIN_REPEATS_TO_FLAG` repeats);
or whose fitted noise scale is at least `NOISE_SCALE_TO_FLAG` times the others' (its
answers then weigh a ninth or less). With two
raters the consensus of "the others" is one rater, so a flag says that the two disagree,
not which of them is careless.

α comes from the `krippendorff` package (Castro 2017), not written here. Pure numpy/scipy.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Literal

import krippendorff
import numpy as np
from scipy.stats import binomtest, spearmanr

from app.learning.reward import SCORE_MAX, SCORE_MIN

MIN_ANSWERS_TO_FLAG = 20  # comparisons against a consensus before a rater can be flagged
MIN_REPEATS_TO_FLAG = 8  # repeated comparisons before a rater can be flagged as inconsistent
CHANCE_P_VALUE = 0.05
NOISE_SCALE_TO_FLAG = 3.0

Rater = Hashable
Outcome = int  # -1: the pair's first (lower-id) trial better, 0: equal, 1: the second better


@dataclass(frozen=True)
class RatedScore:
    """A rater's 1-10 score of a trial."""

    rater: Rater
    trial: int
    value: float


@dataclass(frozen=True)
class RatedComparison:
    """A rater's answer about trials a (shown as A) and b (shown as B)."""

    rater: Rater
    a: int
    b: int
    answer: str  # "a", "b", "equal" or "cant_tell"


@dataclass(frozen=True)
class ComparisonAgreement:
    """Agreement on comparisons: n_pairs pairs answered by two raters or more, with
    n_answers answers among them; observed: P_o (NaN without such a pair); alpha:
    Krippendorff's α (nominal; NaN when it is undefined: fewer than two pairable answers,
    or a single outcome throughout)."""

    n_pairs: int
    n_answers: int
    observed: float
    alpha: float


@dataclass(frozen=True)
class ScoreAgreement:
    """Agreement on scores: n_trials trials scored by two raters or more, with n_scores
    scores among them; alpha: Krippendorff's α (ordinal, 1-10), NaN when undefined."""

    n_trials: int
    n_scores: int
    alpha: float


@dataclass(frozen=True)
class RaterAgreement:
    """One rater against the others' consensus (module docstring).

    n_comparisons: the rater's answers about pairs with an outcome the others agree on;
    comparison_match: the share of them that match it (NaN without any); n_scores: the
    rater's scores of trials the others scored too; score_mean_abs_diff: the mean |x − x̄|
    to the others' mean (NaN without any); score_rank_correlation: Spearman's ρ with the
    others' mean (NaN below three trials or without spread)."""

    rater: Rater
    n_comparisons: int
    comparison_match: float
    n_scores: int
    score_mean_abs_diff: float
    score_rank_correlation: float


@dataclass(frozen=True)
class SelfConsistency:
    """One rater's blinded repeats against its own first answers (module docstring).

    n_comparisons: repeated comparisons with an outcome both times ("can't tell" either
    time is left out); comparison_same: the share repeated with the same outcome (NaN
    without any); n_scores: repeated scores; score_mean_abs_diff: the mean |first −
    repeat| (NaN without any); score_alpha: Krippendorff's α (ordinal) of the (first,
    repeat) pairs (NaN when undefined)."""

    rater: Rater
    n_comparisons: int
    comparison_same: float
    n_scores: int
    score_mean_abs_diff: float
    score_alpha: float


def pair_outcome(comparison: RatedComparison) -> tuple[tuple[int, int], Outcome] | None:
    """The unordered pair (i, j), i < j, and the outcome the answer gives it (None for
    "cant_tell"). ValueError for an unknown answer or a trial compared with itself."""
    if comparison.a == comparison.b:
        raise ValueError(f"a comparison of trial {comparison.a} with itself")
    if comparison.answer == "cant_tell":
        return None
    if comparison.answer == "equal":
        outcome = 0
    elif comparison.answer in ("a", "b"):
        winner = comparison.a if comparison.answer == "a" else comparison.b
        outcome = -1 if winner == min(comparison.a, comparison.b) else 1
    else:
        raise ValueError(
            f"answer must be 'a', 'b', 'equal' or 'cant_tell', got {comparison.answer!r}"
        )
    return (min(comparison.a, comparison.b), max(comparison.a, comparison.b)), outcome


def _outcomes_by_pair(
    comparisons: Sequence[RatedComparison],
) -> dict[tuple[int, int], dict[Rater, Outcome]]:
    """Each pair's outcome per rater; a rater's later answer about a pair replaces an
    earlier one (the answer as it stands)."""
    by_pair: dict[tuple[int, int], dict[Rater, Outcome]] = defaultdict(dict)
    for c in comparisons:
        read = pair_outcome(c)
        if read is not None:
            by_pair[read[0]][c.rater] = read[1]
    return by_pair


def _scores_by_trial(scores: Sequence[RatedScore]) -> dict[int, dict[Rater, float]]:
    """Each trial's score per rater (a later score replaces an earlier one), checked."""
    by_trial: dict[int, dict[Rater, float]] = defaultdict(dict)
    for s in scores:
        if not (math.isfinite(s.value) and SCORE_MIN <= s.value <= SCORE_MAX):
            raise ValueError(f"a score must lie in {SCORE_MIN}-{SCORE_MAX}, got {s.value!r}")
        by_trial[s.trial][s.rater] = float(s.value)
    return by_trial


def _alpha(
    units: Sequence[dict[Rater, float]],
    level: Literal["nominal", "ordinal"],
    values: Sequence[float],
) -> float:
    """Krippendorff's α over units (each: rater -> value), NaN when undefined."""
    raters = sorted({r for unit in units for r in unit}, key=repr)
    if len(raters) < 2 or not units:
        return math.nan
    data = np.full((len(raters), len(units)), np.nan)
    row = {r: k for k, r in enumerate(raters)}
    for u, unit in enumerate(units):
        for r, value in unit.items():
            data[row[r], u] = value
    seen = {v for unit in units for v in unit.values()}
    if len(seen) < 2:
        return math.nan  # one value throughout: no variation for α to measure
    domain = np.asarray(sorted(set(values) | seen), dtype=np.float64)
    return float(
        krippendorff.alpha(reliability_data=data, level_of_measurement=level, value_domain=domain)
    )


def comparison_agreement(comparisons: Sequence[RatedComparison]) -> ComparisonAgreement:
    """P_o and Krippendorff's α (nominal) over the pairs answered by two raters or more."""
    shared = [u for u in _outcomes_by_pair(comparisons).values() if len(u) >= 2]
    agreeing = total = 0
    for unit in shared:
        counts = Counter(unit.values())
        n = sum(counts.values())
        agreeing += sum(k * (k - 1) for k in counts.values())
        total += n * (n - 1)
    units = [{r: float(o) for r, o in unit.items()} for unit in shared]
    return ComparisonAgreement(
        n_pairs=len(shared),
        n_answers=sum(len(u) for u in shared),
        observed=agreeing / total if total else math.nan,
        alpha=_alpha(units, "nominal", (-1.0, 0.0, 1.0)),
    )


def score_alpha(scores: Sequence[RatedScore]) -> ScoreAgreement:
    """Krippendorff's α (ordinal, values 1-10) over the trials scored by two raters or more."""
    shared = [u for u in _scores_by_trial(scores).values() if len(u) >= 2]
    levels = [float(v) for v in range(int(SCORE_MIN), int(SCORE_MAX) + 1)]
    return ScoreAgreement(
        n_trials=len(shared),
        n_scores=sum(len(u) for u in shared),
        alpha=_alpha(shared, "ordinal", levels),
    )


def rater_agreement(
    scores: Sequence[RatedScore], comparisons: Sequence[RatedComparison]
) -> list[RaterAgreement]:
    """Each rater who answered anything against the others' consensus (module docstring),
    in the order the raters first appear in scores, then comparisons."""
    by_pair = _outcomes_by_pair(comparisons)
    by_trial = _scores_by_trial(scores)
    raters = list(dict.fromkeys([s.rater for s in scores] + [c.rater for c in comparisons]))
    out = []
    for rater in raters:
        matches = []
        for unit in by_pair.values():
            if rater not in unit or len(unit) < 2:
                continue
            others = Counter(o for r, o in unit.items() if r != rater).most_common()
            if len(others) > 1 and others[0][1] == others[1][1]:
                continue  # the others split evenly: no consensus
            matches.append(unit[rater] == others[0][0])
        mine: list[float] = []
        theirs: list[float] = []
        for scored in by_trial.values():
            if rater in scored and len(scored) >= 2:
                mine.append(scored[rater])
                theirs.append(float(np.mean([v for r, v in scored.items() if r != rater])))
        x, y = np.asarray(mine), np.asarray(theirs)
        rho = math.nan
        if len(x) >= 3 and np.ptp(x) > 0 and np.ptp(y) > 0:
            rho = float(spearmanr(x, y).statistic)
        out.append(
            RaterAgreement(
                rater=rater,
                n_comparisons=len(matches),
                comparison_match=float(np.mean(matches)) if matches else math.nan,
                n_scores=len(x),
                score_mean_abs_diff=float(np.mean(np.abs(x - y))) if len(x) else math.nan,
                score_rank_correlation=rho,
            )
        )
    return out


def self_consistency(
    scores: Sequence[tuple[RatedScore, RatedScore]],
    comparisons: Sequence[tuple[RatedComparison, RatedComparison]],
) -> list[SelfConsistency]:
    """Each rater with a repeat: its (first answer, repeat) pairs compared (module
    docstring), in the order the raters first appear in scores, then comparisons.
    ValueError for a pair whose two answers are of different raters or items."""
    for first, again in scores:
        if (first.rater, first.trial) != (again.rater, again.trial):
            raise ValueError(f"a repeat of another score: {first} and {again}")
    for first_c, again_c in comparisons:
        if first_c.rater != again_c.rater or {first_c.a, first_c.b} != {again_c.a, again_c.b}:
            raise ValueError(f"a repeat of another comparison: {first_c} and {again_c}")
    raters = list(dict.fromkeys([f.rater for f, _ in scores] + [f.rater for f, _ in comparisons]))
    levels = [float(v) for v in range(int(SCORE_MIN), int(SCORE_MAX) + 1)]
    out = []
    for rater in raters:
        same = []
        for first_c, again_c in comparisons:
            read_first, read_again = pair_outcome(first_c), pair_outcome(again_c)
            if first_c.rater == rater and read_first is not None and read_again is not None:
                same.append(read_first[1] == read_again[1])
        pairs = [(f.value, a.value) for f, a in scores if f.rater == rater]
        for value in (v for pair in pairs for v in pair):
            if not (math.isfinite(value) and SCORE_MIN <= value <= SCORE_MAX):
                raise ValueError(f"a score must lie in {SCORE_MIN}-{SCORE_MAX}, got {value!r}")
        units: list[dict[Rater, float]] = [{"first": f, "repeat": a} for f, a in pairs]
        out.append(
            SelfConsistency(
                rater=rater,
                n_comparisons=len(same),
                comparison_same=float(np.mean(same)) if same else math.nan,
                n_scores=len(pairs),
                score_mean_abs_diff=(
                    float(np.mean([abs(f - a) for f, a in pairs])) if pairs else math.nan
                ),
                score_alpha=_alpha(units, "ordinal", levels),
            )
        )
    return out


def _no_better_than_chance(share: float, n: int) -> tuple[int, float] | None:
    """(k, p) when k = share·n successes of n are no more than a fair coin gives
    (one-sided binomial test against 1/2, p ≥ CHANCE_P_VALUE), else None."""
    k = round(share * n)
    p_value = float(binomtest(k, n, 0.5, alternative="greater").pvalue)
    return (k, p_value) if p_value >= CHANCE_P_VALUE else None


def rater_flags(
    agreement: RaterAgreement,
    noise_scale: float | None = None,
    consistency: SelfConsistency | None = None,
    *,
    score_noise_scale: float | None = None,
) -> list[str]:
    """Why a rater's answers look careless (module docstring), each reason a sentence;
    empty when none applies. noise_scale: the rater's κ in the newest reward fit, if any
    (its comparisons' when the fit has one per kind); consistency: its blinded repeats, if
    any; score_noise_scale: its scores' κ when the fit has one per kind."""
    flags = []
    n = agreement.n_comparisons
    chance = None
    if n >= MIN_ANSWERS_TO_FLAG:
        chance = _no_better_than_chance(agreement.comparison_match, n)
    if chance is not None:
        flags.append(
            f"its comparisons match the others' no more often than chance "
            f"({chance[0]} of {n}, p = {chance[1]:.2f})"
        )
    n_repeats = 0 if consistency is None else consistency.n_comparisons
    if consistency is not None and n_repeats >= MIN_REPEATS_TO_FLAG:
        chance = _no_better_than_chance(consistency.comparison_same, n_repeats)
        if chance is not None:
            flags.append(
                f"asked again, it repeats its own comparisons no more often than chance "
                f"({chance[0]} of {n_repeats}, p = {chance[1]:.2f})"
            )
    if score_noise_scale is None:  # one κ for all its answers
        kinds = [(noise_scale, "it", "its answers")]
    else:
        kinds = [
            (noise_scale, "its comparisons", "they"),
            (score_noise_scale, "its scores", "they"),
        ]
    for kappa, whom, they in kinds:
        if kappa is not None and kappa >= NOISE_SCALE_TO_FLAG:
            flags.append(
                f"the reward model fits {whom} {kappa:.1f} times the others' noise "
                f"({they} weigh less)"
            )
    return flags
