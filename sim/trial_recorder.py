"""What a trial writes into its Trajectory (sim/trajectory.py).

One job: record the trajectory's contents. Per physics step once the grasp has settled
(at 240 Hz): step_time_s, the wrist load ft_force_world_n (3,) N and torque
ft_torque_sensor_nm (3,) N·m, the filtered human_force_n, the person's pull
pull_force_world_n (3,) N, finger_command_counts, finger_q_rad (9,), reference_pos_world,
bottle_pos_world, palm_pos_world, taker_hand_pos_world (3,) m. Every body's pose at
RECORD_FPS (positions (n_bodies, 3) m, quaternions (n_bodies, 4) xyzw; bodies: the bottle,
the taker's hand, then the robot's links). The tracker's samples, and the sidecar's
metadata (versions, context, ω, events, metrics, config).
"""

from __future__ import annotations

import functools
from importlib import metadata
from typing import Any

import numpy as np
import numpy.typing as npt
from pybullet_utils.bullet_client import BulletClient

from sim import taker, world
from sim.params import PARAM_NAMES, ControllerParams
from sim.trajectory import STEP_ARRAY_NAMES

Vec = npt.NDArray[np.float64]

SIM_VERSION = "1"
RECORD_FPS = 30


@functools.cache
def versions() -> dict[str, str]:
    """The versions a trajectory was made with: the simulator's and its libraries'."""
    out = {"sim": SIM_VERSION, "numpy": np.__version__}
    for pkg in ("pybullet", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:  # pragma: no cover - installed with the project
            out[pkg] = "unknown"
    return out


class Recorder:
    """Collects the arrays of sim/trajectory.py while the trial runs."""

    def __init__(self, robot_links: list[int]) -> None:
        self.steps: dict[str, list[Any]] = {k: [] for k in STEP_ARRAY_NAMES}
        self.frame_time: list[float] = []
        self.frame_pos: list[Vec] = []
        self.frame_quat: list[Vec] = []
        self.robot_links = robot_links
        self.body_count = 2 + len(robot_links)
        self.frame_every = world.PHYSICS_HZ // RECORD_FPS

    def record_step(
        self,
        client: BulletClient,
        w: world.World,
        *,
        step: int,
        t_s: float,
        f_load_world_n: Vec,
        ft: Any,
        f_human_n: float,
        the_taker: taker.Taker | None,
        p_cmd_counts: float,
        q_fingers_rad: Vec,
        x_ref_world: Vec,
        bottle_pos_world: Vec,
        palm_pos_world: Vec,
        hand_true_world: Vec | None,
    ) -> None:
        """Record the state at time t_s, before the step moves it on.

        `step` counts physics steps from the settled grasp; a frame every frame_every.
        `ft` is the raw F/T reading (6,), of which the torques are recorded.
        """
        rec = self.steps
        rec["step_time_s"].append(t_s)
        rec["ft_force_world_n"].append(f_load_world_n)
        rec["ft_torque_sensor_nm"].append(ft[3:])
        rec["human_force_n"].append(f_human_n)
        pull = np.zeros(3)
        if the_taker is not None:
            pull = np.array(client.getConstraintState(the_taker.drive)[:3])
        rec["pull_force_world_n"].append(pull)
        rec["finger_command_counts"].append(p_cmd_counts)
        rec["finger_q_rad"].append(q_fingers_rad)
        rec["reference_pos_world"].append(x_ref_world.copy())
        rec["bottle_pos_world"].append(bottle_pos_world)
        rec["palm_pos_world"].append(palm_pos_world)
        rec["taker_hand_pos_world"].append(
            hand_true_world if hand_true_world is not None else np.zeros(3)
        )
        if step % self.frame_every == 0:
            self.record_frame(client, w, t_s)

    def record_frame(self, client: BulletClient, w: world.World, t_s: float) -> None:
        """Every body's pose at time t_s."""
        bottle = client.getBasePositionAndOrientation(w.bottle)
        hand = client.getBasePositionAndOrientation(w.taker_hand)
        links = client.getLinkStates(w.robot, self.robot_links, computeForwardKinematics=1)
        self.frame_time.append(t_s)
        self.frame_pos.append(np.array([bottle[0], hand[0]] + [s[4] for s in links]))
        self.frame_quat.append(np.array([bottle[1], hand[1]] + [s[5] for s in links]))

    def arrays(self, tracked: list[tuple[float, Vec]]) -> dict[str, npt.NDArray[Any]]:
        """All arrays of the trajectory, with the tracker's samples [(t (s), pos (3,) m)]."""
        out: dict[str, npt.NDArray[Any]] = {
            k: np.asarray(v, dtype=np.float64) for k, v in self.steps.items()
        }
        n = self.body_count
        out["frame_time_s"] = np.asarray(self.frame_time, dtype=np.float64)
        out["body_pos_world"] = np.asarray(self.frame_pos, dtype=np.float64).reshape(-1, n, 3)
        out["body_quat_xyzw"] = np.asarray(self.frame_quat, dtype=np.float64).reshape(-1, n, 4)
        out["tracked_time_s"] = np.array([s[0] for s in tracked], dtype=np.float64)
        out["tracked_hand_world"] = np.array([s[1] for s in tracked], dtype=np.float64).reshape(
            -1, 3
        )
        return out


def trajectory_meta(
    client: BulletClient,
    w: world.World,
    robot_links: list[int],
    *,
    context_m_per_s: float,
    estimated_m_per_s: float | None,
    chosen: ControllerParams | None,
    seed: int,
    person: taker.Person,
    events: dict[str, float | None],
    metrics: dict[str, Any],
    config: dict[str, Any],
) -> dict[str, Any]:
    """The trajectory's sidecar metadata, keys in the order the sidecar has always had."""
    body_names = ["bottle", "taker_hand"] + [
        client.getJointInfo(w.robot, j)[12].decode() for j in robot_links
    ]
    return {
        "context_m_per_s": context_m_per_s,
        "context_estimated_m_per_s": estimated_m_per_s,
        "params": chosen.as_dict() if chosen else None,
        "param_names": list(PARAM_NAMES),
        "seed": seed,
        "versions": dict(versions()),
        "physics_hz": world.PHYSICS_HZ,
        "record_fps": RECORD_FPS,
        "body_names": body_names,
        "robot_base_pos_world": list(world.ROBOT_BASE_POS_WORLD),
        "person": person.__dict__,
        "events": events,
        "metrics": metrics,
        "config": config,
    }
