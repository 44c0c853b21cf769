"""One simulated world on a client passed in: floor, arm with hand, bottle, the taker's hand.

World frame: z up, the robot's base on a 0.5 m pedestal at the origin, x towards the person
who takes the bottle, y to the robot's left. Physics at 240 Hz.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from sim import assets

PHYSICS_HZ = 240
TIME_STEP_S = 1.0 / PHYSICS_HZ
GRAVITY_M_PER_S2 = 9.81
ROBOT_BASE_POS_WORLD = (0.0, 0.0, 0.5)
# Where the bottle's centre is at the start of a trial (the handover position).
BOTTLE_HOME_POS_WORLD = np.array([0.70, 0.0, 1.05])
# Hand frame H in the world: z_H = +x (towards the person), x_H = +z (up), y_H = -y.
R_WORLD_HAND = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
BOTTLE_POS_HAND = np.array(
    [
        assets.BOTTLE.grasp_below_centre_m,
        0.0,
        assets.PALM_SIZE_M[2] + assets.BOTTLE.radius_m + 0.003,
    ]
)
SOLVER_ITERATIONS = 20


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send file descriptor 1 to stderr for the block (PyBullet prints its banner there)."""
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class Client(BulletClient):
    """A BulletClient that binds each PyBullet function to its client id once.

    BulletClient builds a new functools.partial on every attribute access; a trial makes
    about 30 calls a physics step, and the rebinding cost 5 % of a trial.
    """

    def __getattr__(self, name: str) -> Any:
        attribute = super().__getattr__(name)
        if name != "disconnect":  # BulletClient marks itself closed when this is looked up
            self.__dict__[name] = attribute
        return attribute


# PyBullet's C code prints this line to file descriptor 1 for every client it connects.
_CONNECT_BANNER = re.compile(rb"^argv\[\d+\]\s*=")


@contextlib.contextmanager
def _connect_banner_dropped() -> Iterator[None]:
    """Catch file descriptor 1 in a temporary file for the block, then pass what was caught
    to stderr without PyBullet's `argv[0]=` connect banner (a line per trial, otherwise).

    Anything else printed in the block still reaches stderr, so no warning is hidden.
    """
    sys.stdout.flush()
    with tempfile.TemporaryFile() as caught:
        saved = os.dup(1)
        try:
            os.dup2(caught.fileno(), 1)
            yield
        finally:
            ctypes.CDLL(None).fflush(None)  # C stdio's buffer, written while fd 1 is caught
            os.dup2(saved, 1)
            os.close(saved)
            caught.seek(0)
            rest = b"".join(line for line in caught if not _CONNECT_BANNER.match(line))
            if rest:
                os.write(2, rest)


def connect() -> Client:
    """A fresh DIRECT physics client; its connect banner is dropped, not printed."""
    with _connect_banner_dropped():
        return Client(connection_mode=pybullet.DIRECT)


@contextlib.contextmanager
def fresh_world() -> Iterator[World]:
    """A new client with a newly built world; the client is closed afterwards."""
    client = connect()
    try:
        yield build_world(client)
    finally:
        client.disconnect()


def quat_xyzw_from_matrix(rot: npt.NDArray[np.float64]) -> tuple[float, float, float, float]:
    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    return (float(x), float(y), float(z), float(w))


@dataclass
class World:
    """Handles into one built world. Body and joint ids are the client's."""

    client: BulletClient
    robot: int
    bottle: int
    taker_hand: int
    floor: int
    arm_joints: list[int]
    finger_joints: list[int]
    movable_joints: list[int]
    ft_joint: int
    palm_link: int
    home_q_rad: npt.NDArray[np.float64]
    robot_links: dict[str, int] = field(default_factory=dict)

    @property
    def n_movable(self) -> int:
        return len(self.movable_joints)


def _load_robot(client: BulletClient) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "lbr_iiwa_3finger.urdf"
        path.write_text(assets.arm_with_hand_urdf())
        return int(
            client.loadURDF(
                str(path),
                basePosition=ROBOT_BASE_POS_WORLD,
                useFixedBase=True,
                flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
            )
        )


def _create_bottle(client: BulletClient, pos_world: npt.NDArray[np.float64]) -> int:
    spec = assets.BOTTLE
    collision = client.createCollisionShape(
        pybullet.GEOM_CYLINDER, radius=spec.radius_m, height=spec.height_m
    )
    visual = client.createVisualShape(
        pybullet.GEOM_CYLINDER,
        radius=spec.radius_m,
        length=spec.height_m,
        rgbaColor=[0.55, 0.8, 1.0, 0.8],
    )
    body = int(
        client.createMultiBody(
            baseMass=spec.mass_kg,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=pos_world.tolist(),
        )
    )
    client.changeDynamics(body, -1, lateralFriction=spec.lateral_friction)
    return body


def _create_taker_hand(client: BulletClient, pos_world: npt.NDArray[np.float64]) -> int:
    spec = assets.TAKER_HAND
    half = [s / 2 for s in spec.size_m]
    collision = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
    visual = client.createVisualShape(
        pybullet.GEOM_BOX, halfExtents=half, rgbaColor=[0.9, 0.7, 0.55, 1.0]
    )
    return int(
        client.createMultiBody(
            baseMass=spec.mass_kg,
            baseCollisionShapeIndex=collision,
            baseVisualShapeIndex=visual,
            basePosition=pos_world.tolist(),
        )
    )


# The arm's home configuration (rad): home_configuration_by_ik() computed it; a test keeps
# the two in agreement. Stored so that a trial need not solve the IK (a third of building
# a world) and every machine starts from the very same angles.
HOME_Q_RAD = np.array(
    [
        0.9893181372525832,
        1.263872685023632,
        -1.7227896702966554,
        -1.9566391241239307,
        -0.3540946575895416,
        -0.9945012097537779,
        -1.5462597449563822,
    ]
)


# Phalanx angles (9,) of the settled grasp on the bottle at the holding command
# (p_min + G·2.75 counts): a trial starts the fingers here, so the grasp settles in 0.1 s
# instead of closing from open. A test keeps it in agreement with a grasp closed from open.
FINGER_GRASP_Q_RAD = np.array(
    [0.0157, 0.5613, 0.5958, 0.0968, 0.5482, 0.4041, 0.1112, 0.5396, 0.3974]
)


def home_configuration_by_ik(
    client: BulletClient, robot: int, palm_link: int, arm_joints: list[int], movable: list[int]
) -> npt.NDArray[np.float64]:
    """Arm joint angles (7,) that put the palm where the bottle sits at its home position.

    Null-space IK from an elbow-up rest posture, iterated until it settles.
    """
    pos_world_palm = BOTTLE_HOME_POS_WORLD - R_WORLD_HAND @ BOTTLE_POS_HAND
    quat = quat_xyzw_from_matrix(R_WORLD_HAND)
    lower, upper = [], []
    for j in movable:
        info = client.getJointInfo(robot, j)
        lower.append(info[8])
        upper.append(info[9])
    rest = [0.0, 0.6, 0.0, -1.4, 0.0, -0.9, 0.0] + [0.0] * (len(movable) - 7)
    ranges = [u - lo for lo, u in zip(lower, upper, strict=True)]
    for j, q in zip(arm_joints, rest, strict=False):
        client.resetJointState(robot, j, q)
    q_arm = np.array(rest[:7])
    for _ in range(20):
        q_all = client.calculateInverseKinematics(
            robot,
            palm_link,
            pos_world_palm.tolist(),
            quat,
            lowerLimits=lower,
            upperLimits=upper,
            jointRanges=ranges,
            restPoses=rest,
            maxNumIterations=200,
            residualThreshold=1e-6,
        )
        q_arm = np.array(q_all[:7])
        for j, q in zip(arm_joints, q_arm, strict=True):
            client.resetJointState(robot, j, float(q))
    reached = np.array(client.getLinkState(robot, palm_link, computeForwardKinematics=1)[4])
    error = float(np.linalg.norm(reached - pos_world_palm))
    if error > 0.01:
        raise RuntimeError(f"home pose not reachable: palm misses by {error:.4f} m")
    return q_arm


def palm_pose(
    client: BulletClient, robot: int, palm_link: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(pos_world_palm (3,), R_world_palm (3, 3)) of the palm link frame H."""
    state = client.getLinkState(robot, palm_link, computeForwardKinematics=1)
    rot = np.array(client.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    return np.array(state[4]), rot


def bottle_pos_in_grasp(
    client: BulletClient, robot: int, palm_link: int
) -> npt.NDArray[np.float64]:
    """World position of the bottle's centre where the hand's grasp holds it."""
    pos, rot = palm_pose(client, robot, palm_link)
    return pos + rot @ BOTTLE_POS_HAND


def build_world(client: BulletClient) -> World:
    """Populate an empty client: settings, floor, robot at home, bottle in the hand's grasp.

    The fingers are left open; :func:`sim.trial.run_trial` closes them on the bottle.
    """
    client.resetSimulation()
    client.setPhysicsEngineParameter(
        fixedTimeStep=TIME_STEP_S,
        numSolverIterations=SOLVER_ITERATIONS,
        deterministicOverlappingPairs=1,
    )
    client.setGravity(0.0, 0.0, -GRAVITY_M_PER_S2)
    client.setAdditionalSearchPath(pybullet_data.getDataPath())
    floor = int(client.loadURDF("plane.urdf"))
    robot = _load_robot(client)

    names = {}
    movable, arm, fingers = [], [], []
    ft_joint = -1
    finger_names = assets.finger_joint_names()
    for j in range(client.getNumJoints(robot)):
        info = client.getJointInfo(robot, j)
        name = info[1].decode()
        names[info[12].decode()] = j
        if info[2] != pybullet.JOINT_FIXED:
            movable.append(j)
        if name.startswith("lbr_iiwa_joint_"):
            arm.append(j)
        if name == assets.FT_JOINT_NAME:
            ft_joint = j
    for fname in finger_names:
        fingers.append(
            next(j for j in movable if client.getJointInfo(robot, j)[1].decode() == fname)
        )
    palm_link = names[assets.PALM_LINK_NAME]
    if len(arm) != assets.ARM_JOINT_COUNT or ft_joint < 0:
        raise RuntimeError("generated robot model lacks the arm joints or the F/T joint")

    # Torque control everywhere: switch off the default velocity motors.
    client.setJointMotorControlArray(
        robot, movable, pybullet.VELOCITY_CONTROL, forces=[0.0] * len(movable)
    )
    for j in fingers:
        client.changeDynamics(robot, j, lateralFriction=assets.FINGER_FRICTION)
    client.changeDynamics(robot, palm_link, lateralFriction=assets.FINGER_FRICTION)
    client.enableJointForceTorqueSensor(robot, ft_joint, enableSensor=True)

    home = HOME_Q_RAD.copy()
    for j, q in zip(arm, home, strict=True):
        client.resetJointState(robot, j, float(q))
    bottle = _create_bottle(client, bottle_pos_in_grasp(client, robot, palm_link))
    taker = _create_taker_hand(client, BOTTLE_HOME_POS_WORLD + np.array([2.0, 0.0, 0.0]))
    # The arm's mesh hulls never reach the floor, and the bottle sits in front of the palm,
    # clear of the arm's links: testing those pairs cost a fifth of every physics step. The
    # hand's links, and the whole robot against the person's hand, keep their collisions.
    for link in [-1, *range(assets.ARM_JOINT_COUNT)]:
        client.setCollisionFilterPair(robot, bottle, link, -1, enableCollision=0)
        client.setCollisionFilterPair(robot, floor, link, -1, enableCollision=0)
    return World(
        client=client,
        robot=robot,
        bottle=bottle,
        taker_hand=taker,
        floor=floor,
        arm_joints=arm,
        finger_joints=fingers,
        movable_joints=movable,
        ft_joint=ft_joint,
        palm_link=palm_link,
        home_q_rad=home,
        robot_links=names,
    )
