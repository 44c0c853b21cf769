"""Fingers a pull cannot push open: each phalanx's motor as a moving stop (ours).

The paper's controller sets the grip through finger position alone,
p = (G − F)·m + p_min, which assumes fingers that stay where they are commanded however
hard the person pulls: a position-controlled gripper whose motors a load does not drive
back (self-locking). Our torque-capped springs (sim/control.py) squeeze the bottle as the
gripper's force-limited position control does, but a pull of about 40 N drags the bottle
out through them at any command.

Here each phalanx joint j keeps its spring and gets a lower joint limit L_j, the motor's
position, that a load cannot move: a pull pushes the phalanx open only down to L_j; and an
upper limit U_j just past the command, so that the motor drives the phalanx open when the
command opens (by the limit's constraint, not the spring's capped torque). With q_j the
phalanx angle, q_t,j the command's angle (q_open + (q_closed − q_open)·p/255) and s the
slack LOCK_SLACK_RAD, each physics step:

    L_j ← max(L_j, q_j − s)   while q_t,j > q_j  (the motor follows a closing finger)
    L_j ← max(min(L_j, q_t,j), lower_j)          (the command alone opens it)
    U_j ← min(q_t,j + s, upper_j)

(lower_j, upper_j the joint's own range). The spring still sets the squeeze, and the finger
law alone lets the bottle go: the phalanges open past where they hold the bottle only once
the command is below it. A phalanx that starts more than s past the command (the settled
grasp leaves finger a's distal one 9 mrad past the holding command) is set back on the
first step. Joint
limits are solved as constraints in PyBullet (changeDynamics jointLowerLimit, measured
here to act at run time), which keeps the stop stiff without the chatter of a stiff motor
on 50-120 g phalanges at 240 Hz (docs/world.md#fingers-a-pull-cannot-open).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from pybullet_utils.bullet_client import BulletClient

from sim import assets

Vec = npt.NDArray[np.float64]

# How far a phalanx held by its stop can be pushed open from where it last closed: the
# play of the gear train (ours).
LOCK_SLACK_RAD = 0.01
# A limit is sent to PyBullet only when it moved more than this.
LOCK_RESEND_RAD = 1e-4
UPPER_RAD = np.array([p.upper_rad for p in assets.PHALANGES] * len(assets.FINGERS))
LOWER_RAD = np.array([p.lower_rad for p in assets.PHALANGES] * len(assets.FINGERS))


class FingerLock:
    """The moving limits of one hand's phalanges (module docstring): the stops L (9,) rad a
    pull cannot move, and the upper limits just past the command that drive them open."""

    def __init__(self, client: BulletClient, robot: int, finger_joints: list[int]) -> None:
        self.client = client
        self.robot = robot
        self.joints = finger_joints
        self.stop_rad: Vec | None = None
        self.sent_rad = LOWER_RAD.copy()
        self.sent_upper_rad = UPPER_RAD.copy()

    def update(self, q_target_rad: Vec, q_rad: Vec) -> Vec:
        """Move the stops for command angles q_t (9,) and phalanx angles q (9,); return L."""
        if self.stop_rad is None:
            self.stop_rad = np.minimum(q_rad - LOCK_SLACK_RAD, q_target_rad)
        closing = q_target_rad > q_rad
        stop = np.where(closing, np.maximum(self.stop_rad, q_rad - LOCK_SLACK_RAD), self.stop_rad)
        stop = np.maximum(np.minimum(stop, q_target_rad), LOWER_RAD)
        self.stop_rad = stop
        # The motor also drives the phalanx open: no further closed than its command.
        upper = np.minimum(q_target_rad + LOCK_SLACK_RAD, UPPER_RAD)
        for j, joint in enumerate(self.joints):
            if (
                abs(stop[j] - self.sent_rad[j]) > LOCK_RESEND_RAD
                or abs(upper[j] - self.sent_upper_rad[j]) > LOCK_RESEND_RAD
            ):
                self.client.changeDynamics(
                    self.robot,
                    joint,
                    jointLowerLimit=float(stop[j]),
                    jointUpperLimit=float(upper[j]),
                )
                self.sent_rad[j] = stop[j]
                self.sent_upper_rad[j] = upper[j]
        return stop
