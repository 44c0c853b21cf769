"""The figure's path: where the body stands and which way it faces, tied to the recorded hand.

Step 2 of sim/figure.py's docstring, frame by frame: the anchor r tied to the hand (rigidly
while walking; a static taker's minimum-jerk stop over STOP_S and then a rope between
HAND_NEAREST_M and STAND_REACH_M), the facing turning at most TURN_RATE_MAX_RAD_PER_S, the
shift that keeps the hand within the leaned shoulder's reach, the torso's forward lean, and
the pelvis's smoothed speed, which the gait (sim/gait.py) walks at.

Sources of the constants: every one here is ours, a visual choice, not a measurement. The
reach uses the arm's length from Body (sim/anthropometry.py, Winter 2009) and the deepest
pelvis dip the gait allows (MAX_PELVIS_DIP_M, sim/gait.py).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from sim.anthropometry import Body
from sim.figure_geometry import _rot, _wrap
from sim.gait import MAX_PELVIS_DIP_M
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]

# -- placement relative to the hand (ours) ------------------------------------------------
HAND_AHEAD_WALK_M = 0.18  # a static taker walking: the hand this far ahead of the anchor
HAND_AHEAD_DYNAMIC_M = 0.25  # a dynamic taker's hand, walking (arm further out)
HAND_LATERAL_M = 0.17  # the hand's line runs this far right of the body's midline
HAND_NEAREST_M = 0.12  # the hand never comes horizontally closer to r
STAND_REACH_M = 0.65  # standing, the hand may lead the anchor this far before it pulls
WALK_ON_REACH_M = 0.30  # a dynamic taker walking on carries the bottle this far ahead
STOP_S = 0.4  # a static taker's deceleration to standing
TURN_RATE_MAX_RAD_PER_S = 5.0  # a brisk turn on the spot (about 290 °/s)
ARM_REACH_MARGIN = 0.96  # shoulder-hand distance kept below this fraction of arm length
ARM_COMFORT = 0.85  # ... and the torso leans forward (up to LEAN_MAX_RAD) beyond this
LEAN_MAX_RAD = math.radians(25.0)


def _contact_frame(traj: Trajectory, hand: Vec) -> int:
    """The frame of first contact, else of the hand's closest horizontal approach."""
    times = traj.arrays["frame_time_s"]
    contact = traj.meta.get("events", {}).get("first_contact_s")
    if contact is not None:
        return min(len(times) - 1, int(np.searchsorted(times, contact - 1e-9)))
    bottle = traj.arrays["body_pos_world"][:, traj.body_names.index("bottle")]
    return int(np.argmin(np.linalg.norm(hand[:, :2] - bottle[:, :2], axis=1)))


def _rope(anchor: Vec, hand: Vec, nearest_m: float, farthest_m: float) -> Vec:
    """The anchor after the hand moved: pulled or pushed along the rope only when needed."""
    lead = hand - anchor
    dist = math.hypot(*lead)
    if dist < 1e-9:
        return anchor
    if dist > farthest_m:
        return hand - lead * (farthest_m / dist)
    if dist < nearest_m:
        return hand - lead * (nearest_m / dist)
    return anchor


def _decel_distance(x: float) -> float:
    """∫₀ˣ (1 − smooth_step(y)) dy for x in [0, 1]: distance of a minimum-jerk stop (× v·T)."""
    x = min(1.0, max(0.0, x))
    return x - (2.5 * x**4 - 3.0 * x**5 + x**6)


def _hand_heading(times: Vec, hand_xy: Vec, min_speed_m_per_s: float = 0.05) -> Vec:
    """Direction of the hand's horizontal motion (n,), NaN where it moves slower than given."""
    vel = np.gradient(hand_xy, times, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    return np.where(speed >= min_speed_m_per_s, heading, np.nan)


def _turn_towards(current: float, want: float, dt_s: float) -> float:
    limit = TURN_RATE_MAX_RAD_PER_S * dt_s
    return current + max(-limit, min(limit, _wrap(want - current)))


def _body_path(traj: Trajectory, hand_xy: Vec) -> tuple[Vec, Vec]:
    """Anchor r (n, 2) and facing (n,) per frame: the tie to the hand (module docstring).

    Walking (a static taker until its stop; a dynamic one throughout) the anchor is
    HAND_AHEAD_WALK_M (dynamic: HAND_AHEAD_DYNAMIC_M, growing to WALK_ON_REACH_M over
    STOP_S after contact)
    behind the hand along the facing, and the facing turns towards the hand's direction of
    motion. A static taker's anchor then stops by a minimum-jerk deceleration and is held
    on a rope [HAND_NEAREST_M, STAND_REACH_M], facing the hand.
    """
    person = traj.meta["person"]
    speed = float(person["speed_m_per_s"])
    dynamic = bool(person["dynamic"])
    times = traj.arrays["frame_time_s"]
    n = len(times)
    k_contact = _contact_frame(traj, np.column_stack([hand_xy, np.zeros(n)]))
    heading = float(person["heading_rad"])
    moving = _hand_heading(times, hand_xy)
    anchor = np.empty((n, 2))
    facing = np.empty(n)
    facing[0] = heading + math.pi
    stop_from = n
    if not dynamic:
        # Decelerate over STOP_S so as to stand still when the reach starts (the hand
        # reach_distance_m from its contact point), STOP_S·s/2 short of where walking on
        # would have put the body.
        trigger_m = float(person["reach_distance_m"]) + speed * STOP_S
        to_contact = np.linalg.norm(hand_xy[: k_contact + 1] - hand_xy[k_contact], axis=1)
        close = np.flatnonzero(to_contact <= trigger_m)
        if close.size:
            stop_from = max(1, int(close[0]))
    stop_dir = np.zeros(2)
    for k in range(n):
        dt = float(times[k] - times[k - 1]) if k else 0.0
        if k < stop_from:  # walking, the hand held out ahead
            if k and not math.isnan(moving[k]):
                facing[k] = _turn_towards(facing[k - 1], float(moving[k]), dt)
            elif k:
                facing[k] = facing[k - 1]
            ahead = HAND_AHEAD_DYNAMIC_M if dynamic else HAND_AHEAD_WALK_M
            if dynamic and k > k_contact:
                x = (times[k] - times[k_contact]) / STOP_S
                ahead += (WALK_ON_REACH_M - HAND_AHEAD_DYNAMIC_M) * _smooth_step(x)
            anchor[k] = hand_xy[k] - ahead * np.array([math.cos(facing[k]), math.sin(facing[k])])
            continue
        if k == stop_from:
            lead = hand_xy[k_contact] - anchor[k - 1]
            stop_dir = lead / max(math.hypot(*lead), 1e-9)
        if times[k] - times[stop_from - 1] <= STOP_S:  # the stop
            x = (times[k] - times[stop_from - 1]) / STOP_S
            anchor[k] = anchor[stop_from - 1] + stop_dir * speed * STOP_S * _decel_distance(x)
        else:  # standing, pulling, stepping back: a rope to the hand
            anchor[k] = _rope(anchor[k - 1], hand_xy[k], HAND_NEAREST_M, STAND_REACH_M)
        to_hand = hand_xy[k] - anchor[k]
        if math.hypot(*to_hand) > 1e-3:
            facing[k] = _turn_towards(facing[k - 1], math.atan2(to_hand[1], to_hand[0]), dt)
        else:
            facing[k] = facing[k - 1]
    return anchor, facing


def _smooth_step(x: float) -> float:
    """Minimum-jerk step 10x³ − 15x⁴ + 6x⁵ on [0, 1] (0 below, 1 above)."""
    x = min(1.0, max(0.0, x))
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _keep_in_reach(pelvis_xy: Vec, facing: Vec, hand: Vec, body: Body) -> Vec:
    """Shift the pelvis (n, 2) towards the hand wherever the shoulder would be out of reach.

    "In reach": the right shoulder of the torso leaned forward by LEAN_MAX_RAD is within
    ARM_REACH_MARGIN of the arm's length of the hand, for every pelvis height in
    [standing − MAX_PELVIS_DIP_M, standing], so the gait may later choose any of them.
    """
    lean_ahead = body.torso_m * math.sin(LEAN_MAX_RAD)
    shoulder_xy = pelvis_xy + _rot(facing, (lean_ahead, -body.half_shoulder_m))
    top = body.stand_pelvis_z_m + body.torso_m * math.cos(LEAN_MAX_RAD)
    dz = np.maximum(np.abs(hand[:, 2] - top), np.abs(hand[:, 2] - (top - MAX_PELVIS_DIP_M)))
    reach = ARM_REACH_MARGIN * body.arm_length_m
    horizontal = np.sqrt(np.maximum(reach**2 - dz**2, 0.0))
    lead = hand[:, :2] - shoulder_xy
    dist = np.linalg.norm(lead, axis=1)
    excess = np.maximum(dist - horizontal, 0.0)
    return np.asarray(
        pelvis_xy + lead / np.maximum(dist, 1e-9)[:, None] * excess[:, None], dtype=np.float64
    )


def _lean(pelvis: Vec, facing: Vec, hand: Vec, body: Body) -> Vec:
    """Forward lean (n,) of the torso: the least that brings the shoulder to ARM_COMFORT.

    Searched on a 0.5° grid up to LEAN_MAX_RAD; where even that is not enough, the lean
    that brings the shoulder nearest the hand.
    """
    grid = np.radians(np.arange(0.0, math.degrees(LEAN_MAX_RAD) + 1e-9, 0.5))
    forward = _rot(facing, (1.0, 0.0))
    right = _rot(facing, (0.0, -body.half_shoulder_m))
    sx = (
        pelvis[:, None, :2]
        + right[:, None]
        + body.torso_m * np.sin(grid)[None, :, None] * forward[:, None]
    )
    sz = pelvis[:, None, 2] + body.torso_m * np.cos(grid)[None, :]
    dist = np.sqrt(np.sum((sx - hand[:, None, :2]) ** 2, axis=2) + (sz - hand[:, None, 2]) ** 2)
    ok = dist <= ARM_COMFORT * body.arm_length_m
    first = np.where(ok.any(axis=1), ok.argmax(axis=1), dist.argmin(axis=1))
    return np.asarray(grid[first], dtype=np.float64)


def _smoothed_speed(times: Vec, xy: Vec, half_window_s: float = 0.1) -> Vec:
    """Horizontal speed (n,) by central differences over ±half_window_s."""
    n = len(times)
    speed = np.zeros(n)
    for k in range(n):
        lo = int(np.searchsorted(times, times[k] - half_window_s))
        hi = min(n - 1, int(np.searchsorted(times, times[k] + half_window_s, side="right")) - 1)
        if hi > lo:
            speed[k] = float(np.linalg.norm(xy[hi] - xy[lo]) / (times[hi] - times[lo]))
    return speed
