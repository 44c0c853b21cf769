"""Replay files: a trial's own (sent back by its worker) and A|B pairs, built once and cached; and
each replay's view (camera, events and watch time for the page, `sim.replay.replay_view`).

A pair replay is ONE recording with both trials side by side on one clock (A left, B
right, `sim.replay.pair_replay`), written to <data_dir>/pairs/<a>_<b>.viser the first time
it is asked for (built in the trial pool, never on the event loop:
`app.services.pair_builds`) and served from the file afterwards. The force curve under the
replay comes from the trajectory file.

A view is pure numpy over the recorded arrays (about 80 ms): it is computed in the
request's thread the first time it is asked for and kept in <data_dir>/views/ as JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from app.services.trial_files import write_whole

FORCE_CURVE_HZ = 30.0


def pair_path(data_dir: Path, trial_a: int, trial_b: int) -> Path:
    return data_dir / "pairs" / f"{trial_a}_{trial_b}.viser"


def force_curve(trajectory_npz: str) -> dict[str, Any]:
    """‖F_human‖ (N) over time, resampled at 30 Hz, with contact and release times (s).

    replay_start_s: the trial time at which the replay's clock starts (sim.replay), so a
    page can draw the replay's playhead on the curve.
    """
    from sim.replay import replay_start_s

    path = Path(trajectory_npz)
    meta = json.loads(path.with_suffix(".json").read_text())
    with np.load(path, allow_pickle=False) as data:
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


def view_path(data_dir: Path, *trial_ids: int) -> Path:
    """Where the view of the replay of `trial_ids` (one trial, or A then B) is kept."""
    return data_dir / "views" / f"{'_'.join(str(t) for t in trial_ids)}.json"


def replay_view(trajectories_npz: list[str], out: Path) -> dict[str, Any]:
    """The view of the replay of these trajectories (one, or A then B), from `out` if it was
    computed before, else computed (`sim.replay.replay_view`) and written there atomically.
    """
    if out.is_file():
        try:
            cached: dict[str, Any] = json.loads(out.read_text())
            return cached
        except (OSError, ValueError):
            pass  # a torn or unreadable file: compute it again
    from sim import replay, trajectory

    view = replay.replay_view([trajectory.load(Path(p)) for p in trajectories_npz])
    write_whole(out, json.dumps(view).encode())
    return view
