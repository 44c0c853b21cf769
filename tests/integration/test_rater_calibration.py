"""The synthetic rater against the simulator: the paper's initial policy averages about 6.8,
and the utility falls with peak force, total time and jerk about as real people's scores did
on the real robot (Spearman −0.60, −0.68, −0.42 over their 20 scored handovers)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
import pytest
from scipy.stats import spearmanr

from app.learning.protocol import ProtocolConfig
from app.learning.raters import handover_utility
from sim.params import INITIAL_MEAN, INITIAL_STD, clip_to_box
from sim.trial import run_trial

N_TRIALS = 80


def _initial_policy_trial(i: int) -> dict[str, Any]:
    # Other seeds than the calibration used (5000-5039 and 7000-7119).
    rng = np.random.default_rng(6000 + i)
    context = float(ProtocolConfig().draw_contexts(1, rng)[0])  # the authors' speeds
    omega = clip_to_box(rng.normal(INITIAL_MEAN, INITIAL_STD))
    omega[6] = max(omega[6], omega[5])
    return run_trial(context, omega, 6000 + i).metrics.as_dict()


@pytest.fixture(scope="module")
def outcomes() -> list[dict[str, Any]]:
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(_initial_policy_trial, range(N_TRIALS)))


def test_initial_policy_averages_about_six_point_eight(outcomes: list[dict[str, Any]]) -> None:
    utilities = [handover_utility(o) for o in outcomes]
    # The utility's spread over initial-policy trials is about 2 points, so the mean of 80
    # has a standard error of about 0.25: allow two of them.
    assert float(np.std(utilities)) < 2.5
    assert float(np.mean(utilities)) == pytest.approx(6.8, abs=0.5)


@pytest.mark.parametrize(
    "key, people",
    [
        ("peak_human_force_n", -0.60),
        ("handover_duration_s", -0.68),
        ("peak_bottle_jerk_m_per_s3", -0.42),
    ],
)
def test_utility_falls_with_what_people_disliked(
    outcomes: list[dict[str, Any]], key: str, people: float
) -> None:
    done = [o for o in outcomes if o["success"]]
    rho = spearmanr([handover_utility(o) for o in done], [o[key] for o in done])[0]
    assert rho < 0
    # 80 trials: a rank correlation's standard error is about 0.1; allow three of them.
    assert abs(rho - people) < 0.3
