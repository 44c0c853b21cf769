"""The person's whole figure for the replay: kinematics derived from the recorded taker hand.

The physics simulates only the person's hand (a box driven by a force-limited constraint,
sim/taker.py). Raters judge what they see, so the replay draws a whole person around that
hand: head, neck, torso, pelvis, both arms and both legs. Nothing here feeds back into the
physics; this module reads a recorded :class:`sim.trajectory.Trajectory` and returns joint
positions per recorded frame (pure numpy, no pybullet).

How the figure is placed, frame by frame (30 fps, `frame_time_s`):

1. The right hand IS the recorded hand (`body_pos_world[:, "taker_hand"]`), exactly.
2. The body follows the hand. An anchor point r on the body's right side (HAND_LATERAL_M
   right of the midline, directly behind the hand) is tied to the hand's horizontal position:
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
4. The right arm reaches the hand by analytic two-link IK, elbow pointing down and out; the
   left arm swings against the right leg (amplitude growing with speed).

Sources of the constants:
- Segment lengths and heights as fractions of body height H: Winter, D. A. (2009),
  Biomechanics and Motor Control of Human Movement, 4th ed., Fig. 4.1 (after Drillis &
  Contini 1966).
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

from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]

# -- anthropometry: Winter (2009) Fig. 4.1, fractions of body height H --------------------
HEAD_TOP_H = 1.000
CHIN_H = 0.870
SHOULDER_HEIGHT_H = 0.818
HIP_HEIGHT_H = 0.530  # greater trochanter
ANKLE_HEIGHT_H = 0.039
SHOULDER_WIDTH_H = 0.259  # bi-acromial
HIP_WIDTH_H = 0.191  # bi-trochanteric; hip joint centres taken half as far apart (ours)
UPPER_ARM_H = 0.186
FOREARM_H = 0.146
HAND_H = 0.108
THIGH_H = 0.245
SHANK_H = 0.246
FOOT_LENGTH_H = 0.152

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
STAND_KNEE = 0.985  # ours: standing hip-ankle distance (knees a little soft)
MAX_PELVIS_DIP_M = 0.25  # ours: the pelvis never sinks further below standing height
ARM_SWING_RAD_PER_M_PER_S = math.radians(20.0)  # ours: left arm swing amplitude per speed
ARM_SWING_MAX_RAD = math.radians(30.0)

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
WRIST_TO_PALM_FRACTION = 0.35  # of the hand's length: palm centre beyond the wrist
TOE_FRACTION = 0.75  # of the foot's length: toe joint ahead of the ankle
TOE_HEIGHT_M = 0.02

JOINT_NAMES: tuple[str, ...] = (
    "head",
    "neck",
    "chest",
    "pelvis",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "l_hand",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "r_hand",
    "l_hip",
    "l_knee",
    "l_ankle",
    "l_toe",
    "r_hip",
    "r_knee",
    "r_ankle",
    "r_toe",
)
_J = {name: i for i, name in enumerate(JOINT_NAMES)}


@dataclass(frozen=True)
class Body:
    """Body dimensions (m), all from the height by Winter's fractions (module docstring)."""

    height_m: float = 1.75

    @property
    def upper_arm_m(self) -> float:
        return UPPER_ARM_H * self.height_m

    @property
    def forearm_m(self) -> float:
        return FOREARM_H * self.height_m

    @property
    def wrist_to_palm_m(self) -> float:
        return WRIST_TO_PALM_FRACTION * HAND_H * self.height_m

    @property
    def arm_length_m(self) -> float:
        """Shoulder to palm centre (the recorded hand's origin) with the arm straight."""
        return self.upper_arm_m + self.forearm_m + self.wrist_to_palm_m

    @property
    def thigh_m(self) -> float:
        return THIGH_H * self.height_m

    @property
    def shank_m(self) -> float:
        return SHANK_H * self.height_m

    @property
    def leg_m(self) -> float:
        return self.thigh_m + self.shank_m

    @property
    def ankle_height_m(self) -> float:
        return ANKLE_HEIGHT_H * self.height_m

    @property
    def stand_pelvis_z_m(self) -> float:
        return self.ankle_height_m + STAND_KNEE * self.leg_m

    @property
    def torso_m(self) -> float:
        """Hip level to shoulder level."""
        return (SHOULDER_HEIGHT_H - HIP_HEIGHT_H) * self.height_m

    @property
    def neck_m(self) -> float:
        return (CHIN_H - SHOULDER_HEIGHT_H) * self.height_m

    @property
    def head_radius_m(self) -> float:
        return 0.5 * (HEAD_TOP_H - CHIN_H) * self.height_m * 0.8

    @property
    def half_shoulder_m(self) -> float:
        return 0.5 * SHOULDER_WIDTH_H * self.height_m

    @property
    def half_hip_m(self) -> float:
        return 0.25 * HIP_WIDTH_H * self.height_m

    @property
    def toe_m(self) -> float:
        return TOE_FRACTION * FOOT_LENGTH_H * self.height_m

    def limbs(self) -> tuple[tuple[str, str, float], ...]:
        """The segments drawn as cylinders: (joint_a, joint_b, radius_m) (ours, ∝ height).

        The torso is drawn as a box (torso_box_m) between pelvis and chest instead.
        """
        k = self.height_m / 1.75
        return tuple(
            (a, b, r * k)
            for a, b, r in (
                ("chest", "neck", 0.05),
                ("l_shoulder", "r_shoulder", 0.06),
                ("l_shoulder", "l_elbow", 0.045),
                ("l_elbow", "l_wrist", 0.037),
                ("r_shoulder", "r_elbow", 0.045),
                ("r_elbow", "r_wrist", 0.037),
                ("l_hip", "l_knee", 0.07),
                ("l_knee", "l_ankle", 0.05),
                ("l_ankle", "l_toe", 0.04),
                ("r_hip", "r_knee", 0.07),
                ("r_knee", "r_ankle", 0.05),
                ("r_ankle", "r_toe", 0.04),
            )
        )

    def torso_box_m(self) -> tuple[float, float, float]:
        """(width, depth, height) of the torso box, from below the hips to the shoulders."""
        k = self.height_m / 1.75
        return (0.32 * k, 0.2 * k, self.torso_m + 0.1 * k)

    def joint_spheres(self) -> tuple[tuple[str, float], ...]:
        """Joints drawn as spheres: (joint, radius_m). Head and hands are skin (ours)."""
        k = self.height_m / 1.75
        others = tuple(
            (j, r * k)
            for j, r in (
                ("l_hand", 0.045),
                ("r_wrist", 0.037),
                ("l_shoulder", 0.06),
                ("r_shoulder", 0.06),
                ("l_elbow", 0.042),
                ("r_elbow", 0.042),
                ("l_knee", 0.055),
                ("r_knee", 0.055),
            )
        )
        return (("head", self.head_radius_m), *others)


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


def step_length_m(speed_m_per_s: float) -> float:
    """Step length L = √(WR · v) for walking speed v (walk ratio WR; module docstring)."""
    return math.sqrt(WALK_RATIO_M_S * max(speed_m_per_s, 0.0))


def step_rate_hz(speed_m_per_s: float) -> float:
    """Steps per second √(v / WR), so that step length × step rate = v."""
    return math.sqrt(max(speed_m_per_s, 0.0) / WALK_RATIO_M_S)


def two_link_ik(root: Vec, target: Vec, len_a_m: float, len_b_m: float, pole: Vec) -> Vec:
    """Middle joint (n, 3) of a two-link chain root -> mid -> target, bent towards pole.

    root, target, pole: (n, 3). With d = |target − root| (clamped to the reachable range
    [|a − b|, a + b]) the law of cosines puts the middle joint at x = (a² − b² + d²) / 2d
    along the root-target line and h = √(a² − x²) off it, in the plane spanned by the line
    and the pole direction (the pole's part orthogonal to the line).
    """
    axis = target - root
    d = np.linalg.norm(axis, axis=1)
    n = axis / np.maximum(d, 1e-9)[:, None]
    d = np.clip(d, abs(len_a_m - len_b_m) + 1e-6, len_a_m + len_b_m - 1e-9)
    x = (len_a_m**2 - len_b_m**2 + d**2) / (2.0 * d)
    h = np.sqrt(np.maximum(len_a_m**2 - x**2, 0.0))
    side = pole - np.sum(pole * n, axis=1)[:, None] * n
    side /= np.maximum(np.linalg.norm(side, axis=1), 1e-9)[:, None]
    return np.asarray(root + x[:, None] * n + h[:, None] * side, dtype=np.float64)


def _rot(yaw_rad: Vec, local_xy: tuple[float, float]) -> Vec:
    """Body-frame horizontal vectors (x forward, y left) in the world: (n, 2)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x, y = local_xy
    return np.stack([c * x - s * y, s * x + c * y], axis=1)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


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


def figure_frames(traj: Trajectory, body: Body = Body()) -> FigureFrames:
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
