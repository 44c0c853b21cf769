"""Trajectories -> `.viser` recordings (one trial, or two side by side on one clock).

A recording is built by a throw-away viser server bound to loopback (no browser needs to be
connected and nothing waits for real time): the scene is added once, then every frame's
poses are set and `insert_sleep(1/30)` advances the recording's clock. viser's own client
plays the bytes with `?playbackPath=`.

What a viewer sees: the arm (pybullet's iiwa meshes), the 3-finger hand, the bottle, the
person's hand; an arrow for the person's force on the bottle (1 cm per newton, shown from
first contact until just after release); a green marker where the grip closed and an orange
one where the robot let go, each appearing at its moment; "A" and "B" labels in a pair.
"""

from __future__ import annotations

import contextlib
import functools
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import numpy.typing as npt
import trimesh
import viser

from sim import assets
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
FORCE_ARROW_M_PER_N = 0.01
LEAD_IN_S = 2.5  # replay from this long before the person's reach starts
PAIR_OFFSET_M = 1.6  # each trial of a pair is shifted this far sideways
MESH_DIR = assets.IIWA_URDF.parent / "meshes"
G_BOTTLE_N = assets.BOTTLE.mass_kg * 9.81


def wxyz_from_xyzw(quat_xyzw: npt.ArrayLike) -> tuple[float, float, float, float]:
    """PyBullet's (x, y, z, w) quaternion as viser's (w, x, y, z)."""
    x, y, z, w = (float(v) for v in np.asarray(quat_xyzw))
    return (w, x, y, z)


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _recording_server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=_free_loopback_port(), verbose=False)
    try:
        yield server
    finally:
        server.stop()


@dataclass
class _Placed:
    """One trajectory in the scene: its node handles and where its time window starts."""

    traj: Trajectory
    prefix: str
    offset: Vec
    nodes: list[viser.SceneNodeHandle]
    arrow_name: str
    start_s: float
    markers: list[tuple[float, list[viser.SceneNodeHandle]]]  # (when, handles to reveal)


def _replay_start(traj: Trajectory) -> float:
    events = traj.meta.get("events", {})
    reach = events.get("reach_start_s") or events.get("first_contact_s")
    return max(0.0, float(reach) - LEAD_IN_S) if reach is not None else 0.0


@functools.lru_cache(maxsize=16)
def _mesh(name: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """(vertices (n, 3), faces (m, 3)) of one of pybullet's iiwa visual meshes."""
    mesh = cast(trimesh.Trimesh, trimesh.load(MESH_DIR / f"{name}.obj", force="mesh"))
    return (np.asarray(mesh.vertices, dtype=np.float32),
            np.asarray(mesh.faces, dtype=np.uint32))


def _add_link_geometry(server: viser.ViserServer, node: str, link: str) -> None:
    scene = server.scene
    if link.startswith("lbr_iiwa_link_"):
        vertices, faces = _mesh(link.removeprefix("lbr_iiwa_"))
        scene.add_mesh_simple(f"{node}/mesh", vertices=vertices, faces=faces,
                              color=(235, 120, 30))
    elif link == assets.PALM_LINK_NAME:
        scene.add_box(f"{node}/box", dimensions=assets.PALM_SIZE_M, color=(60, 60, 70),
                      position=(0.0, 0.0, assets.PALM_SIZE_M[2] / 2))
    elif link.startswith("finger_"):
        index = int(link.rsplit("_", 1)[1]) - 1
        length = assets.PHALANGES[index].length_m
        scene.add_box(f"{node}/box", color=(35, 35, 40),
                      dimensions=(assets.PHALANX_WIDTH_M, assets.PHALANX_THICKNESS_M, length),
                      position=(0.0, 0.0, length / 2))


def _place(server: viser.ViserServer, traj: Trajectory, prefix: str, offset: Vec,
           label: str | None) -> _Placed:
    scene = server.scene
    base = np.asarray(traj.meta["robot_base_pos_world"]) + offset
    scene.add_frame(f"{prefix}/base", show_axes=False, position=tuple(base))
    vertices, faces = _mesh("link_0")
    scene.add_mesh_simple(f"{prefix}/base/mesh", vertices=vertices, faces=faces,
                          color=(235, 120, 30))
    scene.add_box(f"{prefix}/pedestal", dimensions=(0.3, 0.3, float(base[2])),
                  color=(120, 120, 120), position=(float(base[0]), float(base[1]),
                                                   float(base[2]) / 2))
    nodes: list[viser.SceneNodeHandle] = []
    for name in traj.body_names:
        node = f"{prefix}/{name}"
        nodes.append(scene.add_frame(node, show_axes=False))
        if name == "bottle":
            scene.add_cylinder(f"{node}/shape", radius=assets.BOTTLE.radius_m,
                               height=assets.BOTTLE.height_m, color=(120, 190, 255),
                               opacity=0.85)
        elif name == "taker_hand":
            scene.add_box(f"{node}/shape", dimensions=assets.TAKER_HAND.size_m,
                          color=(230, 180, 140))
        else:
            _add_link_geometry(server, node, name)
    if label is not None:
        scene.add_label(f"{prefix}/label", label, position=tuple(base + np.array([0, 0, 1.2])),
                        font_screen_scale=2.0, anchor="center-center")
    events = traj.meta.get("events", {})
    bottle_idx = traj.body_names.index("bottle")
    markers: list[tuple[float, list[viser.SceneNodeHandle]]] = []
    for key, color, text in (("first_contact_s", (40, 200, 70), "contact"),
                             ("release_s", (255, 150, 30), "release")):
        when = events.get(key)
        if when is None:
            continue
        frame = _index_at(traj.arrays["frame_time_s"], when)
        pos = traj.arrays["body_pos_world"][frame, bottle_idx] + offset + np.array(
            [0.0, 0.0, assets.BOTTLE.height_m / 2 + 0.05])
        sphere = scene.add_icosphere(f"{prefix}/{text}_marker", radius=0.025, color=color,
                                     position=tuple(pos), visible=False)
        tag = scene.add_label(f"{prefix}/{text}_label", text,
                              position=tuple(pos + np.array([0.0, 0.0, 0.05])), visible=False)
        markers.append((float(when), [sphere, tag]))
    return _Placed(traj=traj, prefix=prefix, offset=offset, nodes=nodes,
                   arrow_name=f"{prefix}/force", start_s=_replay_start(traj), markers=markers)


def human_force_on_bottle_world(traj: Trajectory) -> Vec:
    """The person's force on the bottle (n_steps, 3), world frame: G ẑ minus the robot's load.

    With the bottle in (quasi-)equilibrium, robot support + person's force = weight.
    """
    load = traj.arrays["ft_force_world_n"]
    return np.array([0.0, 0.0, G_BOTTLE_N]) - load


def _index_at(times: npt.NDArray[np.float64], t_s: float) -> int:
    """Index of the last sample at or before t_s (the first one before the recording)."""
    return max(0, int(np.searchsorted(times, t_s + 1e-9, side="right")) - 1)


def _update(server: viser.ViserServer, placed: _Placed, t_s: float) -> None:
    arrays = placed.traj.arrays
    frame = _index_at(arrays["frame_time_s"], t_s)
    pos = arrays["body_pos_world"][frame]
    quat = arrays["body_quat_xyzw"][frame]
    for i, node in enumerate(placed.nodes):
        node.position = tuple(pos[i] + placed.offset)
        node.wxyz = wxyz_from_xyzw(quat[i])
    events = placed.traj.meta.get("events", {})
    contact, release = events.get("first_contact_s"), events.get("release_s")
    for when, handles in placed.markers:
        if t_s >= when:
            for handle in handles:
                if not handle.visible:
                    handle.visible = True
    step = _index_at(arrays["step_time_s"], t_s)
    showing = contact is not None and t_s >= contact and (
        release is None or t_s <= release + 0.3)
    bottle_idx = placed.traj.body_names.index("bottle")
    grip = pos[bottle_idx] + placed.offset + np.array(
        [0.0, 0.0, assets.BOTTLE.taker_grip_above_centre_m])
    force = human_force_on_bottle_world(placed.traj)[step] if showing else np.zeros(3)
    tip = grip + force * FORCE_ARROW_M_PER_N
    server.scene.add_arrows(placed.arrow_name, points=np.array([[grip, tip]], np.float32),
                            colors=(220, 30, 30), shaft_radius=0.008, head_radius=0.018,
                            head_length=0.03, visible=bool(showing and np.linalg.norm(force) > 1))


def _record(placements: list[tuple[Trajectory, str, Vec, str | None]]) -> bytes:
    with _recording_server() as server:
        server.scene.add_grid("/floor", width=8.0, height=8.0, position=(0.8, 0.0, 0.0))
        placed = [_place(server, t, prefix, off, label) for t, prefix, off, label in placements]
        length = max(float(p.traj.arrays["frame_time_s"][-1]) - p.start_s for p in placed)
        serializer = server.get_scene_serializer()
        dt = 1.0 / float(placed[0].traj.meta.get("record_fps", 30))
        for i in range(int(np.floor(length / dt)) + 1):
            for p in placed:
                _update(server, p, p.start_s + i * dt)
            serializer.insert_sleep(float(dt))
        return bytes(serializer.serialize())


def single_replay(traj: Trajectory) -> bytes:
    """`.viser` bytes of one trial, from LEAD_IN_S before the reach to the end."""
    return _record([(traj, "/trial", np.zeros(3), None)])


def pair_replay(traj_a: Trajectory, traj_b: Trajectory) -> bytes:
    """`.viser` bytes of two trials side by side on one clock: A on the left, B on the right.

    Seen from the default camera (in front of the robot, from the person's side), left is
    the world's −y: A is shifted by −PAIR_OFFSET_M along y, B by +PAIR_OFFSET_M. Each
    starts LEAD_IN_S before its own reach, so both handovers happen at about the same time.
    """
    return _record([
        (traj_a, "/a", np.array([0.0, -PAIR_OFFSET_M, 0.0]), "A"),
        (traj_b, "/b", np.array([0.0, PAIR_OFFSET_M, 0.0]), "B"),
    ])


def write_replay(data: bytes, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path
