"""The replay's scene: what is drawn and how each recorded frame moves it.

What a viewer sees: the arm (pybullet's iiwa meshes) on its grey pedestal, the 3-finger
hand, the bottle, and the person who takes it: a whole figure (sim/figure.py: head, torso,
arms, legs, walking with planted feet) in clothes of one colour of its own, FIGURE_RGB,
with skin-coloured head and hands; the right hand is the simulated hand itself, at its
recorded pose. An arrow shows the person's force on the bottle (1 cm per newton, from
first contact until just after release). At first contact a translucent green halo
flashes round the bottle, at release an orange one, each for EVENT_HALO_S of trial time.
There is no text in the scene: the page draws the A/B badges and the event timeline.
The lighting is :func:`_light`'s.

Poses are rounded (robot and bottle to 0.1 mm and 1e-4 of a quaternion, the phalanges'
turns in the palm's frame to 1e-3, the figure to 1 mm and 1e-3), invisibly, so that a still
node sends nothing and the file compresses well. sim/replay.py owns the recording server
and the frame loop; this module adds one trial's nodes to a server (:func:`_place`) and
sets them for a trial time (:func:`_update`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt
import trimesh
import viser
from scipy.spatial.transform import Rotation

from sim import assets
from sim.figure import figure_frames
from sim.replay_clock import _index_at, _replay_start
from sim.replay_figure import SKIN_RGB, _add_figure, _FigureTrack
from sim.replay_tracks import _PoseTrack
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
FORCE_ARROW_M_PER_N = 0.01
EVENT_HALO_S = 0.3  # the contact / release halo shows this long (trial time)
MESH_DIR = assets.IIWA_URDF.parent / "meshes"
G_BOTTLE_N = assets.BOTTLE.mass_kg * 9.81
PALM = assets.PALM_LINK_NAME
FINGER_PREFIX = "finger_"  # the phalanges' link names (sim/assets.py finger_joint_names)

# Colours (the person's, FIGURE_RGB and SKIN_RGB, are sim/replay_figure.py's).
SKY_RGB = (255, 255, 255)  # the hemisphere fill (`_light`): white from above,
GROUND_RGB = (120, 110, 100)  # warm grey from the floor
ARM_RGB = (235, 120, 30)
CONTACT_RGB = (40, 200, 70)
RELEASE_RGB = (255, 150, 30)


def wxyz_from_xyzw(quat_xyzw: npt.ArrayLike) -> tuple[float, float, float, float]:
    """PyBullet's (x, y, z, w) quaternion as viser's (w, x, y, z)."""
    x, y, z, w = (float(v) for v in np.asarray(quat_xyzw))
    return (w, x, y, z)


@functools.lru_cache(maxsize=16)
def _mesh(name: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """(vertices (n, 3), faces (m, 3)) of one of pybullet's iiwa visual meshes."""
    mesh = cast(trimesh.Trimesh, trimesh.load(MESH_DIR / f"{name}.obj", force="mesh"))
    return (np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32))


def _add_link_geometry(server: viser.ViserServer, node: str, link: str) -> None:
    scene = server.scene
    if link.startswith("lbr_iiwa_link_"):
        vertices, faces = _mesh(link.removeprefix("lbr_iiwa_"))
        scene.add_mesh_simple(f"{node}/mesh", vertices=vertices, faces=faces, color=ARM_RGB)
    elif link == assets.PALM_LINK_NAME:
        scene.add_box(
            f"{node}/box",
            dimensions=assets.PALM_SIZE_M,
            color=(60, 60, 70),
            position=(0.0, 0.0, assets.PALM_SIZE_M[2] / 2),
        )
    elif link.startswith(FINGER_PREFIX):
        index = int(link.rsplit("_", 1)[1]) - 1
        length = assets.PHALANGES[index].length_m
        scene.add_box(
            f"{node}/box",
            color=(35, 35, 40),
            dimensions=(assets.PHALANX_WIDTH_M, assets.PHALANX_THICKNESS_M, length),
            position=(0.0, 0.0, length / 2),
        )


@dataclass
class _Placed:
    """One trajectory in the scene: its node handles and where its time window starts."""

    traj: Trajectory
    prefix: str
    offset: Vec
    bodies: _PoseTrack
    figure: _FigureTrack
    arrow_name: str
    arrow_shown: bool
    start_s: float
    halos: list[tuple[float, viser.SceneNodeHandle]]  # (event time, halo round the bottle)


def _place(server: viser.ViserServer, traj: Trajectory, prefix: str, offset: Vec) -> _Placed:
    scene = server.scene
    base = np.asarray(traj.meta["robot_base_pos_world"]) + offset
    scene.add_frame(f"{prefix}/base", show_axes=False, position=tuple(base))
    vertices, faces = _mesh("link_0")
    scene.add_mesh_simple(f"{prefix}/base/mesh", vertices=vertices, faces=faces, color=ARM_RGB)
    scene.add_box(
        f"{prefix}/pedestal",
        dimensions=(0.3, 0.3, float(base[2])),
        color=(120, 120, 120),
        position=(float(base[0]), float(base[1]), float(base[2]) / 2),
    )
    nodes: list[viser.SceneNodeHandle] = []
    for name in traj.body_names:
        node = f"{prefix}/{PALM}/{name}" if name.startswith(FINGER_PREFIX) else f"{prefix}/{name}"
        nodes.append(scene.add_frame(node, show_axes=False))
        if name == "bottle":
            scene.add_cylinder(
                f"{node}/shape",
                radius=assets.BOTTLE.radius_m,
                height=assets.BOTTLE.height_m,
                color=(120, 190, 255),
                opacity=0.85,
            )
        elif name == "taker_hand":  # the figure's right hand: the simulated hand itself
            scene.add_box(f"{node}/shape", dimensions=assets.TAKER_HAND.size_m, color=SKIN_RGB)
        else:
            _add_link_geometry(server, node, name)
    figure = _add_figure(server, prefix, figure_frames(traj), offset)
    events = traj.meta.get("events", {})
    halos: list[tuple[float, viser.SceneNodeHandle]] = []
    for key, color, name in (
        ("first_contact_s", CONTACT_RGB, "contact_halo"),
        ("release_s", RELEASE_RGB, "release_halo"),
    ):
        when = events.get(key)
        if when is not None:
            halo = scene.add_icosphere(
                f"{prefix}/{name}",
                radius=0.2,
                color=color,
                opacity=0.3,
                subdivisions=2,
                visible=False,
                cast_shadow=False,
                receive_shadow=False,
            )
            halos.append((float(when), halo))
    position, wxyz = _body_poses(traj, offset)
    bodies = _PoseTrack(nodes=nodes, position=position, wxyz=wxyz, node_by_node=True)
    return _Placed(
        traj=traj,
        prefix=prefix,
        offset=offset,
        bodies=bodies,
        figure=figure,
        arrow_name=f"{prefix}/force",
        arrow_shown=False,
        start_s=_replay_start(traj),
        halos=halos,
    )


def _body_poses(traj: Trajectory, offset: Vec) -> tuple[Vec, Vec]:
    """Each body's pose per frame as its scene node takes it: positions (n_frames, n, 3)
    and quaternions (n_frames, n, 4) (w, x, y, z), rounded to 0.1 mm and 1e-4.

    In the world frame (shifted by `offset`), but the fingers' phalanges in the palm's
    frame: they are the palm node's children, so a frame in which only the arm moves sends
    no finger pose (nine of the seventeen links; 2026-12-18). p_local = R_palmᵀ (p − p_palm),
    q_local = q_palm⁻¹ ⊗ q, with w ≥ 0, the quaternion rounded to 1e-3 (a turn of about
    0.1°, 0.1 mm at a phalanx's tip): the squeezing springs jitter the phalanges by less
    than that in almost every frame, which at 1e-4 was a message a frame for each.
    """
    names = traj.body_names
    position = np.asarray(traj.arrays["body_pos_world"], dtype=np.float64) + offset
    quat_xyzw = np.array(traj.arrays["body_quat_xyzw"], dtype=np.float64)  # a copy
    fingers = [i for i, name in enumerate(names) if name.startswith(FINGER_PREFIX)]
    if fingers:
        palm = names.index(PALM)
        n_frames = position.shape[0]
        to_palm = Rotation.from_quat(quat_xyzw[:, palm]).inv()  # (n_frames,)
        for i in fingers:
            position[:, i] = to_palm.apply(position[:, i] - position[:, palm])
            local = to_palm * Rotation.from_quat(quat_xyzw[:, i])
            quat_xyzw[:, i] = np.round(local.as_quat(canonical=True).reshape(n_frames, 4), 3)
    return np.round(position, 4), np.round(quat_xyzw[..., [3, 0, 1, 2]], 4)


def human_force_on_bottle_world(traj: Trajectory) -> Vec:
    """The person's force on the bottle (n_steps, 3), world frame: G ẑ minus the robot's load.

    With the bottle in (quasi-)equilibrium, robot support + person's force = weight.
    """
    load = traj.arrays["ft_force_world_n"]
    return np.array([0.0, 0.0, G_BOTTLE_N]) - load


def _update(server: viser.ViserServer, placed: _Placed, t_s: float) -> None:
    arrays = placed.traj.arrays
    frame = _index_at(arrays["frame_time_s"], t_s)
    pos = arrays["body_pos_world"][frame]
    placed.bodies.show(frame)
    placed.figure.show(frame)
    bottle_idx = placed.traj.body_names.index("bottle")
    bottle = pos[bottle_idx] + placed.offset
    for when, halo in placed.halos:
        showing = when <= t_s < when + EVENT_HALO_S
        if showing:
            halo.position = tuple(np.round(bottle, 3))
        if halo.visible != showing:  # as viser's setter would skip it, without the call
            halo.visible = showing
    events = placed.traj.meta.get("events", {})
    contact, release = events.get("first_contact_s"), events.get("release_s")
    step = _index_at(arrays["step_time_s"], t_s)
    showing = contact is not None and t_s >= contact and (release is None or t_s <= release + 0.3)
    force = human_force_on_bottle_world(placed.traj)[step] if showing else np.zeros(3)
    visible = bool(showing and np.linalg.norm(force) > 1)
    if visible or placed.arrow_shown:
        grip = bottle + np.array([0.0, 0.0, assets.BOTTLE.taker_grip_above_centre_m])
        tip = grip + force * FORCE_ARROW_M_PER_N
        server.scene.add_arrows(
            placed.arrow_name,
            points=np.array([[grip, tip]], np.float32),
            colors=(220, 30, 30),
            shaft_radius=0.008,
            head_radius=0.018,
            head_length=0.03,
            visible=visible,
        )
        placed.arrow_shown = visible


def _light(server: viser.ViserServer) -> None:
    """The recording's lighting: viser's two directional lights without shadows, a
    hemisphere fill, and no environment map.

    Chosen for machines without a GPU, where Chromium renders WebGL in software
    (SwiftShader) and reads every frame back for its compositor: the environment map's
    physically based shading and the cascaded shadow maps made each frame and each viser
    client's start several times slower there (docs/station.md), and neither shows anything
    a rater judges. The fill keeps the sides turned away from the lights readable.
    """
    server.scene.configure_environment_map(None)
    server.scene.configure_default_lights(True, cast_shadow=False)
    server.scene.add_light_hemisphere(
        "/fill", sky_color=SKY_RGB, ground_color=GROUND_RGB, intensity=1.0
    )
