"""The synthetic rater's behaviour, and the real robot's scored handovers."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import spearmanr

from app.learning import raters
from app.learning.raters import SyntheticRater, handover_utility

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"


def _success(
    force: float = 30.0,
    total: float = 0.5,
    jerk: float = 300.0,
    dynamic: bool = False,
    kept: float | None = None,
) -> dict:
    return dict(
        success=True,
        failure_kind=None,
        dynamic=dynamic,
        peak_human_force_n=force,
        handover_duration_s=total,
        peak_bottle_jerk_m_per_s3=jerk,
        taker_speed_kept_ratio=kept,
    )


def test_utility_is_monotone_in_what_people_disliked_and_failures_rate_lowest() -> None:
    base = handover_utility(_success())
    assert handover_utility(_success(force=60.0)) < base
    assert handover_utility(_success(total=0.9)) < base
    assert handover_utility(_success(jerk=900.0)) < base
    slow_dynamic = handover_utility(_success(total=0.9, dynamic=True, kept=0.9))
    slow_static = handover_utility(_success(total=0.9))
    assert slow_dynamic < slow_static  # speed matters more when the person walks past
    for kind in raters.FAILURE_UTILITY:
        failed = handover_utility(dict(success=False, failure_kind=kind))
        assert 1.0 <= failed <= 3.0 < handover_utility(_success())


def test_scores_and_choices_are_noisy_but_faithful() -> None:
    rng = np.random.default_rng(0)
    rater = SyntheticRater(always_score=True)
    good, bad = _success(force=22.0, total=0.4), _success(force=60.0, total=0.9, jerk=800.0)
    good_scores = [rater.score(good, rng) for _ in range(400)]
    bad_scores = [rater.score(bad, rng) for _ in range(400)]
    assert all(s is not None and 1 <= s <= 10 for s in good_scores + bad_scores)
    assert np.mean(good_scores) > np.mean(bad_scores) + 3  # type: ignore[arg-type]
    choices = [rater.compare(good, bad, rng) for _ in range(400)]
    assert choices.count("a") > 0.95 * len(choices)
    same = [rater.compare(good, good, rng) for _ in range(2000)]
    # Equal trials: "equal" when the noisy difference is within the tie threshold.
    assert 0.2 < same.count("equal") / len(same) < 0.6
    assert abs(same.count("a") - same.count("b")) < 0.1 * len(same)


def test_scores_come_mostly_for_very_good_or_very_bad_trials() -> None:
    rater = SyntheticRater()
    assert rater.score_probability(1.0) == pytest.approx(1.0)
    assert rater.score_probability(10.0) == pytest.approx(1.0)
    assert rater.score_probability(5.5) == pytest.approx(0.2)
    rng = np.random.default_rng(1)
    middling = _success(force=45.0, total=0.65)
    u = handover_utility(middling)
    assert 4.5 < u < 6.5
    given = sum(rater.score(middling, rng) is not None for _ in range(2000)) / 2000
    assert given == pytest.approx(rater.score_probability(u), abs=0.04)


def test_utility_agrees_with_real_peoples_scores_on_the_real_robots_handovers() -> None:
    """The 20 scored handovers of the paper's robot: peak force, total time, jerk, score."""
    path = DATA / "handover-outcomes-2015" / "outcomes.csv"
    if not path.exists():
        pytest.skip("the shared data folder is not beside the project")
    rows = [r for r in csv.DictReader(path.open()) if r["score"]]
    assert len(rows) == 20
    utility = [
        handover_utility(
            _success(
                force=float(r["peak_force"]), total=float(r["column_6_s"]), jerk=float(r["jerk"])
            )
        )
        for r in rows
    ]
    people = [float(r["score"]) for r in rows]
    rho = spearmanr(utility, people)[0]
    assert rho > 0.5  # people's own scores rank these handovers as the utility does


def test_pluggable_utility(tmp_path: Path) -> None:
    module = tmp_path / "mine.py"
    module.write_text(
        "def prefer_gentle(outcome):\n    return 11.0 - outcome['peak_human_force_n'] / 10\n"
    )
    utility = raters.load_utility(f"{module}:prefer_gentle")
    assert utility(_success(force=30.0)) == pytest.approx(8.0)
    with pytest.raises(ValueError, match="has no function 'other'"):
        raters.load_utility(f"{module}:other")
    with pytest.raises(ValueError, match="does not exist"):
        raters.load_utility(f"{tmp_path / 'missing.py'}:f")
    with pytest.raises(ValueError, match=r"path/to/file\.py:function"):
        raters.load_utility("no_colon_here")
