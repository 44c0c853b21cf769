"""Geometry the figure's modules share: body-frame directions, angle wrapping, two-link IK.

two_link_ik puts the middle joint of a two-link chain (sim/figure.py: the right elbow
reaching the recorded hand, and both knees); _rot turns body-frame horizontal offsets into
the world and _wrap wraps angles (used by sim/body_path.py, sim/gait.py and sim/figure.py,
the only modules that import these two private helpers). Pure numpy. No constants, so
nothing to cite: the IK is the law of cosines.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]


def two_link_ik(root: Vec, target: Vec, len_a_m: float, len_b_m: float, pole: Vec) -> Vec:
    """Middle joint (n, 3) of a two-link chain root -> mid -> target, bent towards pole.

    root, target, pole: (n, 3). With d = |target − root| (clamped to the reachable range
    [|a − b|, a + b]) the law of cosines puts the middle joint at x = (a² − b² + d²) / 2d
    along the root-target line and h = √(a² − x²) off it, in the plane spanned by the line
    and the pole direction (the pole's part orthogonal to the line).
    """
    axis = target - root
    d = np.linalg.norm(axis, axis=1)
    n = axis / np.maximum(d, 1e-9)[:, None]
    d = np.clip(d, abs(len_a_m - len_b_m) + 1e-6, len_a_m + len_b_m - 1e-9)
    x = (len_a_m**2 - len_b_m**2 + d**2) / (2.0 * d)
    h = np.sqrt(np.maximum(len_a_m**2 - x**2, 0.0))
    side = pole - np.sum(pole * n, axis=1)[:, None] * n
    side /= np.maximum(np.linalg.norm(side, axis=1), 1e-9)[:, None]
    return np.asarray(root + x[:, None] * n + h[:, None] * side, dtype=np.float64)


def _rot(yaw_rad: Vec, local_xy: tuple[float, float]) -> Vec:
    """Body-frame horizontal vectors (x forward, y left) in the world: (n, 2)."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    x, y = local_xy
    return np.stack([c * x - s * y, s * x + c * y], axis=1)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi
