"""Where a trial's wall time goes: a lap clock over the sections of the simulation loop.

`handover bench sim --profile` passes a :class:`StepClock` to :func:`sim.trial.run_trial`;
every other caller passes none and gets :data:`NO_CLOCK`, whose laps do nothing. A lap
charges the time since the previous lap to the named section, so the sections of one trial
add up to its whole wall time (perf_counter, seconds).
"""

from __future__ import annotations

import time
from collections import defaultdict

# The sections, in the order a trial meets them (docs/benchmarks.md, "Where a trial's
# time goes").
SECTIONS = (
    "world build",
    "state and sensor reads",
    "the taker",
    "control law",
    "recording",
    "physics stepping",
    "contact queries and events",
    "metrics",
)


class StepClock:
    """Seconds per section, accumulated over every trial run with this clock."""

    def __init__(self) -> None:
        self.seconds: defaultdict[str, float] = defaultdict(float)
        self.last = time.perf_counter()

    def start(self) -> None:
        """Start a trial: time from now on is charged to the next lap."""
        self.last = time.perf_counter()

    def lap(self, section: str) -> None:
        """Charge the time since the last lap (or start) to `section`."""
        now = time.perf_counter()
        self.seconds[section] += now - self.last
        self.last = now


class _NoClock(StepClock):
    def start(self) -> None:
        pass

    def lap(self, section: str) -> None:
        pass


NO_CLOCK: StepClock = _NoClock()
