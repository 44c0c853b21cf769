"""The person's proportions: body dimensions from the height, and the figure's joints.

What the replay's figure (sim/figure.py) knows about the person's body, and nothing about
how it moves: segment lengths and heights as fractions of the body height H, a few points
within the segments, the standing knee, the names of the figure's joints, and
:class:`Body`, which gives every dimension in metres for one height together with the
thicknesses the replay draws the segments with.

Sources of the constants:
- Segment lengths and heights as fractions of body height H: Winter, D. A. (2009),
  Biomechanics and Motor Control of Human Movement, 4th ed., Fig. 4.1 (after Drillis &
  Contini 1966).
- Everything marked "ours" below is a visual choice, not a measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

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

# -- standing (the gait's other constants are in sim.gait) ---------------------------
STAND_KNEE = 0.985  # ours: standing hip-ankle distance (knees a little soft)

# -- points within the segments (ours) ---------------------------------------------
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
