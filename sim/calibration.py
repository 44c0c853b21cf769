"""Calibration of p_min: the finger position that barely holds the object.

The routine the paper describes for its robot, run in simulation: hold the arm still at the
handover pose, close the fingers at a constant command p, wait HOLD_S, and see whether the
bottle slipped more than SLIP_TOLERANCE_M. Bisection over p in [0, 255] finds the lowest
command that still holds, to within TOLERANCE_COUNTS.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pybullet
from pybullet_utils.bullet_client import BulletClient

from sim import control, world

HOLD_S = 1.0
SLIP_TOLERANCE_M = 0.01
TOLERANCE_COUNTS = 1.0


def command_held_hand(
    client: BulletClient,
    w: world.World,
    target_rad: npt.NDArray[np.float64],
    caps_nm: npt.NDArray[np.float64],
) -> None:
    """Send the fingers' targets (9,) rad with force caps (9,) N·m, and hold the arm at
    home with PyBullet's position motors: a hand held still, for one physics step."""
    client.setJointMotorControlArray(
        w.robot,
        w.finger_joints,
        pybullet.POSITION_CONTROL,
        targetPositions=target_rad.tolist(),
        forces=caps_nm.tolist(),
    )
    client.setJointMotorControlArray(
        w.robot,
        w.arm_joints,
        pybullet.POSITION_CONTROL,
        targetPositions=w.home_q_rad.tolist(),
        forces=[300.0] * len(w.arm_joints),
    )


def hold_still(w: world.World, p_counts: float, steps: int) -> npt.NDArray[np.float64]:
    """Hold the arm at home (position motors) and the fingers at command p for `steps`.

    Returns the phalanx angles (9,) at the end.
    """
    client = w.client
    fingers = control.FingerDrive()
    q = np.zeros(len(w.finger_joints))
    for _ in range(steps):
        q = np.array([s[0] for s in client.getJointStates(w.robot, w.finger_joints)])
        command_held_hand(client, w, *fingers.command(p_counts, q))
        client.stepSimulation()
    return q


def bottle_slip_m(p_counts: float, hold_s: float = HOLD_S) -> float:
    """How far (m) the bottle slides in the grasp in hold_s at constant finger command p."""
    with world.fresh_world() as w:
        start = np.array(w.client.getBasePositionAndOrientation(w.bottle)[0])
        hold_still(w, p_counts, round(hold_s / world.TIME_STEP_S))
        end = np.array(w.client.getBasePositionAndOrientation(w.bottle)[0])
        return float(np.linalg.norm(end - start))


def calibrate_p_min(low: float = 0.0, high: float = control.FINGER_COUNTS_MAX) -> float:
    """The lowest finger command (counts) that holds the bottle, by bisection."""
    if bottle_slip_m(high) > SLIP_TOLERANCE_M:
        raise RuntimeError(f"even a fully closed hand (p = {high:g}) does not hold the bottle")
    while high - low > TOLERANCE_COUNTS:
        mid = 0.5 * (low + high)
        if bottle_slip_m(mid) <= SLIP_TOLERANCE_M:
            high = mid
        else:
            low = mid
    return high
