"""The replay's clock: which trial time a recording starts at (LEAD_IN_S before the
person's reach), how many frames it has, which recorded sample a time shows, and by when a
trial on one clock has been watched (its release + WATCH_AFTER_RELEASE_S).

Times here are trial time (a trajectory's own clock) unless they say recording time (the
`.viser` file's clock, 0 at the replay's start). Used by sim/replay.py (recording and the
page's view) and sim/replay_scene.py (what each frame shows).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
LEAD_IN_S = 2.5  # replay from this long before the person's reach starts
WATCH_AFTER_RELEASE_S = 0.3  # a trial has played through once this long past its release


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


def _index_at(times: npt.NDArray[np.float64], t_s: float) -> int:
    """Index of the last sample at or before t_s (the first one before the recording)."""
    return max(0, int(np.searchsorted(times, t_s + 1e-9, side="right")) - 1)


def _frame_count(placements: Sequence[tuple[Trajectory, str, Vec]]) -> tuple[int, float]:
    """(number of recorded frames, frame period dt in s) of a recording of these trials."""
    dt = 1.0 / float(placements[0][0].meta.get("record_fps", 30))
    length = max(float(t.arrays["frame_time_s"][-1]) - _replay_start(t) for t, _, _ in placements)
    return int(np.floor(length / dt + 1e-9)) + 1, dt
