"""Outcome of one handover, computed from the recorded arrays and the trial's events.

Definitions (all times in seconds from the start of the trial):
- reach start: the person's hand first comes within REACH_ZONE_M of the bottle's grip point;
- first contact: the person's grip closes on the bottle;
- release: the robot's fingers and palm stop touching the bottle (for at least 50 ms);
- contact_to_release_s = release − first contact (the real robot: 0.16-0.46 s);
- handover_duration_s = release − reach start (the real robot: 0.4-1.0 s, a few up to 2 s);
- peak_human_force_n: peak of ‖F_human‖ as the wrist F/T sensor measures it (real: 24-74 N):
  the pull it took to get the bottle (once the grip gives way the force falls);
- peak_bottle_jerk_m_per_s3: peak ‖d³x/dt³‖ of the bottle's centre, low-passed at 15 Hz;
- robot_displacement_m: the palm's largest distance from where it started;
- grasp_offset_m: how far to the side of the bottle's axis (across the approach) the
  person's hand was when its grip closed (it grows with the speed times the person's
  reaction delay; sim/taker.py);
- bottle_slip_in_grip_m: the farthest the bottle slid in the person's closed grip (a hand
  that could not hold what the robot let go of: the bottle slips, and past
  sim.taker.GRIP_SLIP_OFF_M it falls).

Failure kinds, first match wins: tracking_lost (the robot lost the hand and stopped taking
part), collision (the person's hand struck the robot), dropped (the bottle fell),
not_released (the person gave up, or time ran out, before the robot let go).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.signal import butter, filtfilt

REACH_ZONE_M = 0.30
JERK_CUTOFF_HZ = 15.0
FAILURE_KINDS = ("tracking_lost", "collision", "dropped", "not_released")


@dataclass(frozen=True)
class Events:
    """Moments of a trial (s), None when they did not happen."""

    context_time_s: float | None = None
    reach_start_s: float | None = None
    first_contact_s: float | None = None
    release_s: float | None = None
    gave_up_s: float | None = None
    drop_s: float | None = None
    collision_s: float | None = None
    track_lost_s: float | None = None


@dataclass(frozen=True)
class Metrics:
    """What a rater's judgement plausibly depends on. SI units; None where undefined."""

    success: bool
    failure_kind: str | None
    context_true_m_per_s: float
    context_estimated_m_per_s: float | None
    dynamic: bool
    contact_to_release_s: float | None
    handover_duration_s: float | None
    peak_human_force_n: float
    peak_bottle_jerk_m_per_s3: float
    robot_displacement_m: float
    robot_peak_speed_m_per_s: float
    bottle_max_tilt_rad: float
    taker_speed_kept_ratio: float | None
    grasp_offset_m: float | None
    bottle_slip_in_grip_m: float
    duration_s: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def failure_kind(events: Events) -> str | None:
    if events.track_lost_s is not None:
        return "tracking_lost"
    if events.collision_s is not None:
        return "collision"
    if events.drop_s is not None:
        return "dropped"
    if events.release_s is None or events.gave_up_s is not None:
        return "not_released"
    return None


def peak_jerk(
    time_s: npt.NDArray[np.float64], pos_world: npt.NDArray[np.float64], window: tuple[float, float]
) -> float:
    """Peak ‖jerk‖ (m/s³) of pos (n, 3) sampled at uniform times (n,) inside window.

    The position is low-passed (2nd-order Butterworth at JERK_CUTOFF_HZ, zero phase), then
    differentiated three times by central differences.
    """
    if len(time_s) < 16:
        return 0.0
    dt = float(time_s[1] - time_s[0])
    b, a = butter(2, JERK_CUTOFF_HZ * 2.0 * dt)
    smooth = filtfilt(b, a, pos_world, axis=0)
    jerk = np.gradient(np.gradient(np.gradient(smooth, dt, axis=0), dt, axis=0), dt, axis=0)
    mask = (time_s >= window[0]) & (time_s <= window[1])
    if not mask.any():
        return 0.0
    return float(np.max(np.linalg.norm(jerk[mask], axis=1)))


def _speeds(
    time_s: npt.NDArray[np.float64], pos: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    if len(time_s) < 2:
        return np.zeros(len(time_s))
    return np.asarray(np.linalg.norm(np.gradient(pos, time_s, axis=0), axis=1))


def compute_metrics(
    arrays: dict[str, npt.NDArray[Any]],
    events: Events,
    *,
    context_true: float,
    context_estimated: float | None,
    dynamic: bool,
    grasp_offset_m: float | None = None,
    bottle_slip_in_grip_m: float = 0.0,
) -> Metrics:
    """Metrics from a trajectory's arrays (see sim/trajectory.py) and its events; the grasp's
    offset and slip come from the person's grip (sim/taker.py)."""
    t = arrays["step_time_s"]
    end = float(t[-1]) if len(t) else 0.0
    kind = failure_kind(events)
    # The handover's window: from the reach (the whole trial if the person never reached)
    # to just after the release (or the end).
    start = events.reach_start_s if events.reach_start_s is not None else 0.0
    stop = events.release_s if events.release_s is not None else end
    window = (start, min(end, stop + 0.3))
    in_window = (t >= window[0]) & (t <= window[1])
    force = arrays["human_force_n"]
    peak_force = float(force[in_window].max()) if in_window.any() else 0.0
    palm = arrays["palm_pos_world"]
    displacement = float(np.max(np.linalg.norm(palm - palm[0], axis=1))) if len(palm) else 0.0
    palm_speed = _speeds(t, palm)
    tilt = 0.0
    quats = arrays["body_quat_xyzw"]
    if len(quats):
        bottle_col = 0  # the bottle is the first body of every recording
        x, y, _, _ = (quats[:, bottle_col, i] for i in range(4))
        # tilt of the body's z axis from the world's: cos θ = 1 − 2(x² + y²)
        tilt = float(np.max(np.arccos(np.clip(1.0 - 2.0 * (x**2 + y**2), -1.0, 1.0))))
    kept = None
    if dynamic and events.first_contact_s is not None:
        hand_speed = _speeds(t, arrays["taker_hand_pos_world"])
        span = (t >= events.first_contact_s) & (t <= stop)
        if span.any() and context_true > 0:
            kept = float(np.clip(hand_speed[span].min() / context_true, 0.0, math.inf))

    def diff(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None or kind is not None else float(a - b)

    return Metrics(
        success=kind is None,
        failure_kind=kind,
        context_true_m_per_s=float(context_true),
        context_estimated_m_per_s=context_estimated,
        dynamic=dynamic,
        contact_to_release_s=diff(events.release_s, events.first_contact_s),
        handover_duration_s=diff(events.release_s, events.reach_start_s),
        peak_human_force_n=peak_force,
        peak_bottle_jerk_m_per_s3=peak_jerk(t, arrays["bottle_pos_world"], window),
        robot_displacement_m=displacement,
        robot_peak_speed_m_per_s=float(palm_speed.max()) if len(palm_speed) else 0.0,
        bottle_max_tilt_rad=tilt,
        taker_speed_kept_ratio=kept,
        grasp_offset_m=grasp_offset_m,
        bottle_slip_in_grip_m=float(bottle_slip_in_grip_m),
        duration_s=end,
    )
