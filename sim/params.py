"""The controller parameter vector ω: the one definition used everywhere.

The table is the authors' original one (docs/sources.md, `Matlab_Learning_original/`),
with two changes of convention that keep the meaning: the finger slope is kept positive
(the original code stores −m) and the tracking distances are in metres (the original mm).

| # | name                              | unit            | range        | mean  | std   |
|---|-----------------------------------|-----------------|--------------|-------|-------|
| 1 | rot_stiffness_nm_per_rad          | N·m/rad         | 0.5 .. 5     | 2.75  | 1.12  |
| 2 | trans_stiffness_x_n_per_m         | N/m             | 50 .. 500    | 275   | 112   |
| 3 | trans_stiffness_y_n_per_m         | N/m             | 100 .. 800   | 450   | 125   |
| 4 | trans_stiffness_z_n_per_m         | N/m             | 50 .. 500    | 275   | 112   |
| 5 | finger_slope_counts_per_n         | counts/N        | 0.5 .. 5     | 2.75  | 1.12  |
| 6 | track_min_distance_m              | m               | 0.10 .. 0.30 | 0.20  | 0.05  |
| 7 | track_max_distance_m              | m               | 0.30 .. 0.80 | 0.55  | 0.125 |

Translational stiffness axes are the world axes: x points from the robot towards the
person standing in front of it, y to the robot's left, z up. The finger slope m is in
finger-position counts (0 open .. 255 closed) per newton of measured human force: how fast
the fingers open once the person pulls harder than the bottle weighs. A SMALLER slope is a
FIRMER finger: it lets go later and at a higher force. This is the paper's "higher m =
firmer grip" with their m negative (−5 .. −0.5): their highest m, −0.5, is our slope 0.5.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class ParamSpec:
    """One entry of ω: name, unit, inclusive bounds and the initial policy's mean and std."""

    name: str
    unit: str
    low: float
    high: float
    initial_mean: float
    initial_std: float
    meaning: str


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "rot_stiffness_nm_per_rad",
        "N·m/rad",
        0.5,
        5.0,
        2.75,
        1.12,
        "rotational stiffness, all three axes",
    ),
    ParamSpec(
        "trans_stiffness_x_n_per_m",
        "N/m",
        50.0,
        500.0,
        275.0,
        112.0,
        "translational stiffness along world x (towards the person)",
    ),
    ParamSpec(
        "trans_stiffness_y_n_per_m",
        "N/m",
        100.0,
        800.0,
        450.0,
        125.0,
        "translational stiffness along world y (sideways)",
    ),
    ParamSpec(
        "trans_stiffness_z_n_per_m",
        "N/m",
        50.0,
        500.0,
        275.0,
        112.0,
        "translational stiffness along world z (up)",
    ),
    ParamSpec(
        "finger_slope_counts_per_n",
        "counts/N",
        0.5,
        5.0,
        2.75,
        1.12,
        "finger law slope m: counts opened per newton; smaller is firmer",
    ),
    ParamSpec(
        "track_min_distance_m",
        "m",
        0.10,
        0.30,
        0.20,
        0.05,
        "the arm follows the hand only while it is farther than this",
    ),
    ParamSpec(
        "track_max_distance_m",
        "m",
        0.30,
        0.80,
        0.55,
        0.125,
        "the arm follows the hand only while it is nearer than this",
    ),
)

PARAM_NAMES: tuple[str, ...] = tuple(p.name for p in PARAMS)
N_PARAMS = len(PARAMS)
LOW = np.array([p.low for p in PARAMS])
HIGH = np.array([p.high for p in PARAMS])
INITIAL_MEAN = np.array([p.initial_mean for p in PARAMS])
INITIAL_STD = np.array([p.initial_std for p in PARAMS])


@dataclass(frozen=True)
class ControllerParams:
    """A validated ω: construction checks every value against the box."""

    rot_stiffness_nm_per_rad: float
    trans_stiffness_x_n_per_m: float
    trans_stiffness_y_n_per_m: float
    trans_stiffness_z_n_per_m: float
    finger_slope_counts_per_n: float
    track_min_distance_m: float
    track_max_distance_m: float

    def __post_init__(self) -> None:
        for spec in PARAMS:
            _check_value(spec, getattr(self, spec.name))

    def as_array(self) -> npt.NDArray[np.float64]:
        """ω as a float array of shape (7,), in the order of :data:`PARAMS`."""
        return np.array([getattr(self, n) for n in PARAM_NAMES], dtype=np.float64)

    def as_dict(self) -> dict[str, float]:
        return {n: float(getattr(self, n)) for n in PARAM_NAMES}

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> ControllerParams:
        unknown = sorted(set(values) - set(PARAM_NAMES))
        if unknown:
            raise ValueError(
                f"unknown controller parameter(s) {unknown}; known: {list(PARAM_NAMES)}"
            )
        missing = [n for n in PARAM_NAMES if n not in values]
        if missing:
            raise ValueError(f"missing controller parameter(s) {missing}")
        return validate([values[n] for n in PARAM_NAMES])

    @classmethod
    def initial_mean(cls) -> ControllerParams:
        """The authors' hand-tuned initial policy mean."""
        return validate(INITIAL_MEAN)


def _check_value(spec: ParamSpec, value: float) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{spec.name} must be finite, got {value}")
    if not spec.low <= value <= spec.high:
        raise ValueError(
            f"{spec.name} = {value:g} is outside its bounds "
            f"[{spec.low:g}, {spec.high:g}] {spec.unit}"
        )


def validate(omega: Sequence[float] | npt.ArrayLike) -> ControllerParams:
    """Check ω of shape (7,) against the box and return it typed.

    Raises ValueError naming the parameter and its bounds when a value is non-finite or
    outside [low, high]. The two tracking distances need no order check: the box puts
    d_min ≤ 0.30 m ≤ d_max; d_min = d_max = 0.30 m is an empty window (the arm never follows).
    """
    arr = np.asarray(omega, dtype=np.float64)
    if arr.shape != (N_PARAMS,):
        raise ValueError(f"controller parameters must have shape ({N_PARAMS},), got {arr.shape}")
    return ControllerParams(*(float(v) for v in arr))


def clip_to_box(omega: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Clip samples of shape (..., 7) into the parameter box (as the authors did)."""
    return np.clip(np.asarray(omega, dtype=np.float64), LOW, HIGH)
