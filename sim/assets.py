"""Generated models: the LBR iiwa with a 3-finger hand in one URDF, the bottle, the taker's hand.

The hand is modelled on the Robotiq 3-finger adaptive gripper in "basic" (cylindrical)
mode: a palm and three fingers of three phalanges each. Finger A (the thumb) sits alone on
one side of the palm; fingers B and C sit side by side on the other, their scissor joints
fixed as they are in basic mode. All phalanx joints curl about axes parallel to the palm's
x axis, which is the bottle's long axis when it is held upright. Dimensions and masses are
those of the real gripper to within a few millimetres and grams (total 2.3 kg, 155 mm
maximum opening, phalanges 57 / 38 / 30 mm).

Hand frame H (the palm link): origin on the robot's flange, z_H out of the palm (the
approach axis), x_H along the fingers' curl axes, y_H from fingers B/C towards the thumb.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pybullet_data

IIWA_URDF = Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf"
ARM_JOINT_COUNT = 7
FLANGE_OFFSET_M = 0.045  # link-7 origin to the flange face, along link-7 z


@dataclass(frozen=True)
class PhalanxSpec:
    length_m: float
    mass_kg: float
    lower_rad: float
    upper_rad: float
    open_rad: float  # joint target at finger command 0 (spread wide)
    closed_rad: float  # joint target at finger command 255


PHALANGES: tuple[PhalanxSpec, ...] = (
    PhalanxSpec(0.057, 0.12, -0.35, 1.30, -0.30, 1.20),
    PhalanxSpec(0.038, 0.08, 0.00, 1.60, 0.00, 1.55),
    PhalanxSpec(0.030, 0.05, -0.60, 1.20, 0.00, 1.10),
)
PHALANX_WIDTH_M = 0.030  # along x_H
PHALANX_THICKNESS_M = 0.020  # along the curl direction
PALM_SIZE_M = (0.130, 0.140, 0.090)  # (x_H, y_H, z_H)
PALM_MASS_KG = 1.40
FINGER_BASE_Y_M = 0.062  # |y_H| of the finger bases
FINGER_BC_X_M = 0.035  # |x_H| of fingers B and C


@dataclass(frozen=True)
class FingerSpec:
    name: str
    base_x_m: float
    base_y_m: float
    curl_axis_sign: float  # +1 curls towards -y_H (the thumb), -1 towards +y_H


FINGERS: tuple[FingerSpec, ...] = (
    FingerSpec("a", 0.0, FINGER_BASE_Y_M, 1.0),
    FingerSpec("b", FINGER_BC_X_M, -FINGER_BASE_Y_M, -1.0),
    FingerSpec("c", -FINGER_BC_X_M, -FINGER_BASE_Y_M, -1.0),
)

HAND_MASS_KG = PALM_MASS_KG + len(FINGERS) * sum(p.mass_kg for p in PHALANGES)
FT_JOINT_NAME = "hand_ft_joint"
PALM_LINK_NAME = "hand_palm"


@dataclass(frozen=True)
class BottleSpec:
    """A 1.5 l PET water bottle, full: a cylinder."""

    radius_m: float = 0.045
    height_m: float = 0.31
    mass_kg: float = 1.55
    lateral_friction: float = 1.0
    # Where the hand holds it: the grasp band's centre sits this far below the bottle's
    # centre, so the top third is free for the person's hand.
    grasp_below_centre_m: float = 0.055
    # Where the person's hand closes: this far above the bottle's centre.
    taker_grip_above_centre_m: float = 0.10


BOTTLE = BottleSpec()
FINGER_FRICTION = 1.0


@dataclass(frozen=True)
class TakerHandSpec:
    """The person's hand as one rigid body (a box the size of a palm with closed fingers)."""

    size_m: tuple[float, float, float] = (0.09, 0.04, 0.10)
    mass_kg: float = 0.45


TAKER_HAND = TakerHandSpec()


def _box_inertia(mass: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (
        mass * (sy**2 + sz**2) / 12.0,
        mass * (sx**2 + sz**2) / 12.0,
        mass * (sx**2 + sy**2) / 12.0,
    )


def _box_link(
    name: str,
    mass: float,
    size: tuple[float, float, float],
    center: tuple[float, float, float],
    rgba: str,
) -> str:
    ixx, iyy, izz = _box_inertia(mass, *size)
    xyz = " ".join(f"{c:.6f}" for c in center)
    dims = " ".join(f"{s:.6f}" for s in size)
    return f"""
  <link name="{name}">
    <inertial><origin xyz="{xyz}" rpy="0 0 0"/><mass value="{mass:.6f}"/>
      <inertia ixx="{ixx:.8f}" ixy="0" ixz="0" iyy="{iyy:.8f}" iyz="0" izz="{izz:.8f}"/>
    </inertial>
    <visual><origin xyz="{xyz}" rpy="0 0 0"/><geometry><box size="{dims}"/></geometry>
      <material name="{name}_mat"><color rgba="{rgba}"/></material></visual>
    <collision><origin xyz="{xyz}" rpy="0 0 0"/><geometry><box size="{dims}"/></geometry>
    </collision>
  </link>"""


def finger_joint_names() -> list[str]:
    """Names of the 9 revolute finger joints, finger by finger, proximal first."""
    return [f"finger_{f.name}_joint_{i + 1}" for f in FINGERS for i in range(len(PHALANGES))]


def hand_urdf_fragment(parent_link: str) -> str:
    """URDF links and joints of the 3-finger hand, fixed to `parent_link` at the flange."""
    parts = [
        _box_link(
            PALM_LINK_NAME,
            PALM_MASS_KG,
            PALM_SIZE_M,
            (0.0, 0.0, PALM_SIZE_M[2] / 2),
            "0.25 0.25 0.28 1",
        ),
        f"""
  <joint name="{FT_JOINT_NAME}" type="fixed">
    <parent link="{parent_link}"/><child link="{PALM_LINK_NAME}"/>
    <origin xyz="0 0 {FLANGE_OFFSET_M}" rpy="0 0 0"/>
  </joint>""",
    ]
    for finger in FINGERS:
        parent = PALM_LINK_NAME
        origin = (finger.base_x_m, finger.base_y_m, PALM_SIZE_M[2])
        for i, phalanx in enumerate(PHALANGES):
            link = f"finger_{finger.name}_link_{i + 1}"
            parts.append(
                _box_link(
                    link,
                    phalanx.mass_kg,
                    (PHALANX_WIDTH_M, PHALANX_THICKNESS_M, phalanx.length_m),
                    (0.0, 0.0, phalanx.length_m / 2),
                    "0.15 0.15 0.15 1",
                )
            )
            xyz = " ".join(f"{c:.6f}" for c in origin)
            parts.append(f"""
  <joint name="finger_{finger.name}_joint_{i + 1}" type="revolute">
    <parent link="{parent}"/><child link="{link}"/>
    <origin xyz="{xyz}" rpy="0 0 0"/>
    <axis xyz="{finger.curl_axis_sign:.1f} 0 0"/>
    <limit effort="20" lower="{phalanx.lower_rad}" upper="{phalanx.upper_rad}" velocity="6"/>
    <dynamics damping="0.01"/>
  </joint>""")
            parent = link
            origin = (0.0, 0.0, phalanx.length_m)
    return "".join(parts)


def arm_with_hand_urdf() -> str:
    """The pybullet iiwa URDF with absolute mesh paths and the hand fixed to link 7."""
    text = IIWA_URDF.read_text()
    mesh_dir = IIWA_URDF.parent / "meshes"
    text = re.sub(r'filename="meshes/', f'filename="{mesh_dir}/', text)
    closing = text.rindex("</robot>")
    return text[:closing] + hand_urdf_fragment("lbr_iiwa_link_7") + "\n</robot>\n"
