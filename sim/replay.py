"""Trajectories -> `.viser` recordings (one trial, or two side by side on one clock).

A recording is built by a throw-away viser server bound to loopback (no browser needs to be
connected and nothing waits for real time): the scene is added once, then every frame's
poses are set and `insert_sleep(1/30)` advances the recording's clock. viser's own client
plays the bytes with `?playbackPath=`. Poses are rounded (robot and bottle to 0.1 mm and
1e-4 of a quaternion, the figure to 1 mm and 1e-3), invisibly, so that a still node
sends nothing and the file compresses well. Recording prints nothing (viser's banner and its
"Server stopped" line are silenced, see :func:`_quiet_console`).

What a viewer sees: the arm (pybullet's iiwa meshes) on its grey pedestal, the 3-finger
hand, the bottle, and the person who takes it: a whole figure (sim/figure.py: head, torso,
arms, legs, walking with planted feet) in clothes of one colour of its own, FIGURE_RGB,
with skin-coloured head and hands; the right hand is the simulated hand itself, at its
recorded pose. An arrow shows the person's force on the bottle (1 cm per newton, from
first contact until just after release). At first contact a translucent green halo
flashes round the bottle, at release an orange one, each for EVENT_HALO_S of trial time.
There is no text in the scene: the page draws the A/B badges and the event timeline, and
frames the view with :func:`replay_view`: side-on, from the person's right (the hand that
takes the bottle faces the camera), a little behind the robot's plane and above, the
robot on the right of the view and the person on the left, close enough that at first
contact the arm, the bottle and the person's upper body fill most of it. A recording
starts LEAD_IN_S before the person's reach and ends with the trial.

A pair puts A on the left and B on the right of the view as :func:`replay_view` frames
it: the two trials are shifted ∓PAIR_OFFSET_M along the view's horizontal right axis, so
both handovers are seen from the same angle and distance.
"""

from __future__ import annotations

import contextlib
import functools
import math
import socket
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import trimesh
import viser

from sim import assets
from sim.figure import FigureFrames, figure_frames
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
FORCE_ARROW_M_PER_N = 0.01
LEAD_IN_S = 2.5  # replay from this long before the person's reach starts
EVENT_HALO_S = 0.3  # the contact / release halo shows this long (trial time)
WATCH_AFTER_RELEASE_S = 0.3  # a trial has played through once this long past its release
MESH_DIR = assets.IIWA_URDF.parent / "meshes"
G_BOTTLE_N = assets.BOTTLE.mass_kg * 9.81

# Colours. FIGURE_RGB is the person's clothing and nothing else in the scene uses its hue
# (a browser test finds the figure's pixels by it).
FIGURE_RGB = (125, 60, 200)
SKY_RGB = (255, 255, 255)  # the hemisphere fill (`_light`): white from above,
GROUND_RGB = (120, 110, 100)  # warm grey from the floor
SKIN_RGB = (224, 172, 132)
ARM_RGB = (235, 120, 30)
CONTACT_RGB = (40, 200, 70)
RELEASE_RGB = (255, 150, 30)

# The view (see replay_view): the camera looks at the handover from the person's right
# side, a little behind the robot's plane (azimuth from +x, counter-clockwise seen from
# above), from slightly above; vertical field of view as three.js's PerspectiveCamera.
VIEW_AZIMUTH_RAD = math.radians(112.0)
VIEW_ELEVATION_RAD = math.radians(14.0)
VIEW_FOV_RAD = math.radians(32.0)
VIEW_ASPECT = 2.0  # width / height the page shows the replay at
VIEW_MARGIN = 0.85  # framed points stay within this part of the normalised view
# Horizontal right axis of the view (what the screen shows left to right).
VIEW_RIGHT_WORLD = np.array([-math.sin(VIEW_AZIMUTH_RAD), math.cos(VIEW_AZIMUTH_RAD), 0.0])
# Each trial of a pair is shifted this far along VIEW_RIGHT_WORLD (A −, B +): one scene
# (the arm plus the figure's whole path during a replay, 0.2 m spare on each side) spans
# up to 3.7 m along that axis over static and dynamic people from 0.1 to 1.6 m/s, the far
# end being a fast walker's start (tests check it on real trials).
PAIR_OFFSET_M = 1.95


def wxyz_from_xyzw(quat_xyzw: npt.ArrayLike) -> tuple[float, float, float, float]:
    """PyBullet's (x, y, z, w) quaternion as viser's (w, x, y, z)."""
    x, y, z, w = (float(v) for v in np.asarray(quat_xyzw))
    return (w, x, y, z)


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


_quiet_lock = threading.Lock()
_quiet_state = {"depth": 0, "saved": False}


@contextlib.contextmanager
def _quiet_console() -> Iterator[None]:
    """Silence rich's global console, through which viser prints, for the block.

    viser 1.1.1 prints its banner (`ViserServer.__init__`) and "(viser) Server stopped"
    (the server thread, as `stop()` joins it) with `rich.print` whatever `verbose` says;
    `verbose=False` only silences its per-connection messages. rich's own switch for this
    is the console's `quiet` flag. Nested and concurrent blocks share one count, so the
    flag is restored only when the last block ends.
    """
    import rich

    console = rich.get_console()
    with _quiet_lock:
        if _quiet_state["depth"] == 0:
            _quiet_state["saved"] = console.quiet
            console.quiet = True
        _quiet_state["depth"] += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet_state["depth"] -= 1
            if _quiet_state["depth"] == 0:
                console.quiet = bool(_quiet_state["saved"])


@contextlib.contextmanager
def _recording_server() -> Iterator[viser.ViserServer]:
    with _quiet_console():
        server = viser.ViserServer(host="127.0.0.1", port=_free_loopback_port(), verbose=False)
        try:
            yield server
        finally:
            server.stop()


def replay_start_s(events: Mapping[str, Any]) -> float:
    """The trial time shown at recording time 0: LEAD_IN_S before the reach (or contact),
    from a trajectory sidecar's `events`."""
    reach = events.get("reach_start_s") or events.get("first_contact_s")
    return max(0.0, float(reach) - LEAD_IN_S) if reach is not None else 0.0


def watch_until_s(trials: Sequence[tuple[float, float | None, float]]) -> float:
    """The recording time by which every trial shown on one clock has played through its
    release + WATCH_AFTER_RELEASE_S (through its end when it never released).

    trials: (start_s, release_s or None, end_s) per trial, in trial time. With r_i the
    release + margin (or end_i): watch = min(max_i(r_i − start_i), max_i(end_i − start_i)).
    """
    if not trials:
        raise ValueError("watch_until_s needs at least one trial")
    length = max(end - start for start, _, end in trials)
    until = max(
        (end if release is None else release + WATCH_AFTER_RELEASE_S) - start
        for start, release, end in trials
    )
    return min(until, length)


def _replay_start(traj: Trajectory) -> float:
    return replay_start_s(traj.meta.get("events", {}))


def _placements(trajectories: Sequence[Trajectory]) -> list[tuple[Trajectory, str, Vec]]:
    """(trajectory, scene prefix, offset_world (3,)) of a single trial or an A|B pair."""
    if len(trajectories) == 1:
        return [(trajectories[0], "/trial", np.zeros(3))]
    if len(trajectories) == 2:
        return [
            (trajectories[0], "/a", -PAIR_OFFSET_M * VIEW_RIGHT_WORLD),
            (trajectories[1], "/b", PAIR_OFFSET_M * VIEW_RIGHT_WORLD),
        ]
    raise ValueError(f"a replay shows one trial or a pair, got {len(trajectories)}")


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
    elif link.startswith("finger_"):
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


@dataclass
class _FigureTrack:
    """The figure's per-frame node poses, rounded so that unchanged poses send nothing."""

    nodes: list[viser.SceneNodeHandle]
    position: Vec  # (n_frames, n_nodes, 3)
    wxyz: Vec  # (n_frames, n_turning, 4) for the first n_turning nodes (torso and limbs)
    shown_frame: int | None = None  # the frame whose poses the nodes hold


def _wxyz_yaw_pitch(yaw_rad: Vec, pitch_rad: Vec) -> Vec:
    """Quaternions (n, 4), (w, x, y, z), of R_z(yaw) R_y(pitch): a torso leaning forward."""
    c1, s1 = np.cos(yaw_rad / 2.0), np.sin(yaw_rad / 2.0)
    c2, s2 = np.cos(pitch_rad / 2.0), np.sin(pitch_rad / 2.0)
    return np.column_stack([c1 * c2, -s1 * s2, c1 * s2, s1 * c2])


def _add_figure(
    server: viser.ViserServer, prefix: str, fig: FigureFrames, offset: Vec
) -> _FigureTrack:
    """The torso box, cylinders between joints and spheres on them (clothing FIGURE_RGB,
    skin head and left hand; the right hand is the simulated hand's own node)."""
    scene = server.scene
    nodes: list[viser.SceneNodeHandle] = []
    positions, quats = [], []
    width, depth, height = fig.body.torso_box_m()
    pelvis, chest = fig.joint("pelvis") + offset, fig.joint("chest") + offset
    spine = (chest - pelvis) / np.linalg.norm(chest - pelvis, axis=1)[:, None]
    nodes.append(
        scene.add_box(f"{prefix}/figure/torso", dimensions=(depth, width, height), color=FIGURE_RGB)
    )
    positions.append(chest - spine * (height / 2.0))
    quats.append(_wxyz_yaw_pitch(fig.facing_rad, fig.torso_pitch_rad))
    for a, b, radius in fig.limbs:
        pa, pb = fig.joint(a) + offset, fig.joint(b) + offset
        length = float(np.median(np.linalg.norm(pb - pa, axis=1)))
        nodes.append(
            scene.add_cylinder(
                f"{prefix}/figure/{a}-{b}",
                radius=radius,
                height=length,
                color=FIGURE_RGB,
                radial_segments=12,
            )
        )
        positions.append((pa + pb) / 2.0)
        quats.append(wxyz_z_onto(pb - pa))
    for joint, radius in fig.body.joint_spheres():
        skin = joint in ("head", "l_hand")
        nodes.append(
            scene.add_icosphere(
                f"{prefix}/figure/{joint}",
                radius=radius,
                color=SKIN_RGB if skin else FIGURE_RGB,
                subdivisions=2,
            )
        )
        positions.append(fig.joint(joint) + offset)
    return _FigureTrack(
        nodes=nodes,
        position=np.round(np.stack(positions, axis=1), 3).astype(np.float64),
        wxyz=np.round(np.stack(quats, axis=1), 3).astype(np.float64),
    )


@dataclass
class _Placed:
    """One trajectory in the scene: its node handles and where its time window starts."""

    traj: Trajectory
    prefix: str
    offset: Vec
    nodes: list[viser.SceneNodeHandle]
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
        node = f"{prefix}/{name}"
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
    return _Placed(
        traj=traj,
        prefix=prefix,
        offset=offset,
        nodes=nodes,
        figure=figure,
        arrow_name=f"{prefix}/force",
        arrow_shown=False,
        start_s=_replay_start(traj),
        halos=halos,
    )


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
        node.position = tuple(np.round(pos[i] + placed.offset, 4))
        node.wxyz = tuple(np.round(wxyz_from_xyzw(quat[i]), 4))
    fig = placed.figure
    if fig.shown_frame != frame:  # only the nodes whose rounded pose changed
        n_turning = fig.wxyz.shape[1]
        if fig.shown_frame is None:
            moved = np.ones(len(fig.nodes), dtype=bool)
            turned = np.ones(n_turning, dtype=bool)
        else:
            moved = np.any(fig.position[frame] != fig.position[fig.shown_frame], axis=1)
            turned = np.any(fig.wxyz[frame] != fig.wxyz[fig.shown_frame], axis=1)
        for i in np.flatnonzero(moved).tolist():
            fig.nodes[i].position = tuple(fig.position[frame, i])
        for i in np.flatnonzero(turned).tolist():
            fig.nodes[i].wxyz = tuple(fig.wxyz[frame, i])
        fig.shown_frame = frame
    bottle_idx = placed.traj.body_names.index("bottle")
    bottle = pos[bottle_idx] + placed.offset
    for when, halo in placed.halos:
        showing = when <= t_s < when + EVENT_HALO_S
        if showing:
            halo.position = tuple(np.round(bottle, 3))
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


def _frame_count(placements: Sequence[tuple[Trajectory, str, Vec]]) -> tuple[int, float]:
    """(number of recorded frames, frame period dt in s) of a recording of these trials."""
    dt = 1.0 / float(placements[0][0].meta.get("record_fps", 30))
    length = max(float(t.arrays["frame_time_s"][-1]) - _replay_start(t) for t, _, _ in placements)
    return int(np.floor(length / dt + 1e-9)) + 1, dt


def _record(trajectories: Sequence[Trajectory]) -> bytes:
    placements = _placements(trajectories)
    n_frames, dt = _frame_count(placements)
    with _recording_server() as server:
        _light(server)
        server.scene.add_grid("/floor", width=10.0, height=10.0, position=(0.8, 0.0, 0.0))
        placed = [_place(server, t, prefix, off) for t, prefix, off in placements]
        serializer = server.get_scene_serializer()
        for i in range(n_frames):
            with server.atomic():  # one frame: clients apply it at once
                for p in placed:
                    _update(server, p, p.start_s + i * dt)
            serializer.insert_sleep(float(dt))
        return bytes(serializer.serialize())


def single_replay(traj: Trajectory) -> bytes:
    """`.viser` bytes of one trial, from LEAD_IN_S before the reach to the end."""
    return _record([traj])


def pair_replay(traj_a: Trajectory, traj_b: Trajectory) -> bytes:
    """`.viser` bytes of two trials side by side on one clock: A on the left, B on the right.

    Left and right as :func:`replay_view` frames it: A is shifted by −PAIR_OFFSET_M along
    VIEW_RIGHT_WORLD, B by +PAIR_OFFSET_M. Each starts LEAD_IN_S before its own reach, so
    both handovers happen at about the same time.
    """
    return _record([traj_a, traj_b])


def write_replay(data: bytes, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


# -- the view ---------------------------------------------------------------------------------


def project_to_view(
    points_world: npt.ArrayLike, camera: dict[str, Any], aspect: float = VIEW_ASPECT
) -> Vec:
    """Normalised view coordinates (n, 2) of points_world (n, 3); the view is [−1, 1]².

    A pinhole camera as three.js's PerspectiveCamera after `lookAt(look_at)` with the given
    up vector: z_c = unit(position − look_at), x_c = unit(up × z_c), y_c = z_c × x_c; a
    point p at camera coordinates (x, y, z) = R (p − position) lands at
    (x / (−z · tan(fov/2) · aspect), y / (−z · tan(fov/2))), fov the vertical field of
    view (`fov_rad`). Points at or behind the camera come out as NaN.
    """
    position = np.asarray(camera["position"], dtype=np.float64)
    z_c = position - np.asarray(camera["look_at"], dtype=np.float64)
    z_c /= np.linalg.norm(z_c)
    x_c = np.cross(np.asarray(camera["up"], dtype=np.float64), z_c)
    x_c /= np.linalg.norm(x_c)
    y_c = np.cross(z_c, x_c)
    rel = np.atleast_2d(np.asarray(points_world, dtype=np.float64)) - position
    x, y, z = rel @ x_c, rel @ y_c, rel @ z_c
    depth = np.where(-z > 1e-9, -z, np.nan)
    tan_half = math.tan(float(camera["fov_rad"]) / 2.0)
    return np.column_stack([x / (depth * tan_half * aspect), y / (depth * tan_half)])


def _frame_at_contact(traj: Trajectory) -> int:
    """The frame of first contact, else of the hand's closest approach to the bottle."""
    times = traj.arrays["frame_time_s"]
    contact = traj.meta.get("events", {}).get("first_contact_s")
    if contact is not None:
        return _index_at(times, float(contact))
    pos = traj.arrays["body_pos_world"]
    names = traj.body_names
    gap = np.linalg.norm(pos[:, names.index("taker_hand")] - pos[:, names.index("bottle")], axis=1)
    return int(np.argmin(gap))


UPPER_BODY_JOINTS = (
    "head",
    "neck",
    "chest",
    "pelvis",
    "l_shoulder",
    "r_shoulder",
    "l_elbow",
    "r_elbow",
    "l_hand",
    "r_hand",
)


def handover_points_world(
    traj: Trajectory, fig: FigureFrames, offset: Vec, whole_figure: bool = False
) -> Vec:
    """The points a view must show at first contact (n, 3), world frame, offset applied.

    The bottle (top and bottom), the palm and the fingers, the arm from its second link up,
    and the figure's upper body (the top of the head included), or all of it (feet too).
    """
    k = _frame_at_contact(traj)
    names = traj.body_names
    pos = traj.arrays["body_pos_world"][k]
    bottle = pos[names.index("bottle")]
    half = np.array([0.0, 0.0, assets.BOTTLE.height_m / 2])
    arm = [
        pos[i]
        for i, n in enumerate(names)
        if n.startswith(("lbr_iiwa_link_", "hand_palm", "finger_")) and n != "lbr_iiwa_link_1"
    ]
    head_top = fig.joint("head")[k] + np.array([0.0, 0.0, fig.body.head_radius_m])
    body = [fig.joint(j)[k] for j in (fig.joint_names if whole_figure else UPPER_BODY_JOINTS)]
    return np.vstack([bottle + half, bottle - half, *arm, head_top, *body]) + offset


def _fit_camera(points: Vec, aspect: float) -> dict[str, Any]:
    """The camera at VIEW_AZIMUTH/ELEVATION/FOV nearest the points keeping them in view.

    Aims at the points' centre, then alternately re-centres their projection and searches
    (bisection) the distance at which the farthest of them sits at VIEW_MARGIN.
    """
    direction = np.array(
        [
            math.cos(VIEW_ELEVATION_RAD) * math.cos(VIEW_AZIMUTH_RAD),
            math.cos(VIEW_ELEVATION_RAD) * math.sin(VIEW_AZIMUTH_RAD),
            math.sin(VIEW_ELEVATION_RAD),
        ]
    )
    up = np.array([0.0, 0.0, 1.0])
    look_at = (points.min(axis=0) + points.max(axis=0)) / 2.0

    def camera_at(distance_m: float, target: Vec) -> dict[str, Any]:
        return {
            "position": target + direction * distance_m,
            "look_at": target,
            "up": up,
            "fov_rad": VIEW_FOV_RAD,
        }

    def spread(distance_m: float, target: Vec) -> float:
        ndc = project_to_view(points, camera_at(distance_m, target), aspect)
        return float(np.nanmax(np.abs(ndc))) if np.isfinite(ndc).all() else math.inf

    distance = 3.0
    for _ in range(3):
        lo, hi = 0.5, 40.0
        for _ in range(50):
            mid = (lo + hi) / 2.0
            lo, hi = (lo, mid) if spread(mid, look_at) <= VIEW_MARGIN else (mid, hi)
        distance = hi
        camera = camera_at(distance, look_at)
        ndc = project_to_view(points, camera, aspect)
        centre = (ndc.min(axis=0) + ndc.max(axis=0)) / 2.0
        x_c = np.cross(up, direction)
        x_c /= np.linalg.norm(x_c)
        y_c = np.cross(direction, x_c)
        tan_half = math.tan(VIEW_FOV_RAD / 2.0)
        look_at = look_at + distance * tan_half * (centre[0] * aspect * x_c + centre[1] * y_c)
    lo, hi = 0.5, 40.0
    for _ in range(50):
        mid = (lo + hi) / 2.0
        lo, hi = (lo, mid) if spread(mid, look_at) <= VIEW_MARGIN else (mid, hi)
    return camera_at(hi, look_at)


def replay_view(
    trajectories: Sequence[Trajectory], *, aspect: float = VIEW_ASPECT
) -> dict[str, Any]:
    """How the page should show the replay of one trial or an A|B pair (JSON-able).

    Placement and clock as :func:`single_replay` / :func:`pair_replay` record them:
    - duration_s: the recording's length (its clock starts at 0);
    - trials (A first): start_s (the trial time at recording time 0), offset_world (m, the
      trial's shift in the scene) and events_s (reach_start, first_contact, release, drop,
      gave_up in recording time, each None when it did not happen);
    - watch_until_s: the recording time by which every trial has played through its release
      + WATCH_AFTER_RELEASE_S (through its end when there is no release), at most duration_s;
    - camera: position, look_at, up (world, m) and the vertical field of view as fov_rad
      (the unit of viser's `initialCameraFov` URL parameter: the client sets the focal
      length from tan(fov / 2)) and fov_deg, framing at first contact the arm, the bottle
      and the figure's upper body (a pair: the whole figures) of every trial at the page's
      aspect (width / height), from the side (VIEW_AZIMUTH_RAD, VIEW_ELEVATION_RAD).
    """
    placements = _placements(trajectories)
    n_frames, dt = _frame_count(placements)
    duration = n_frames * dt
    trials, points = [], []
    windows: list[tuple[float, float | None, float]] = []
    for traj, _, offset in placements:
        start = _replay_start(traj)
        events = traj.meta.get("events", {})
        events_s: dict[str, float | None] = {}
        for key in ("reach_start", "first_contact", "release", "drop", "gave_up"):
            when = events.get(f"{key}_s")
            events_s[key] = None if when is None else float(when) - start
        release = events.get("release_s")
        windows.append(
            (
                start,
                None if release is None else float(release),
                float(traj.arrays["frame_time_s"][-1]),
            )
        )
        trials.append(
            {"start_s": start, "offset_world": [float(v) for v in offset], "events_s": events_s}
        )
        points.append(
            handover_points_world(
                traj, figure_frames(traj), offset, whole_figure=len(placements) > 1
            )
        )
    camera = _fit_camera(np.vstack(points), aspect)
    return {
        "duration_s": duration,
        "aspect": aspect,
        "trials": trials,
        "watch_until_s": min(watch_until_s(windows), duration),
        "camera": {
            "position": [float(v) for v in camera["position"]],
            "look_at": [float(v) for v in camera["look_at"]],
            "up": [float(v) for v in camera["up"]],
            "fov_rad": float(camera["fov_rad"]),
            "fov_deg": math.degrees(float(camera["fov_rad"])),
        },
    }
