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
from viser import _messages as viser_messages

from sim import assets
from sim.figure import FigureFrames, figure_frames
from sim.replay_clock import _index_at, _replay_start
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
FORCE_ARROW_M_PER_N = 0.01
EVENT_HALO_S = 0.3  # the contact / release halo shows this long (trial time)
MESH_DIR = assets.IIWA_URDF.parent / "meshes"
G_BOTTLE_N = assets.BOTTLE.mass_kg * 9.81
PALM = assets.PALM_LINK_NAME
FINGER_PREFIX = "finger_"  # the phalanges' link names (sim/assets.py finger_joint_names)

# Colours. FIGURE_RGB is the person's clothing and nothing else in the scene uses its hue
# (a browser test finds the figure's pixels by it).
FIGURE_RGB = (125, 60, 200)
SKY_RGB = (255, 255, 255)  # the hemisphere fill (`_light`): white from above,
GROUND_RGB = (120, 110, 100)  # warm grey from the floor
SKIN_RGB = (224, 172, 132)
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


def wxyz_z_onto(direction: Vec) -> Vec:
    """Quaternions (n, 4), viser's (w, x, y, z), turning +z onto each row of direction (n, 3).

    The shortest arc: q ∝ (1 + ẑ·d, ẑ × d) for unit d; d = −ẑ turns about x.
    """
    d = direction / np.maximum(np.linalg.norm(direction, axis=1), 1e-12)[:, None]
    q = np.column_stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))])
    flipped = q[:, 0] < 1e-9
    q[flipped] = (0.0, 1.0, 0.0, 0.0)
    return np.asarray(q / np.linalg.norm(q, axis=1)[:, None], dtype=np.float64)


def _set_position(node: viser.SceneNodeHandle, position: tuple[float, ...]) -> None:
    """viser's public position setter (it skips a pose allclose to the node's)."""
    node.position = cast(tuple[float, float, float], position)


def _set_wxyz(node: viser.SceneNodeHandle, wxyz: tuple[float, ...]) -> None:
    """viser's public orientation setter (it skips a pose allclose to the node's)."""
    node.wxyz = cast(tuple[float, float, float, float], wxyz)


def _send_position(node: viser.SceneNodeHandle, position: tuple[float, ...]) -> None:
    """viser's position setter without its `np.allclose` check against the node's pose.

    viser 1.1's setter (viser/_scene_handles.py, `_set_pose_vector`) casts the value, skips
    it when allclose to the node's, stores it and queues a SetPositionMessage through the
    scene's `_queue_scene_message`; this does the last two. Private API, pinned by
    pyproject.toml's viser bound; tests/sim/test_trajectory_and_replay.py
    (test_a_replay_is_the_one_viser_s_public_setters_make) checks that recordings stay byte
    for byte those of the public setters.
    """
    impl = node._impl
    impl.position[:] = position
    impl.api._queue_scene_message(
        viser_messages.SetPositionMessage(impl.name, cast(tuple[float, float, float], position))
    )


def _send_wxyz(node: viser.SceneNodeHandle, wxyz: tuple[float, ...]) -> None:
    """viser's orientation setter without its allclose check (see :func:`_send_position`)."""
    impl = node._impl
    impl.wxyz[:] = wxyz
    impl.api._queue_scene_message(
        viser_messages.SetOrientationMessage(
            impl.name, cast(tuple[float, float, float, float], wxyz)
        )
    )


# Below this size (m) a change of a pose rounded to 1e-4 is never within np.allclose's
# tolerance (atol 1e-8 + rtol 1e-5 · |value| < 1e-4 for |value| < 9.999): a track whose
# poses all stay under it may send past viser's check, any other goes through the setters.
DIRECT_SEND_MAX = 9.0


@dataclass
class _PoseTrack:
    """Scene nodes' per-frame poses, rounded, so that a frame sends only the poses that
    changed since the frame shown before.

    viser compares each pose it is given with the node's own (`np.allclose`, rtol 1e-5,
    atol 1e-8) and sends nothing for an equal one; that check and the setter's casting were
    most of a replay's build (cProfile, 2026-12-18). The first frame goes through the public
    setters, which skip what equals a new node's default pose. After it, a pose is sent only
    when it differs exactly from the frame shown before; rounded to 1e-3 or 1e-4 and under
    DIRECT_SEND_MAX in size (metres, quaternion components), any such change is beyond
    allclose's tolerance, so it is sent straight (:func:`_send_position`) and the recording
    stays byte for byte the one the setters make. A track with a larger pose keeps the
    setters throughout."""

    nodes: list[viser.SceneNodeHandle]
    position: Vec  # (n_frames, n_nodes, 3)
    wxyz: Vec  # (n_frames, n_turning, 4) for the first n_turning nodes
    shown_frame: int | None = None  # the frame whose poses the nodes hold
    # each node's position then its orientation (the bodies' order), or every position
    # and then every orientation (the figure's): the recording's message order
    node_by_node: bool = False

    def __post_init__(self) -> None:
        self.direct = bool(np.abs(self.position).max(initial=0.0) < DIRECT_SEND_MAX)

    def show(self, frame: int) -> None:
        """Give the nodes frame `frame`'s poses, those that changed only."""
        if self.shown_frame == frame:
            return
        n_turning = self.wxyz.shape[1]
        send_position, send_wxyz = _set_position, _set_wxyz
        if self.shown_frame is None:
            moved = np.ones(len(self.nodes), dtype=bool)
            turned = np.ones(n_turning, dtype=bool)
        else:
            moved = np.any(self.position[frame] != self.position[self.shown_frame], axis=1)
            turned = np.any(self.wxyz[frame] != self.wxyz[self.shown_frame], axis=1)
            if self.direct:
                send_position, send_wxyz = _send_position, _send_wxyz
        positions = self.position[frame].tolist()
        quats = self.wxyz[frame].tolist()
        if self.node_by_node:
            for i, node in enumerate(self.nodes):
                if moved[i]:
                    send_position(node, tuple(positions[i]))
                if i < n_turning and turned[i]:
                    send_wxyz(node, tuple(quats[i]))
        else:
            for i in np.flatnonzero(moved).tolist():
                send_position(self.nodes[i], tuple(positions[i]))
            for i in np.flatnonzero(turned).tolist():
                send_wxyz(self.nodes[i], tuple(quats[i]))
        self.shown_frame = frame


def _wxyz_yaw_pitch(yaw_rad: Vec, pitch_rad: Vec) -> Vec:
    """Quaternions (n, 4), (w, x, y, z), of R_z(yaw) R_y(pitch): a torso leaning forward."""
    c1, s1 = np.cos(yaw_rad / 2.0), np.sin(yaw_rad / 2.0)
    c2, s2 = np.cos(pitch_rad / 2.0), np.sin(pitch_rad / 2.0)
    return np.column_stack([c1 * c2, -s1 * s2, c1 * s2, s1 * c2])


@functools.lru_cache(maxsize=2)
def _unit_shape(kind: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """(vertices, faces) of a unit cylinder along z (radius 1, height 1, 12 sides, as the
    limbs were drawn before) or a unit icosphere (radius 1, 2 subdivisions)."""
    if kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=12)
    else:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return (np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32))


def _linear_rgb(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    """An sRGB colour as the linear values a batched mesh's instances are shaded from, so
    that they show as a node of colour `rgb` does (the sRGB transfer function, IEC 61966-2-1)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    r, g, b = (int(v) for v in np.round(255.0 * linear))
    return (r, g, b)


def _rounded(values: npt.ArrayLike) -> Vec:
    """The figure's poses rounded to 1 mm and 1e-3 of a quaternion."""
    return np.asarray(np.round(np.asarray(values, dtype=np.float64), 3), dtype=np.float64)


@dataclass
class _BatchTrack:
    """One batched mesh's per-frame instance poses (rounded), sent as one message each
    when any instance changed since the frame shown before."""

    handle: viser.BatchedMeshHandle
    position: Vec  # (n_frames, n_instances, 3)
    wxyz: Vec | None  # (n_frames, n_instances, 4), or None for instances that never turn
    shown_frame: int | None = None

    def show(self, frame: int) -> None:
        if self.shown_frame == frame:
            return
        last = self.shown_frame
        if last is None or np.any(self.position[frame] != self.position[last]):
            self.handle.batched_positions = self.position[frame].astype(np.float32)
        if self.wxyz is not None and (last is None or np.any(self.wxyz[frame] != self.wxyz[last])):
            self.handle.batched_wxyzs = self.wxyz[frame].astype(np.float32)
        self.shown_frame = frame


@dataclass
class _FigureTrack:
    """The figure's torso (one node), its limbs (a batched mesh) and its joints (two, one
    for each colour; a batched mesh's colour, one or per instance, is shaded as linear, so
    it is given linear (:func:`_linear_rgb`) to show as a node of that colour does)."""

    torso: _PoseTrack
    limbs: _BatchTrack
    joints: list[_BatchTrack]  # the clothed joints, then the skin (head and left hand)

    def show(self, frame: int) -> None:
        self.torso.show(frame)
        self.limbs.show(frame)
        for spheres in self.joints:
            spheres.show(frame)


def _add_figure(
    server: viser.ViserServer, prefix: str, fig: FigureFrames, offset: Vec
) -> _FigureTrack:
    """The torso box, cylinders between joints and spheres on them (clothing FIGURE_RGB,
    skin head and left hand; the right hand is the simulated hand's own node).

    The cylinders are one batched mesh of a unit cylinder scaled to each limb's radius and
    median length, the spheres two of a unit sphere scaled to each joint's radius: a frame
    then moves the figure in at most six messages instead of one per part and pose, which
    made half of a replay's messages (2026-12-18)."""
    scene = server.scene
    width, depth, height = fig.body.torso_box_m()
    pelvis, chest = fig.joint("pelvis") + offset, fig.joint("chest") + offset
    spine = (chest - pelvis) / np.linalg.norm(chest - pelvis, axis=1)[:, None]
    torso = _PoseTrack(
        nodes=[
            scene.add_box(
                f"{prefix}/figure/torso", dimensions=(depth, width, height), color=FIGURE_RGB
            )
        ],
        position=_rounded((chest - spine * (height / 2.0))[:, None, :]),
        wxyz=_rounded(_wxyz_yaw_pitch(fig.facing_rad, fig.torso_pitch_rad)[:, None, :]),
    )
    positions, quats, scales = [], [], []
    for a, b, radius in fig.limbs:
        pa, pb = fig.joint(a) + offset, fig.joint(b) + offset
        length = float(np.median(np.linalg.norm(pb - pa, axis=1)))
        positions.append((pa + pb) / 2.0)
        quats.append(wxyz_z_onto(pb - pa))
        scales.append((radius, radius, length))
    limb_position = _rounded(np.stack(positions, axis=1))
    limb_wxyz = _rounded(np.stack(quats, axis=1))
    vertices, faces = _unit_shape("cylinder")
    limbs = scene.add_batched_meshes_simple(
        f"{prefix}/figure/limbs",
        vertices=vertices,
        faces=faces,
        batched_wxyzs=limb_wxyz[0],
        batched_positions=limb_position[0],
        batched_scales=np.array(scales),
        batched_colors=_linear_rgb(FIGURE_RGB),
        lod="off",
    )
    spheres = []
    for part, skin in (("joints", False), ("skin", True)):  # clothing, then head and left hand
        chosen = [
            (joint, radius)
            for joint, radius in fig.body.joint_spheres()
            if (joint in ("head", "l_hand")) == skin
        ]
        position = _rounded(np.stack([fig.joint(j) + offset for j, _ in chosen], axis=1))
        vertices, faces = _unit_shape("icosphere")
        handle = scene.add_batched_meshes_simple(
            f"{prefix}/figure/{part}",
            vertices=vertices,
            faces=faces,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (len(chosen), 1)),
            batched_positions=position[0],
            batched_scales=np.array([radius for _, radius in chosen]),
            batched_colors=_linear_rgb(SKIN_RGB if skin else FIGURE_RGB),
            lod="off",
        )
        spheres.append(_BatchTrack(handle, position=position, wxyz=None, shown_frame=0))
    return _FigureTrack(
        torso=torso,
        limbs=_BatchTrack(limbs, position=limb_position, wxyz=limb_wxyz, shown_frame=0),
        joints=spheres,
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
