"""Where the server writes what its workers send back: a trial's trajectory and replay, and
A|B pair replays, under the data root (`Settings.data_dir`), each file written whole or not
at all (a `.part` file renamed into place), so a reader never sees half a file; a crash
mid-write leaves at most a stray `.part` file. The files are not fsynced: like the server's
trial rows (written with SQLite's synchronous=NORMAL), they survive a crash of the server,
not a power cut; a trial whose files were lost is re-simulated from its seed like an
imported one (app.services.restoring) only if its paths are cleared.

Workers return bytes (`app.services.simulation`), so a worker on another machine (a Ray
node, `app.services.ray_pool`) never needs this machine's disk; the database stores the
paths relative to the data root (`app.services.files`).
"""

from __future__ import annotations

import secrets
from pathlib import Path

from app.services.simulation import InfrastructureError, TrialFiles

TRAJECTORY_NPZ = "trajectory.npz"
TRAJECTORY_JSON = "trajectory.json"
REPLAY_VISER = "replay.viser"


def trial_dir(data_dir: Path, session_id: int, index_in_session: int) -> Path:
    """Where a trial's trajectory and replay live: <data_dir>/sessions/<id>/trials/<index>."""
    return data_dir / "sessions" / str(session_id) / "trials" / f"{index_in_session:05d}"


def write_whole(path: Path, data: bytes) -> Path:
    """Write `data` to `path` through a `.part` file renamed into place; return `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f"{path.name}.{secrets.token_hex(4)}.part")
    try:
        partial.write_bytes(data)
        partial.replace(path)
    finally:
        partial.unlink(missing_ok=True)
    return path


def write_trial_files(folder: Path, files: TrialFiles) -> tuple[Path, Path]:
    """Write a trial's files into `folder`; return (trajectory `.npz`, replay). The `.json`
    sidecar goes first: the `.npz` names the trajectory, and a reader opens its sidecar.

    Raises InfrastructureError when the disk refuses (the trial is retried)."""
    try:
        write_whole(folder / TRAJECTORY_JSON, files.trajectory_json)
        npz = write_whole(folder / TRAJECTORY_NPZ, files.trajectory_npz)
        replay = write_whole(folder / REPLAY_VISER, files.replay_viser)
    except OSError as exc:
        raise InfrastructureError(f"cannot write the trial's files into {folder}: {exc}") from exc
    return npz, replay


def read_trajectory(npz: Path) -> tuple[bytes, bytes]:
    """A saved trajectory's (`.npz`, `.json`) bytes, as a worker takes them."""
    return npz.read_bytes(), npz.with_suffix(".json").read_bytes()
