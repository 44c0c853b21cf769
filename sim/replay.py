"""Trajectories -> `.viser` recordings (one trial, or two side by side on one clock).

A recording is built by a throw-away viser server bound to loopback (no browser needs to be
connected and nothing waits for real time): the scene is added once, then every frame's
poses are set and `insert_sleep(1/30)` advances the recording's clock. viser's own client
plays the bytes with `?playbackPath=`. Recording prints nothing (viser's banner and its
"Server stopped" line are silenced, see :func:`_quiet_console`).

The parts, one job each: sim/replay_scene.py draws the scene (arm, hand, bottle, the
force arrow and the event halos, and the colours) and moves it frame by frame, with
sim/replay_figure.py drawing the person (FIGURE_RGB) and sim/replay_tracks.py sending each
frame's changed poses; sim/replay_clock.py is the clock (a recording starts LEAD_IN_S before
the person's reach and ends with the trial; when a trial has been watched);
sim/replay_camera.py frames the page's view. This module keeps the entry points:
:func:`single_replay`, :func:`pair_replay`, :func:`write_replay` and :func:`replay_view`
(the page frames the view with it: side-on, from the person's right). Every public name
of those modules that callers read as `sim.replay.X` is re-exported here (`__all__`).

A pair puts A on the left and B on the right of the view as :func:`replay_view` frames
it: the two trials are shifted ∓PAIR_OFFSET_M along the view's horizontal right axis, so
both handovers are seen from the same angle and distance.
"""

from __future__ import annotations

import contextlib
import math
import socket
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import viser

from sim.figure import figure_frames
from sim.replay_camera import (
    UPPER_BODY_JOINTS,
    VIEW_ASPECT,
    VIEW_AZIMUTH_RAD,
    VIEW_ELEVATION_RAD,
    VIEW_FOV_RAD,
    VIEW_MARGIN,
    VIEW_RIGHT_WORLD,
    _fit_camera,
    handover_points_world,
    project_to_view,
)
from sim.replay_clock import (
    LEAD_IN_S,
    WATCH_AFTER_RELEASE_S,
    _frame_count,
    _replay_start,
    replay_start_s,
    watch_until_s,
)
from sim.replay_figure import FIGURE_RGB, wxyz_z_onto
from sim.replay_scene import (
    ARM_RGB,
    CONTACT_RGB,
    EVENT_HALO_S,
    FORCE_ARROW_M_PER_N,
    G_BOTTLE_N,
    GROUND_RGB,
    MESH_DIR,
    RELEASE_RGB,
    SKIN_RGB,
    SKY_RGB,
    _light,
    _place,
    _update,
    human_force_on_bottle_world,
    wxyz_from_xyzw,
)
from sim.trajectory import Trajectory

__all__ = [
    "ARM_RGB",
    "CONTACT_RGB",
    "EVENT_HALO_S",
    "FIGURE_RGB",
    "FORCE_ARROW_M_PER_N",
    "GROUND_RGB",
    "G_BOTTLE_N",
    "LEAD_IN_S",
    "MESH_DIR",
    "PAIR_OFFSET_M",
    "RELEASE_RGB",
    "SKIN_RGB",
    "SKY_RGB",
    "UPPER_BODY_JOINTS",
    "VIEW_ASPECT",
    "VIEW_AZIMUTH_RAD",
    "VIEW_ELEVATION_RAD",
    "VIEW_FOV_RAD",
    "VIEW_MARGIN",
    "VIEW_RIGHT_WORLD",
    "WATCH_AFTER_RELEASE_S",
    "handover_points_world",
    "human_force_on_bottle_world",
    "pair_replay",
    "project_to_view",
    "replay_start_s",
    "replay_view",
    "single_replay",
    "watch_until_s",
    "write_replay",
    "wxyz_from_xyzw",
    "wxyz_z_onto",
]

Vec = npt.NDArray[np.float64]

# Each trial of a pair is shifted this far along VIEW_RIGHT_WORLD (A −, B +): one scene
# (the arm plus the figure's whole path during a replay, 0.2 m spare on each side) spans
# up to 3.7 m along that axis over static and dynamic people from 0.1 to 1.6 m/s, the far
# end being a fast walker's start (tests check it on real trials).
PAIR_OFFSET_M = 1.95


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
