"""The person's whole figure for the replay: kinematics derived from the recorded taker hand.

The physics simulates only the person's hand (a box driven by a force-limited constraint,
sim/taker.py). Raters judge what they see, so the replay draws a whole person around that
hand: head, neck, torso, pelvis, both arms and both legs. Nothing here feeds back into the
physics; this module reads a recorded :class:`sim.trajectory.Trajectory` and returns joint
positions per recorded frame (pure numpy, no pybullet). Its parts live in modules of one
job each, which this module puts together (the pelvis height, the torso, both arms, the
legs' joints) and whose public names it re-exports (`__all__`):

- sim/anthropometry.py: the person's proportions, :class:`Body` and the joint names;
- sim/body_path.py: step 2 below, the body's path tied to the hand (the rope, turning,
  the stop, keep-in-reach, the lean) and the pelvis's speed;
- sim/gait.py: step 3, the legs (step length and rate, foot placement, stance and swing);
- sim/figure_geometry.py: the two-link IK of step 4 (and of the knees), body-frame helpers.

How the figure is placed, frame by frame (30 fps, `frame_time_s`):

1. The right hand IS the recorded hand (`body_pos_world[:, "taker_hand"]`), exactly.
2. The body follows the hand (sim/body_path.py). An anchor point r on the body's right side
   (HAND_LATERAL_M right of the midline, directly behind the hand) is tied to the hand's
   horizontal position:
   - walking (a static taker's approach; a dynamic taker throughout): rigidly, the hand
     HAND_AHEAD_WALK_M ahead of r along the facing (dynamic: HAND_AHEAD_DYNAMIC_M, growing
     to WALK_ON_REACH_M after contact), the facing turning towards the hand's direction of
     motion; so on a straight walk the pelvis moves exactly at the hand's speed, the
     context speed s, and a dynamic taker turns round (at most TURN_RATE_MAX_RAD_PER_S) and
     walks on after the grasp;
   - a static taker (s < 0.35 m/s, sim.taker) decelerates (minimum jerk, over STOP_S) so as to stand
     still when the hand is reach_distance_m from its contact point, i.e. when the taker's
     reach starts, and stands while the arm reaches, facing the hand and so the bottle;
     from then on the tie is a rope: the body stays put while the hand is between
     HAND_NEAREST_M and STAND_REACH_M from r and is pushed or pulled only beyond.
   The torso leans forward (up to LEAN_MAX_RAD) when the hand is farther than ARM_COMFORT
   of the arm's length from the shoulder. Last, the body is shifted towards the hand
   wherever even the fully leaned shoulder would be out of reach (ARM_REACH_MARGIN of the
   arm's length, for any pelvis height the gait may choose).
3. The legs walk the pelvis path. A gait phase advances at the stride rate that the walk
   ratio gives for the pelvis's current speed; at each scheduled lift a foot swings
   (STANCE_FRACTION of the cycle planted, the rest in swing, MIN_SWING_S to MAX_SWING_S)
   to where its hip will be at mid-stance (at most MID_STANCE_AHEAD_MAX_S after landing),
   or stays put when that is within STEP_MIN_M of where it stands (within STAND_STANCE_M
   when the body will stand when it lands: a person who stops stays in a short stride
   stance, and a stopping step ends as the body stops). While the body stands the phase
   waits just short of the next lift, so the first step comes as the body moves off
   again. A planted foot never moves. The pelvis sits as high as both legs allow (knees
   never over-stretch), which gives the gait's dip in double support (walking, about 2 cm
   at 0.2 m/s, 3 cm at 0.4 m/s, 12 cm at 1.0 m/s, 14 cm at 1.2 m/s; up to 22 cm in a fast
   walker's turn: no heel rise or toe-off is modelled, so fast walkers look crouched).
   The feet are placed in sim/gait.py; the pelvis height and the leg joints here.
4. The right arm reaches the hand by analytic two-link IK (sim/figure_geometry.py), elbow
   pointing down and out; the left arm swings against the right leg (amplitude growing
   with speed).

Sources of the constants: the body's proportions (Winter 2009) in sim/anthropometry.py,
the gait's (Sekiya & Nagasaki 1998; Perry & Burnfield 2010) in sim/gait.py, each cited in
its module's docstring. Everything marked "ours" in these modules is a visual choice, not a
measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim.anthropometry import JOINT_NAMES, TOE_HEIGHT_M, Body
from sim.body_path import (
    HAND_LATERAL_M,
    STOP_S,
    _body_path,
    _keep_in_reach,
    _lean,
    _smoothed_speed,
)
from sim.figure_geometry import _rot, two_link_ik
from sim.gait import (
    ARM_SWING_MAX_RAD,
    ARM_SWING_RAD_PER_M_PER_S,
    KNEE_STRAIGHT,
    MAX_PELVIS_DIP_M,
    STANCE_FRACTION,
    _feet,
    step_length_m,
    step_rate_hz,
)
from sim.trajectory import Trajectory

# What callers import from here (the replay modules and the tests in tests/sim): the entry
# point and its frames, the body, and the constants and laws the tests check.
__all__ = [
    "JOINT_NAMES",
    "STANCE_FRACTION",
    "STOP_S",
    "Body",
    "FigureFrames",
    "figure_frames",
    "step_length_m",
    "step_rate_hz",
    "two_link_ik",
]

Vec = npt.NDArray[np.float64]
_J = {name: i for i, name in enumerate(JOINT_NAMES)}


@dataclass(frozen=True)
class FigureFrames:
    """The figure at every recorded frame (n_frames at the trajectory's frame times).

    joint_pos_world: (n_frames, n_joints, 3), world frame (m), columns named by joint_names.
    pelvis_pos_world: (n_frames, 3). facing_rad: (n_frames,) torso yaw from +x (world).
    torso_pitch_rad: (n_frames,) forward lean of the torso (a reach beyond comfort).
    foot_planted: (n_frames, 2) bool, (left, right). pelvis_speed_m_per_s: (n_frames,)
    horizontal, smoothed over ±0.1 s. limbs: (joint_a, joint_b, radius_m) drawn as cylinders.
    """

    time_s: Vec
    joint_names: tuple[str, ...]
    joint_pos_world: Vec
    pelvis_pos_world: Vec
    facing_rad: Vec
    torso_pitch_rad: Vec
    foot_planted: npt.NDArray[np.bool_]
    pelvis_speed_m_per_s: Vec
    limbs: tuple[tuple[str, str, float], ...]
    body: Body

    def joint(self, name: str) -> Vec:
        """One joint's positions (n_frames, 3)."""
        return self.joint_pos_world[:, self.joint_names.index(name)]


def figure_frames(traj: Trajectory, body: Body = Body()) -> FigureFrames:  # noqa: B008 - frozen
    """The whole figure at every recorded frame of traj (see the module docstring)."""
    times = np.asarray(traj.arrays["frame_time_s"], dtype=np.float64)
    hand = np.asarray(
        traj.arrays["body_pos_world"][:, traj.body_names.index("taker_hand")], dtype=np.float64
    )
    n = len(times)
    person = traj.meta["person"]
    heading = float(person["heading_rad"])
    approach = -np.array([math.cos(heading), math.sin(heading)])

    anchor, facing = _body_path(traj, hand[:, :2])
    pelvis_xy = anchor + _rot(facing, (0.0, HAND_LATERAL_M))
    pelvis_xy = _keep_in_reach(pelvis_xy, facing, hand, body)
    speed = _smoothed_speed(times, pelvis_xy)
    ground, lift, foot_yaw, planted = _feet(
        times, pelvis_xy, facing, speed, body, approach * float(person["speed_m_per_s"])
    )

    # Pelvis height: as high as both legs reach (never above standing height).
    ankle = np.concatenate([ground, (body.ankle_height_m + lift)[:, :, None]], axis=2)
    hip_xy = np.stack(
        [
            pelvis_xy + _rot(facing, (0.0, body.half_hip_m)),
            pelvis_xy + _rot(facing, (0.0, -body.half_hip_m)),
        ],
        axis=1,
    )
    horizontal = np.linalg.norm(hip_xy - ground, axis=2)
    leg = KNEE_STRAIGHT * body.leg_m
    reachable = ankle[:, :, 2] + np.sqrt(np.maximum(leg**2 - horizontal**2, 0.0))
    pelvis_z = np.clip(
        reachable.min(axis=1), body.stand_pelvis_z_m - MAX_PELVIS_DIP_M, body.stand_pelvis_z_m
    )
    pelvis = np.column_stack([pelvis_xy, pelvis_z])

    joints = np.zeros((n, len(JOINT_NAMES), 3))

    def put(name: str, value: Vec) -> None:
        joints[:, _J[name]] = value

    def lift_xy(xy: Vec, z: Vec | float) -> Vec:
        return np.column_stack([xy, np.broadcast_to(z, (n,))])

    up = np.array([0.0, 0.0, 1.0])
    forward = lift_xy(_rot(facing, (1.0, 0.0)), 0.0)
    left = lift_xy(_rot(facing, (0.0, 1.0)), 0.0)
    pitch = _lean(pelvis, facing, hand, body)
    spine = np.sin(pitch)[:, None] * forward + np.cos(pitch)[:, None] * up
    chest = pelvis + spine * body.torso_m
    neck = chest + spine * body.neck_m
    put("pelvis", pelvis)
    put("chest", chest)
    put("neck", neck)
    put("head", neck + spine * (body.head_radius_m * 1.05))

    # Right arm: shoulder -> elbow -> wrist -> the recorded hand.
    r_shoulder = chest - left * body.half_shoulder_m
    to_shoulder = r_shoulder - hand
    wrist = hand + to_shoulder / np.linalg.norm(to_shoulder, axis=1)[:, None] * body.wrist_to_palm_m
    pole = -up + 0.7 * (-left) - 0.2 * forward
    put("r_shoulder", r_shoulder)
    put("r_elbow", two_link_ik(r_shoulder, wrist, body.upper_arm_m, body.forearm_m, pole))
    put("r_wrist", wrist)
    put("r_hand", hand)

    # Left arm: swings against the left leg (forward when the right foot is ahead).
    l_shoulder = chest + left * body.half_shoulder_m
    stride = np.array([max(step_length_m(float(v)), 0.05) for v in speed])
    ahead = np.sum((ground[:, 1] - ground[:, 0]) * forward[:, :2], axis=1)
    amplitude = np.minimum(ARM_SWING_RAD_PER_M_PER_S * speed, ARM_SWING_MAX_RAD)
    swing = amplitude * np.clip(ahead / stride, -1.0, 1.0)
    upper_dir = np.sin(swing)[:, None] * forward - np.cos(swing)[:, None] * up + 0.08 * left
    upper_dir /= np.linalg.norm(upper_dir, axis=1)[:, None]
    bend = np.radians(15.0) + 0.5 * np.maximum(swing, 0.0)
    fore_angle = swing + bend
    fore_dir = (
        np.sin(fore_angle)[:, None] * forward - np.cos(fore_angle)[:, None] * up + 0.05 * left
    )
    fore_dir /= np.linalg.norm(fore_dir, axis=1)[:, None]
    l_elbow = l_shoulder + upper_dir * body.upper_arm_m
    l_wrist = l_elbow + fore_dir * body.forearm_m
    put("l_shoulder", l_shoulder)
    put("l_elbow", l_elbow)
    put("l_wrist", l_wrist)
    put("l_hand", l_wrist + fore_dir * body.wrist_to_palm_m)

    # Legs: hip -> knee (bending forward) -> ankle over the foot's floor point -> toe.
    for j, prefix in enumerate(("l_", "r_")):
        hip = lift_xy(hip_xy[:, j], pelvis_z)
        # A foot the leg cannot reach (the pelvis held up by MAX_PELVIS_DIP_M) is drawn
        # where the straightened leg ends, so no limb is stretched.
        to_ankle = ankle[:, j] - hip
        length = np.linalg.norm(to_ankle, axis=1)
        longest = body.thigh_m + body.shank_m - 1e-6
        ankle_j = np.where(
            (length > longest)[:, None],
            hip + to_ankle * (longest / np.maximum(length, 1e-9))[:, None],
            ankle[:, j],
        )
        foot_fwd = lift_xy(np.column_stack([np.cos(foot_yaw[:, j]), np.sin(foot_yaw[:, j])]), 0.0)
        sign = 1.0 if j == 0 else -1.0
        knee = two_link_ik(hip, ankle_j, body.thigh_m, body.shank_m, foot_fwd + 0.1 * sign * left)
        toe = ankle_j + foot_fwd * body.toe_m
        toe[:, 2] = TOE_HEIGHT_M + lift[:, j]
        put(prefix + "hip", hip)
        put(prefix + "knee", knee)
        put(prefix + "ankle", ankle_j)
        put(prefix + "toe", toe)

    return FigureFrames(
        time_s=times,
        joint_names=JOINT_NAMES,
        joint_pos_world=joints,
        pelvis_pos_world=pelvis,
        facing_rad=facing,
        torso_pitch_rad=pitch,
        foot_planted=planted,
        pelvis_speed_m_per_s=speed,
        limbs=body.limbs(),
        body=body,
    )
