"""The replay's camera: where the page's view of a recording looks from, and how far.

Side-on, from the person's right (the hand that takes the bottle faces the camera), a
little behind the robot's plane and above, the robot on the right of the view and the
person on the left, close enough that at first contact the arm, the bottle and the
person's upper body fill most of it (:func:`_fit_camera` on
:func:`handover_points_world`). :func:`project_to_view` is the pinhole model the page's
three.js camera uses; VIEW_RIGHT_WORLD is the view's horizontal right axis, along which
sim/replay.py shifts the two trials of a pair. sim/replay.py's `replay_view` puts the
camera into what the page is told.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from sim import assets
from sim.figure import FigureFrames
from sim.replay_clock import _index_at
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]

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
