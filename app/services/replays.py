"""Replay files: a trial's own (sent back by its worker) and A|B pairs, built once and kept;
and each replay's view (camera, events and watch time for the page, `sim.replay.replay_view`),
all read and written through the server's storage (`app.services.storage`).

A pair replay is ONE recording with both trials side by side on one clock (A left, B
right, `sim.replay.pair_replay`), kept as pairs/<a>_<b>.viser once it was asked for (built
in the trial pool, never on the event loop: `app.services.pair_builds`) and served from
there afterwards. The force curve under the replay comes from the trajectory file.

A view is pure numpy over the recorded arrays (about 80 ms): it is computed in the
request's thread the first time it is asked for and kept as views/<ids>.json.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np

from app.services import storage, trial_files
from app.services.storage import Storage

FORCE_CURVE_HZ = 30.0


def pair_key(trial_a: int, trial_b: int) -> str:
    """The key of the A|B replay of two trials (A first)."""
    return storage.join("pairs", f"{trial_a}_{trial_b}.viser")


def view_key(*trial_ids: int) -> str:
    """The key of the view of the replay of `trial_ids` (one trial, or A then B)."""
    return storage.join("views", f"{'_'.join(str(t) for t in trial_ids)}.json")


def force_curve(store: Storage, trajectory_npz: str) -> dict[str, Any]:
    """‖F_human‖ (N) over time, resampled at 30 Hz, with contact and release times (s), from
    the stored trajectory `trajectory_npz` (a key).

    replay_start_s: the trial time at which the replay's clock starts (sim.replay), so a
    page can draw the replay's playhead on the curve.
    """
    from sim.replay import replay_start_s

    npz, sidecar = trial_files.read_trajectory(store, trajectory_npz)
    meta = json.loads(sidecar)
    with np.load(io.BytesIO(npz), allow_pickle=False) as data:
        t = np.asarray(data["step_time_s"], dtype=np.float64)
        force = np.asarray(data["human_force_n"], dtype=np.float64)
    magnitude = np.linalg.norm(force, axis=1) if force.ndim == 2 else np.abs(force)
    grid = np.arange(t[0], t[-1], 1.0 / FORCE_CURVE_HZ) if len(t) > 1 else t
    events = meta.get("events", {})
    return {
        "time_s": [round(float(v), 4) for v in grid],
        "human_force_n": [round(float(v), 3) for v in np.interp(grid, t, magnitude)],
        "first_contact_s": events.get("first_contact_s"),
        "release_s": events.get("release_s"),
        "replay_start_s": replay_start_s(events),
    }


def replay_view(store: Storage, trajectories_npz: list[str], out: str) -> dict[str, Any]:
    """The view of the replay of these stored trajectories (keys: one, or A then B), read
    from the key `out` if it was computed before, else computed (`sim.replay.replay_view`)
    and written there whole."""
    try:  # one read, not a check and then a read (a round trip each in an object store)
        cached: dict[str, Any] = json.loads(store.read(out))
        return cached
    except (OSError, ValueError):
        pass  # not computed yet, or a torn or unreadable file: compute it
    from sim import replay, trajectory

    view = replay.replay_view(
        [trajectory.from_bytes(*trial_files.read_trajectory(store, p)) for p in trajectories_npz]
    )
    store.write(out, json.dumps(view).encode())
    return view
