"""The figure's legs: step length and rate from the speed, foot placement, stance and swing.

Step 3 of sim/figure.py's docstring. Given the pelvis path and its smoothed speed
(sim/body_path.py), _feet advances a gait phase at the stride rate the walk ratio gives
for the speed and schedules each foot's lifts, swings and planted stances; sim/figure.py
then sets the pelvis height from the feet (KNEE_STRAIGHT, MAX_PELVIS_DIP_M) and swings the
left arm against the legs (ARM_SWING_RAD_PER_M_PER_S, ARM_SWING_MAX_RAD), constants kept
here with the rest of the gait.

Sources of the constants:
- Step length vs speed: the walk ratio WR (step length / step rate) of healthy adults is
  nearly constant over a wide range of speeds, around 0.006-0.0065 m/(steps/min)
  (Sekiya & Nagasaki 1998, Gait & Posture 7:225-227; we take 0.0065), so step length
  L = √(WR·v) and step rate √(v/WR). The constancy breaks below about 1 m/s (62 m/min),
  where the ratio rises: real slow walkers take somewhat longer, slower steps (J. Phys.
  Ther. Sci. 2017, PMC5430280); we keep the relation there too.
- Stance 60 % and swing 40 % of the gait cycle at free speed: Perry & Burnfield (2010),
  Gait Analysis: Normal and Pathological Function, 2nd ed., ch. 1.
- Everything marked "ours" below is a visual choice, not a measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.anthropometry import Body
from sim.figure_geometry import _rot, _wrap

Vec = npt.NDArray[np.float64]

# -- gait ------------------------------------------------------------------------------------
WALK_RATIO_M_PER_STEPS_PER_MIN = 0.0065  # Sekiya & Nagasaki (1998)
WALK_RATIO_M_S = WALK_RATIO_M_PER_STEPS_PER_MIN * 60.0  # the same in m per (step/s)
STANCE_FRACTION = 0.6  # Perry & Burnfield (2010)
MIN_STRIDE_RATE_HZ = 0.25  # ours: the phase ticks on while standing (0.1 m/s walks at 0.25)
STEP_MIN_M = 0.03  # ours: a foot whose next place is this close stays planted
STEP_MIN_YAW_RAD = math.radians(15.0)  # ours: ... unless it must turn this much
STAND_STANCE_M = 0.3  # ours: a standing body keeps a foot planted within this of its hip
STANDING_M_PER_S = 0.05  # ours: a pelvis slower than this stands
MAX_SWING_S = 0.8  # ours: a swing never takes longer (very slow walking, below 0.4 m/s)
MIN_SWING_S = 0.25  # ours: the quickest (a stopping step that must end as the body stops)
MID_STANCE_AHEAD_MAX_S = 0.8  # ours: a foot aims at its hip at most this long after landing
ANKLE_LIFT_M = 0.08  # ours: the ankle's rise at mid-swing (for a full step)
KNEE_STRAIGHT = 0.995  # ours: hip-ankle distance never beyond this fraction of the leg
# (STAND_KNEE, the standing knee, is in sim.anthropometry: Body's standing height uses it)
MAX_PELVIS_DIP_M = 0.25  # ours: the pelvis never sinks further below standing height
ARM_SWING_RAD_PER_M_PER_S = math.radians(20.0)  # ours: left arm swing amplitude per speed
ARM_SWING_MAX_RAD = math.radians(30.0)


def step_length_m(speed_m_per_s: float) -> float:
    """Step length L = √(WR · v) for walking speed v (walk ratio WR; module docstring)."""
    return math.sqrt(WALK_RATIO_M_S * max(speed_m_per_s, 0.0))


def step_rate_hz(speed_m_per_s: float) -> float:
    """Steps per second √(v / WR), so that step length × step rate = v."""
    return math.sqrt(max(speed_m_per_s, 0.0) / WALK_RATIO_M_S)


@dataclass
class _Foot:
    ground_xy: Vec  # (2,) the floor point below the ankle
    yaw_rad: float


def _feet(
    times: Vec, pelvis_xy: Vec, facing: Vec, speed: Vec, body: Body, start_velocity_xy: Vec
) -> tuple[Vec, Vec, Vec, npt.NDArray[np.bool_]]:
    """Foot ground points (n, 2, 2), ankle lift (n, 2), yaw (n, 2) and planted (n, 2).

    Gait phase φ advances at the stride rate (half the step rate √(v/WR), at least
    MIN_STRIDE_RATE_HZ); the left foot lifts at φ = k + 0.25, the right at k + 0.75, each
    swinging for (1 − STANCE_FRACTION) of a cycle to where its hip will be at mid-stance.
    """
    n = len(times)
    side = (body.half_hip_m, -body.half_hip_m)  # left, right

    def rate(v: float) -> float:
        return max(MIN_STRIDE_RATE_HZ, 0.5 * step_rate_hz(v))

    def hip_ground(t_s: float, j: int) -> tuple[Vec, float]:
        if t_s <= times[0]:
            xy = pelvis_xy[0] + start_velocity_xy * (t_s - times[0])
            yaw = float(facing[0])
        else:
            k = min(n - 1, int(np.searchsorted(times, t_s)))
            xy, yaw = pelvis_xy[k], float(facing[k])
        return xy + _rot(np.array([yaw]), (0.0, side[j]))[0], yaw

    swing_cycles = 1.0 - STANCE_FRACTION
    to_mid_stance = swing_cycles + STANCE_FRACTION / 2.0  # from lift, in cycles
    phase0 = 0.2  # both feet planted (double support) at the first frame
    f0 = rate(float(speed[0]))
    feet = []
    for j, lift_phase in enumerate((0.25, 0.75)):
        last_lift = lift_phase - 1.0 if lift_phase > phase0 else lift_phase
        t_mid = times[0] + (last_lift + to_mid_stance - phase0) / f0
        xy, yaw = hip_ground(float(t_mid), j)
        feet.append(_Foot(xy, yaw))
    ground = np.empty((n, 2, 2))
    lift = np.zeros((n, 2))
    yaws = np.empty((n, 2))
    planted = np.ones((n, 2), dtype=bool)
    swings: list[tuple[int, float, float, _Foot, _Foot] | None] = [None, None]
    phase = phase0
    for k in range(n):
        if k > 0:
            f = rate(float(speed[k]))
            new_phase = phase + f * float(times[k] - times[k - 1])
            if speed[k] < STANDING_M_PER_S:  # standing: hold the phase just short of the
                # next lift, so that a step follows as soon as the body moves again
                next_lift = min(math.floor(phase - lp) + 1.0 + lp for lp in (0.25, 0.75))
                new_phase = min(new_phase, next_lift - 1e-9)
            for j, lift_phase in enumerate((0.25, 0.75)):
                crossed = math.floor(new_phase - lift_phase) > math.floor(phase - lift_phase)
                if crossed and swings[j] is None:
                    duration = min(swing_cycles / f, MAX_SWING_S)
                    # mid-stance: halfway through the stance that follows the landing,
                    # but foresee no more than MID_STANCE_AHEAD_MAX_S past the landing
                    mid_s = duration + min((1.0 / f - duration) / 2.0, MID_STANCE_AHEAD_MAX_S)
                    xy, yaw = hip_ground(float(times[k]) + mid_s, j)
                    foot = feet[j]
                    # (speed is smoothed over ±0.1 s: look a little past the landing)
                    k_land = min(n - 1, int(np.searchsorted(times, times[k] + duration + 0.15)))
                    stands = speed[k_land] < STANDING_M_PER_S
                    off_m = math.hypot(*(xy - foot.ground_xy))
                    turn = abs(_wrap(yaw - foot.yaw_rad))
                    if stands:
                        needed = off_m >= STAND_STANCE_M or turn >= 2.0 * STEP_MIN_YAW_RAD
                    else:
                        needed = off_m >= STEP_MIN_M or turn >= STEP_MIN_YAW_RAD
                    if needed and stands:  # the last step of a stop ends as the body stops
                        ahead = np.flatnonzero(speed[k : k_land + 1] < STANDING_M_PER_S)
                        stop_s = float(times[k + int(ahead[0])] - times[k - 1])
                        duration = max(MIN_SWING_S, min(duration, stop_s))
                    if needed:
                        swings[j] = (k, float(times[k - 1]), duration, foot, _Foot(xy, yaw))
            phase = new_phase
        for j in range(2):
            swing = swings[j]
            if swing is not None:
                _, t_lift, duration, start, end = swing
                u = min(1.0, (float(times[k]) - t_lift) / duration)
                s = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
                step = math.hypot(*(end.ground_xy - start.ground_xy))
                xy = start.ground_xy + s * (end.ground_xy - start.ground_xy)
                yaw = start.yaw_rad + s * _wrap(end.yaw_rad - start.yaw_rad)
                lift[k, j] = ANKLE_LIFT_M * math.sin(math.pi * u) * min(1.0, step / 0.2)
                feet[j] = _Foot(xy, yaw)
                planted[k, j] = False
                if u >= 1.0:
                    feet[j] = end
                    swings[j] = None
                    planted[k, j] = True
                    lift[k, j] = 0.0
            ground[k, j] = feet[j].ground_xy
            yaws[k, j] = feet[j].yaw_rad
    return ground, lift, yaws, planted
