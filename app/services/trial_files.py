"""A trial's files as the server keeps them (`app.services.storage`): what its worker sent
back (`app.services.simulation.TrialFiles`), written under its key folder, and the
trajectory read back as the bytes a worker or a view takes.

The files are written before the trial's row names them, so a row never names a file that
is not there; a trial whose files were lost is re-simulated from its seed like an imported
one (`app.services.restoring`) only if its paths are cleared.
"""

from __future__ import annotations

from app.services import storage
from app.services.simulation import InfrastructureError, TrialFiles
from app.services.storage import Storage

TRAJECTORY_NPZ = "trajectory.npz"
TRAJECTORY_JSON = "trajectory.json"
REPLAY_VISER = "replay.viser"


def trial_dir(session_id: int, index_in_session: int) -> str:
    """The key folder of a trial's trajectory and replay: sessions/<id>/trials/<index>."""
    return storage.join("sessions", str(session_id), "trials", f"{index_in_session:05d}")


def write_trial_files(store: Storage, folder: str, files: TrialFiles) -> tuple[str, str]:
    """Write a trial's files into the key folder `folder`; return the keys of its
    trajectory `.npz` and its replay. The `.json` sidecar goes first: the `.npz` names the
    trajectory, and a reader opens its sidecar.

    Raises InfrastructureError when the store refuses (the trial is retried)."""
    try:
        store.write(storage.join(folder, TRAJECTORY_JSON), files.trajectory_json)
        npz = store.write(storage.join(folder, TRAJECTORY_NPZ), files.trajectory_npz)
        replay = store.write(storage.join(folder, REPLAY_VISER), files.replay_viser)
    except OSError as exc:
        raise InfrastructureError(
            f"cannot write the trial's files into {folder} of {store.url}: {exc}"
        ) from exc
    return npz, replay


def read_trajectory(store: Storage, npz_key: str) -> tuple[bytes, bytes]:
    """A stored trajectory's (`.npz`, `.json`) bytes. FileNotFoundError when either is
    missing, OSError when the store cannot be read."""
    return store.read(npz_key), store.read(storage.sibling(npz_key, ".json"))
