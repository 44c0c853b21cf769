"""`handover bench sweep`: bad arguments name themselves; a row is the rater's utility of
the very trial the simulator gives for that parameter value, context and person."""

from __future__ import annotations

import pytest

from app.learning.raters import handover_utility
from bench.sweep import format_sweep, run_sweep
from sim.params import INITIAL_MEAN, PARAM_NAMES
from sim.trial import run_trial


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"param": "stiffness"}, "param must be one of"),
        ({"values": [5000.0]}, "outside its bounds"),
        ({"contexts_m_per_s": [-1.0]}, "contexts must be positive"),
        ({"seeds": 0}, "seeds must be at least 1"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs: dict[str, object], message: str) -> None:
    arguments: dict[str, object] = {
        "param": "trans_stiffness_x_n_per_m",
        "values": [275.0],
        "contexts_m_per_s": [0.2],
        "seeds": 1,
        **kwargs,
    }
    with pytest.raises(ValueError, match=message):
        run_sweep(**arguments)  # type: ignore[arg-type]


def test_a_row_is_the_utility_of_the_simulated_trial_with_that_value() -> None:
    index = PARAM_NAMES.index("finger_slope_counts_per_n")
    figures = run_sweep("finger_slope_counts_per_n", [0.5], [0.2], 1, workers=1)
    omega = INITIAL_MEAN.copy()
    omega[index] = 0.5
    expected = run_trial(0.2, omega, 0).metrics.as_dict()
    (row,) = figures["rows"]
    assert row["true_utility"] == pytest.approx(handover_utility(expected))
    assert row["success_rate"] == float(expected["success"])
    assert row["handover_duration_s"] == pytest.approx(expected["handover_duration_s"])
    assert "finger_slope_counts_per_n" in format_sweep(figures)
