"""The person in a replay: a torso box, limbs and joints drawn from sim/figure.py's frames.

The limbs are one batched mesh and the joints two (a colour each), so that a frame moves
the whole figure in a few messages (sim/replay_tracks.py).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import trimesh
import viser

from sim.figure import FigureFrames
from sim.replay_tracks import _BatchTrack, _PoseTrack

Vec = npt.NDArray[np.float64]

# FIGURE_RGB is the person's clothing and nothing else in the scene uses its hue (a browser
# test finds the figure's pixels by it); SKIN_RGB the head and hands (and the simulated
# hand's box, sim/replay_scene.py).
FIGURE_RGB = (125, 60, 200)
SKIN_RGB = (224, 172, 132)


def wxyz_z_onto(direction: Vec) -> Vec:
    """Quaternions (n, 4), viser's (w, x, y, z), turning +z onto each row of direction (n, 3).

    The shortest arc: q ∝ (1 + ẑ·d, ẑ × d) for unit d; d = −ẑ turns about x.
    """
    d = direction / np.maximum(np.linalg.norm(direction, axis=1), 1e-12)[:, None]
    q = np.column_stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))])
    flipped = q[:, 0] < 1e-9
    q[flipped] = (0.0, 1.0, 0.0, 0.0)
    return np.asarray(q / np.linalg.norm(q, axis=1)[:, None], dtype=np.float64)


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
