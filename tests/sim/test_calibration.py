import pytest

from sim import calibration
from sim.trial import P_MIN_COUNTS


def test_p_min_barely_holds_and_matches_the_constant_the_trials_use() -> None:
    p_min = calibration.calibrate_p_min()
    assert abs(p_min - P_MIN_COUNTS) <= 2.0
    assert calibration.bottle_slip_m(p_min + 5) <= calibration.SLIP_TOLERANCE_M
    assert calibration.bottle_slip_m(p_min - 10) > 2 * calibration.SLIP_TOLERANCE_M


def test_calibration_refuses_a_hand_that_never_holds() -> None:
    with pytest.raises(RuntimeError, match="does not hold the bottle"):
        calibration.calibrate_p_min(low=0.0, high=20.0)
