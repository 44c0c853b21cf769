"""The episode's events, and when they cut the trial short.

One job: note the first time (s, trial time) each event of sim/metrics.py Events happens:
the context estimate, tracking lost, the reach starting (the hand within
metrics.REACH_ZONE_M of the grip point), first contact, the person giving up, and, from
the contacts and positions after each physics step, the release (no robot-bottle contact
for RELEASE_CLEAR_S, dated from when the contact ended), a drop (the bottle's centre below
DROP_HEIGHT_M) and a collision (taker hand on robot with more than COLLISION_FORCE_N
of total normal force). A release ends the trial after_release_s later; a drop or a
give-up after after_failure_s.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from pybullet_utils.bullet_client import BulletClient

from sim import metrics as outcome
from sim import taker, world

Vec = npt.NDArray[np.float64]

RELEASE_CLEAR_S = 0.05
COLLISION_FORCE_N = 10.0
DROP_HEIGHT_M = 0.6


class EpisodeEvents:
    """Event times (s) as they happen, and the physics step the trial ends at."""

    def __init__(
        self, *, end_step: int, after_release_s: float, after_failure_s: float, dt_s: float
    ) -> None:
        self.ev: dict[str, float | None] = {k: None for k in outcome.Events.__dataclass_fields__}
        self.end_step = end_step  # the trial stops before this physics step
        self.after_release_s = after_release_s
        self.after_failure_s = after_failure_s
        self.dt_s = dt_s
        self.no_contact_since: float | None = None

    @property
    def track_lost(self) -> bool:
        return self.ev["track_lost_s"] is not None

    @property
    def released(self) -> bool:
        return self.ev["release_s"] is not None

    def note_tracking(self, lost_at_s: float | None) -> None:
        """The tracker's loss time, if it lost the hand; a loss after the handover harms
        nothing."""
        ev = self.ev
        if lost_at_s is not None and ev["track_lost_s"] is None and ev["release_s"] is None:
            ev["track_lost_s"] = lost_at_s

    def note_context(self, t_s: float) -> None:
        self.ev["context_time_s"] = t_s

    def note_reach(self, t_s: float, hand_world: Vec, grip_point_world: Vec) -> None:
        """Before the person's step: the reach starts when the hand enters the zone."""
        ev = self.ev
        if (
            ev["reach_start_s"] is None
            and math.hypot(*(hand_world - grip_point_world)) < outcome.REACH_ZONE_M
        ):
            ev["reach_start_s"] = t_s

    def note_taker(self, t_s: float, step: int, the_taker: taker.Taker) -> None:
        """After the person's step at physics step `step`: first contact, giving up."""
        ev = self.ev
        if the_taker.grasp_time_s is not None and ev["first_contact_s"] is None:
            ev["first_contact_s"] = the_taker.grasp_time_s
        if the_taker.phase is taker.Phase.GAVE_UP and ev["gave_up_s"] is None:
            ev["gave_up_s"] = t_s
            self.end_step = min(self.end_step, step + int(self.after_failure_s / self.dt_s))

    def note_after_step(
        self,
        client: BulletClient,
        w: world.World,
        *,
        step: int,
        t_s: float,
        t_after_s: float,
        bottle_pos_world: Vec,
    ) -> None:
        """After physics step `step` (from t_s to t_after_s): release, drop, collision.

        `bottle_pos_world` (3,) m is the bottle's centre read before the step.
        """
        ev = self.ev
        if ev["first_contact_s"] is not None and ev["release_s"] is None:
            touching = len(client.getContactPoints(w.robot, w.bottle)) > 0
            if touching:
                self.no_contact_since = None
            elif self.no_contact_since is None:
                self.no_contact_since = t_after_s
            elif t_after_s - self.no_contact_since >= RELEASE_CLEAR_S:
                ev["release_s"] = self.no_contact_since
                self.end_step = min(self.end_step, step + int(self.after_release_s / self.dt_s))
        if ev["drop_s"] is None and bottle_pos_world[2] < DROP_HEIGHT_M:
            ev["drop_s"] = t_s
            self.end_step = min(self.end_step, step + int(self.after_failure_s / self.dt_s))
        if ev["collision_s"] is None:
            hits = client.getContactPoints(w.taker_hand, w.robot)
            if sum(c[9] for c in hits) > COLLISION_FORCE_N:
                ev["collision_s"] = t_after_s

    def events(self) -> outcome.Events:
        return outcome.Events(**self.ev)
