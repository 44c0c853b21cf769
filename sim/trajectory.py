"""Recorded trajectories: arrays in `.npz` plus a JSON sidecar; same seed -> same bytes.

Arrays (n_frames at 30 fps, n_steps at the physics rate, n_bodies moving bodies):

| name                  | shape                   | meaning                                    |
|-----------------------|-------------------------|--------------------------------------------|
| frame_time_s          | (n_frames,)             | time of each recorded frame                |
| body_pos_world        | (n_frames, n_bodies, 3) | link/body frame origins, world frame (m)   |
| body_quat_xyzw        | (n_frames, n_bodies, 4) | their orientations, PyBullet's (x,y,z,w)   |
| step_time_s           | (n_steps,)              | time of each physics step                  |
| ft_force_world_n      | (n_steps, 3)            | wrist F/T force, tared for the hand, world |
| ft_torque_sensor_nm   | (n_steps, 3)            | wrist F/T torque in the sensor frame       |
| human_force_n         | (n_steps,)              | ‖F_human‖ the controller sees (filtered)   |
| pull_force_world_n    | (n_steps, 3)            | force of the person's arm on their hand    |
| finger_command_counts | (n_steps,)              | finger law output p (0 open .. 255 closed) |
| finger_q_rad          | (n_steps, 9)            | phalanx joint angles                       |
| reference_pos_world   | (n_steps, 3)            | trajectory generator output x_ref          |
| bottle_pos_world      | (n_steps, 3)            | the bottle's centre                        |
| palm_pos_world        | (n_steps, 3)            | the robot's palm (flange) origin           |
| taker_hand_pos_world  | (n_steps, 3)            | the person's hand                          |
| tracked_time_s        | (n_tracked,)            | when each tracker sample reached the robot |
| tracked_hand_world    | (n_tracked, 3)          | tracked hand positions                     |

`body_names` in the sidecar names the n_bodies columns. The sidecar also holds the
context, parameters, seed, versions, metrics, events and every array's shape.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

# The arrays recorded at every physics step (sim/trial_recorder.py appends to them).
STEP_ARRAY_NAMES: tuple[str, ...] = (
    "step_time_s",
    "ft_force_world_n",
    "ft_torque_sensor_nm",
    "human_force_n",
    "pull_force_world_n",
    "finger_command_counts",
    "finger_q_rad",
    "reference_pos_world",
    "bottle_pos_world",
    "palm_pos_world",
    "taker_hand_pos_world",
)
ARRAY_NAMES: tuple[str, ...] = (
    "frame_time_s",
    "body_pos_world",
    "body_quat_xyzw",
    *STEP_ARRAY_NAMES,
    "tracked_time_s",
    "tracked_hand_world",
)
FORMAT_VERSION = 1
_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


@dataclass
class Trajectory:
    """All recorded arrays of one trial and the sidecar metadata that reproduces it."""

    arrays: dict[str, npt.NDArray[Any]]
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        missing = [n for n in ARRAY_NAMES if n not in self.arrays]
        if missing:
            raise ValueError(f"trajectory lacks arrays {missing}")

    @property
    def body_names(self) -> list[str]:
        return list(self.meta["body_names"])

    def sidecar(self) -> dict[str, Any]:
        """The JSON sidecar: the metadata plus the shape and dtype of every array."""
        shapes = {n: list(self.arrays[n].shape) for n in ARRAY_NAMES}
        dtypes = {n: str(self.arrays[n].dtype) for n in ARRAY_NAMES}
        return {
            "format_version": FORMAT_VERSION,
            **self.meta,
            "array_shapes": shapes,
            "array_dtypes": dtypes,
        }

    def npz_bytes(self) -> bytes:
        """The arrays as an `.npz` whose bytes depend only on the arrays.

        numpy.savez stamps the current time into the zip; this writes the same format
        with a fixed timestamp, so identical arrays give identical files.
        """
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in ARRAY_NAMES:
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_FIXED_ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                with zf.open(info, "w") as fh:
                    np.lib.format.write_array(
                        fh, np.ascontiguousarray(self.arrays[name]), allow_pickle=False
                    )
        return buffer.getvalue()

    def sidecar_bytes(self) -> bytes:
        return (json.dumps(self.sidecar(), indent=2, sort_keys=True) + "\n").encode()

    def save(self, directory: Path, stem: str = "trajectory") -> tuple[Path, Path]:
        """Write `<stem>.npz` and `<stem>.json` into directory; return both paths."""
        directory.mkdir(parents=True, exist_ok=True)
        npz = directory / f"{stem}.npz"
        side = directory / f"{stem}.json"
        npz.write_bytes(self.npz_bytes())
        side.write_bytes(self.sidecar_bytes())
        return npz, side


def load(npz_path: Path) -> Trajectory:
    """Read a trajectory written by :meth:`Trajectory.save` (the sidecar sits beside it)."""
    return from_bytes(npz_path.read_bytes(), npz_path.with_suffix(".json").read_bytes())


def from_bytes(npz: bytes, sidecar: bytes) -> Trajectory:
    """The trajectory of :meth:`Trajectory.npz_bytes` and :meth:`Trajectory.sidecar_bytes`
    (what a trial's worker sends back, or the two files read whole)."""
    meta = json.loads(sidecar)
    with np.load(io.BytesIO(npz), allow_pickle=False) as data:
        arrays = {n: data[n] for n in ARRAY_NAMES}
    meta = {
        k: v for k, v in meta.items() if k not in ("format_version", "array_shapes", "array_dtypes")
    }
    return Trajectory(arrays=arrays, meta=meta)
