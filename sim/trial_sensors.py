"""The robot's own sensors during a trial: joint encoders, palm pose, wrist F/T, human force.

One job: read what the robot measures each physics step and filter it. Positions are in
metres in the world frame, rotations are 3×3 matrices world ← palm, forces in newtons.
The wrist F/T reading is the reaction on the hand, turned from the sensor frame into the
world and tared for the hand's own weight; the human's force is its distance from the
bottle's weight, low-passed with the time constant FORCE_FILTER_TIME_CONSTANT_S.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from pybullet_utils.bullet_client import BulletClient

from sim import assets, world

Vec = npt.NDArray[np.float64]

G_BOTTLE_N = assets.BOTTLE.mass_kg * world.GRAVITY_M_PER_S2
FORCE_FILTER_TIME_CONSTANT_S = 0.015
HAND_WEIGHT_WORLD_N = np.array([0.0, 0.0, assets.HAND_MASS_KG * world.GRAVITY_M_PER_S2])


@dataclass(frozen=True)
class RobotReading:
    """The robot's state at the start of one physics step."""

    q_rad: Vec  # (n_movable,) joint angles of the movable joints, arm first
    qd_rad_per_s: Vec  # (n_movable,)
    palm_quat_xyzw: tuple[float, float, float, float]  # palm orientation, world frame
    palm_pos_world: Vec  # (3,) m
    r_world_palm: Vec  # (3, 3) rotation world ← palm
    bottle_pos_world: Vec  # (3,) m, the bottle's centre


def read_robot(client: BulletClient, w: world.World) -> RobotReading:
    """Joint states, the palm's pose and the bottle's position, in that order of calls."""
    joint_states = client.getJointStates(w.robot, w.movable_joints)
    q = np.array([s[0] for s in joint_states])
    qd = np.array([s[1] for s in joint_states])
    # computeForwardKinematics: without it PyBullet returns the pose from before the
    # last step.
    palm_state = client.getLinkState(w.robot, w.palm_link, computeForwardKinematics=1)
    pos_palm = np.array(palm_state[4])
    r_palm = np.array(client.getMatrixFromQuaternion(palm_state[5])).reshape(3, 3)
    bottle_pos = np.array(client.getBasePositionAndOrientation(w.bottle)[0])
    return RobotReading(
        q_rad=q,
        qd_rad_per_s=qd,
        palm_quat_xyzw=palm_state[5],
        palm_pos_world=pos_palm,
        r_world_palm=r_palm,
        bottle_pos_world=bottle_pos,
    )


def read_wrist(client: BulletClient, w: world.World, r_world_palm: Vec) -> tuple[Vec, Any]:
    """The load on the wrist F/T in the world frame (3,) N, and the raw 6-axis reading.

    The raw reading is PyBullet's joint reaction (Fx, Fy, Fz, Mx, My, Mz) in the sensor
    frame (N, N·m).
    """
    ft = client.getJointState(w.robot, w.ft_joint)[2]
    f_load = r_world_palm @ np.array(ft[:3]) - HAND_WEIGHT_WORLD_N
    return f_load, ft


class HumanForceFilter:
    """F_human (N): ‖load − bottle weight‖, first-order low-passed, starting from 0 N."""

    def __init__(self, dt_s: float) -> None:
        self.alpha = dt_s / (FORCE_FILTER_TIME_CONSTANT_S + dt_s)
        self.force_n = 0.0

    def update(self, f_load_world_n: Vec) -> float:
        """Feed one wrist load (3,) N in the world frame; return the filtered force (N)."""
        fx, fy, fz = f_load_world_n
        f_human_raw = math.sqrt(fx * fx + fy * fy + (fz - G_BOTTLE_N) ** 2)
        self.force_n += self.alpha * (f_human_raw - self.force_n)
        return self.force_n
