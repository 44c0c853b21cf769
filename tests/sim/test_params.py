import math

import numpy as np
import pytest

from sim.params import (
    HIGH,
    INITIAL_MEAN,
    LOW,
    PARAM_NAMES,
    PARAMS,
    ControllerParams,
    clip_to_box,
    validate,
)


def test_table_is_the_authors_original_one() -> None:
    assert len(PARAMS) == 7
    assert [(p.low, p.high) for p in PARAMS] == [
        (0.5, 5.0),
        (50.0, 500.0),
        (100.0, 800.0),
        (50.0, 500.0),
        (0.5, 5.0),
        (0.1, 0.3),
        (0.3, 0.8),
    ]
    np.testing.assert_allclose(INITIAL_MEAN, [2.75, 275, 450, 275, 2.75, 0.2, 0.55])
    assert all(p.low <= p.initial_mean <= p.high for p in PARAMS)


@pytest.mark.parametrize("index", range(7))
def test_out_of_range_names_parameter_and_bounds(index: int) -> None:
    omega = INITIAL_MEAN.copy()
    omega[index] = HIGH[index] * 2 + 1
    spec = PARAMS[index]
    with pytest.raises(ValueError) as err:
        validate(omega)
    message = str(err.value)
    assert spec.name in message
    assert f"[{spec.low:g}, {spec.high:g}]" in message


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_is_rejected_by_name(bad: float) -> None:
    omega = INITIAL_MEAN.copy()
    omega[4] = bad
    with pytest.raises(ValueError, match="finger_slope_counts_per_n must be finite"):
        validate(omega)


def test_wrong_shape_and_unknown_names() -> None:
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        validate([1.0, 2.0])
    with pytest.raises(ValueError, match="unknown controller parameter"):
        ControllerParams.from_mapping(
            {**dict(zip(PARAM_NAMES, INITIAL_MEAN, strict=True)), "gain": 1.0}
        )
    with pytest.raises(ValueError, match="missing controller parameter"):
        ControllerParams.from_mapping({"rot_stiffness_nm_per_rad": 1.0})


def test_empty_window_is_allowed_and_direct_construction_is_checked() -> None:
    omega = INITIAL_MEAN.copy()
    omega[5], omega[6] = 0.3, 0.3
    assert validate(omega).track_min_distance_m == 0.3  # an empty window: never follows
    values = dict(zip(PARAM_NAMES, INITIAL_MEAN, strict=True))
    values["trans_stiffness_z_n_per_m"] = 20.0
    with pytest.raises(ValueError, match=r"trans_stiffness_z_n_per_m = 20 is outside"):
        ControllerParams(**values)


def test_round_trip_and_clipping() -> None:
    params = ControllerParams.initial_mean()
    assert ControllerParams.from_mapping(params.as_dict()) == params
    np.testing.assert_array_equal(params.as_array(), INITIAL_MEAN)
    samples = np.array([LOW - 1.0, HIGH + 1.0])
    np.testing.assert_array_equal(clip_to_box(samples), np.array([LOW, HIGH]))
