"""The simulated person who takes the bottle (the tracker that watches them: sim/tracker.py).

The person's hand is a rigid body driven towards a moving target by a force-limited
constraint (never teleported), so every force between the person and the robot comes out
of the physics. Phases: APPROACH at the context speed s from 1.6-2.0 m, REACH (a
static taker stops walking and reaches out; a dynamic one keeps walking), GRASP (a grip
constraint between hand and bottle whose force is capped at the person's grip strength),
PULL (back towards the body when static, speeding up smoothly over PULL_RAMP_S; along the
path when dynamic; harder the longer the robot holds on), then WALK ON with the bottle, or
GIVE UP (let go) when the robot does not release in time. The grip closes over
grip_close_s (its force cap ramps up from 10 % of the grip strength), and a bottle dragged
more than GRIP_SLIP_OFF_M out of the person's grip slips out of it: a robot that lets go
before the person holds firmly drops the bottle. A dynamic taker comes in diagonally from
the front and walks through: from the moment the hand reaches the bottle its path bends,
over TURN_S, from the approach direction −(cos θ, sin θ) to the leaving direction
(cos θ, −sin θ), keeping its sideways part, as a person does who takes a bottle in passing
and walks on round the robot; the grip closes a reaction delay after that arrival.

Per-seed variation of the person, all uniform in the ranges below:

| quantity                               | static (s < 0.35 m/s)| dynamic (s ≥ 0.35 m/s)|
|----------------------------------------|----------------------|-----------------------|
| start distance from the bottle (m)     | 1.6 .. 2.0           | 1.6 .. 2.0            |
| approach heading from +x (deg)         | −20 .. 20            | ±(15 .. 35)           |
| hand height relative to the grip (m)   | −0.03 .. 0.03        | −0.03 .. 0.03         |
| reach: stop walking at distance (m)    | 0.30 .. 0.40         | (keeps walking)       |
| reach peak speed (m/s)                 | 0.6 .. 0.9           | s                     |
| reaction delay before closing (s)      | 0.05 .. 0.15         | 0.10 .. 0.20          |
| hand speed kept while grasping (of s)  | (stops)              | 0.60 .. 0.90          |
| grip strength (N)                      | 70 .. 120            | 70 .. 120             |
| grip closing time to full strength (s) | 0.15 .. 0.30         | 0.15 .. 0.30          |
| pull: initial force (N)                | 25 .. 40             | 25 .. 40              |
| pull: force growth (N/s)               | 60 .. 100            | 60 .. 120             |
| pull: maximum force (N)                | 60 .. 90             | 70 .. 100             |
| pull speed back to the body (m/s)      | 0.45 .. 0.70         | (walking speed s)     |
| gives up after holding for (s)         | 1.5 .. 2.5           | 0.8 .. 1.4            |

"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet
from pybullet_utils.bullet_client import BulletClient

Vec = npt.NDArray[np.float64]

# The authors drew one of four levels of approach, 1-2 "static" and 3-4 "dynamic", and
# logged hand speeds of about 0.11-0.58 m/s (docs/sources.md). Ours: taking the levels as
# even (about 0.11, 0.27, 0.42 and 0.58 m/s), a person faster than the midpoint of levels 2
# and 3 walks through the handover instead of stopping for it.
DYNAMIC_SPEED_M_PER_S = 0.35
# The contexts a trial accepts: from a slow stroll up to a runner passing a water station.
CONTEXT_MIN_M_PER_S = 0.1
CONTEXT_MAX_M_PER_S = 1.6
GRASP_RADIUS_M = 0.04
GRIP_TOUCH_FRACTION = 0.1  # of the grip strength, at first touch
GRIP_SLIP_OFF_M = 0.05  # the bottle slips out of the person's hand beyond this offset
# A grasp closed off the bottle's axis holds less: the hand closes on the bottle with its
# fingertips instead of its palm. Tip pinch is a sixth to a fifth of a full grip (Mathiowetz
# et al. 1985, "Grip and pinch strength: normative data for adults"), rounded here to a
# fifth; a hand about 8.5 cm broad (adult hand breadth). Ours: that a hand closes on its
# fingertips alone once it is half its breadth off the axis, the hold falling linearly
# until then.
PINCH_FRACTION = 0.2
HALF_HAND_BREADTH_M = 0.042
# A slip the fingers feel makes a person grip harder about 70 ms later (Johansson & Westling
# 1984, the slip-triggered grip response of precision grip). Ours: the slip felt (5 mm) and
# that the answer takes the bottle in the whole hand where it now sits, unless the bottle
# has slid GRIP_SLIP_OFF_M and is gone first.
SLIP_FELT_M = 0.005
SLIP_REFLEX_S = 0.07
# The hand's centre when its palm touches the bottle: bottle radius + half the hand's depth.
HAND_STANDOFF_M = 0.045 + 0.045
# The delay from the hand's arrival to the grip closing: a static taker has stopped and
# closes at leisure (ours); a dynamic one closes after a visuomotor latency, from the about
# 0.1 s a visually guided grasp takes to correct its course (Paulignan et al. 1991) to a
# simple visual reaction time of about 0.2 s.
STATIC_REACTION_S = (0.05, 0.15)
DYNAMIC_REACTION_S = (0.10, 0.20)
# Ours: a dynamic taker's hand turns from the approach to the leaving direction over this
# time from its arrival (checked against the paper's dynamic contact times, 0.3-0.6 s).
TURN_S = 0.3
APPROACH_FORCE_N = 40.0
CARRY_FORCE_N = 80.0
MAX_TARGET_LEAD_M = 0.12
# A static taker's pull back speeds up over this time (minimum-jerk profile), calibrated so
# the initial policy's static contact time, handover time and bottle jerk land on the real
# robot's medians (0.29 s, 0.56 s, 225; handover-outcomes-2015): a pull started at full
# speed made the bottle jerk 430-600 m/s³, twice the real figures.
PULL_RAMP_S = 0.1


class Phase(enum.Enum):
    APPROACH = "approach"
    WAIT_TO_CLOSE = "wait_to_close"
    PULL = "pull"
    WALK_ON = "walk_on"
    GAVE_UP = "gave_up"


@dataclass(frozen=True)
class Person:
    """One person's way of taking the bottle (drawn per seed by :func:`sample_person`)."""

    speed_m_per_s: float
    dynamic: bool
    start_distance_m: float
    heading_rad: float
    height_offset_m: float
    reach_distance_m: float
    reach_speed_m_per_s: float
    reaction_delay_s: float
    keep_speed_fraction: float
    aim_miss_m: float
    grip_strength_n: float
    grip_close_s: float
    pull_start_n: float
    pull_rate_n_per_s: float
    pull_max_n: float
    pull_speed_m_per_s: float
    give_up_after_s: float


def sample_person(speed_m_per_s: float, rng: np.random.Generator) -> Person:
    """Draw a person for the context speed s (m/s) from the ranges in the module docstring.

    The aim miss is the latency rule: a hand still moving at v = keep_speed_fraction · s when
    it closes lands (τ − τ̄) · v to the side of where it aimed, τ the person's reaction delay
    and τ̄ the middle of its range (a person times the closing for the latency they expect;
    the rest of it is the miss); a static taker's hand has stopped (v = 0) and closes where
    it aimed.
    """
    if not (
        math.isfinite(speed_m_per_s) and CONTEXT_MIN_M_PER_S <= speed_m_per_s <= CONTEXT_MAX_M_PER_S
    ):
        raise ValueError(
            f"context speed {speed_m_per_s} m/s is outside "
            f"[{CONTEXT_MIN_M_PER_S}, {CONTEXT_MAX_M_PER_S}] m/s"
        )
    dynamic = speed_m_per_s >= DYNAMIC_SPEED_M_PER_S
    u = rng.uniform
    if dynamic:
        heading = math.radians(u(15.0, 35.0)) * (1.0 if u() < 0.5 else -1.0)
    else:
        heading = math.radians(u(-20.0, 20.0))
    delay_range = DYNAMIC_REACTION_S if dynamic else STATIC_REACTION_S
    start_distance, height = u(1.6, 2.0), u(-0.03, 0.03)
    reach_distance = u(0.30, 0.40)
    reach_speed = max(speed_m_per_s, u(0.6, 0.9)) if not dynamic else speed_m_per_s
    delay = u(*delay_range)
    grip_strength, grip_close = u(70.0, 120.0), u(0.15, 0.30)
    pull_start = u(25.0, 40.0)
    pull_rate = u(60.0, 120.0) if dynamic else u(60.0, 100.0)
    pull_max = u(70.0, 100.0) if dynamic else u(60.0, 90.0)
    pull_speed = speed_m_per_s if dynamic else u(0.45, 0.70)
    give_up = u(0.8, 1.4) if dynamic else u(1.5, 2.5)
    keep = u(0.60, 0.90) if dynamic else 0.0  # drawn last: the draws above are unchanged
    return Person(
        speed_m_per_s=speed_m_per_s,
        dynamic=dynamic,
        start_distance_m=start_distance,
        heading_rad=heading,
        height_offset_m=height,
        reach_distance_m=reach_distance,
        reach_speed_m_per_s=reach_speed,
        reaction_delay_s=delay,
        keep_speed_fraction=keep,
        aim_miss_m=(delay - 0.5 * sum(delay_range)) * keep * speed_m_per_s,
        grip_strength_n=grip_strength,
        grip_close_s=grip_close,
        pull_start_n=pull_start,
        pull_rate_n_per_s=pull_rate,
        pull_max_n=pull_max,
        pull_speed_m_per_s=pull_speed,
        give_up_after_s=give_up,
    )


def smooth_step(x: float) -> float:
    """Minimum-jerk step 10x³ − 15x⁴ + 6x⁵ on [0, 1] (0 below, 1 above)."""
    x = min(1.0, max(0.0, x))
    return x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)


def _unit(v: Vec) -> Vec:
    n = math.hypot(*v)
    return v / n if n > 1e-12 else np.zeros_like(v)


class Taker:
    """Drives the person's hand body through one handover. Call :meth:`step` every tick."""

    def __init__(
        self,
        client: BulletClient,
        hand_body: int,
        bottle_body: int,
        person: Person,
        grip_point_world: Vec,
    ) -> None:
        self.client = client
        self.hand = hand_body
        self.bottle = bottle_body
        self.person = person
        # Unit vector from the person's side towards the bottle along the approach.
        self.approach_dir = -np.array(
            [math.cos(person.heading_rad), math.sin(person.heading_rad), 0.0]
        )
        # Horizontal, at right angles to the approach, towards the side the person leaves
        # by (so a late closing lands further along the way, for either heading's sign).
        self.side_dir = math.copysign(1.0, person.heading_rad) * np.array(
            [-self.approach_dir[1], self.approach_dir[0], 0.0]
        )
        start = (
            grip_point_world
            - self.approach_dir * person.start_distance_m
            + np.array([0.0, 0.0, person.height_offset_m])
        )
        self.hand_orn = client.getQuaternionFromEuler([0.0, 0.0, person.heading_rad])
        client.resetBasePositionAndOrientation(hand_body, start.tolist(), self.hand_orn)
        client.resetBaseVelocity(hand_body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        self.target = start.copy()
        self.drive = client.createConstraint(
            hand_body,
            -1,
            -1,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            start.tolist(),
            childFrameOrientation=self.hand_orn,
        )
        client.changeConstraint(
            self.drive, start.tolist(), self.hand_orn, maxForce=APPROACH_FORCE_N
        )
        self.phase = Phase.APPROACH
        self.phase_time_s = 0.0
        self.grip: int | None = None
        self.grip_rel_pos: tuple[float, float, float] | None = None
        self.grasp_time_s: float | None = None
        self.arrival_time_s: float | None = None  # when the hand reached the bottle
        self.grasp_offset_m: float | None = None  # hand to the bottle's axis, as it closed
        self.grip_capacity = 1.0  # of the grip strength, set by the grasp offset
        self.max_slip_m = 0.0  # the farthest the bottle slid in the person's grip
        self.regrip_at_s: float | None = None  # grip time at which a felt slip is answered
        self.slid_before_m = 0.0  # the slide before the grip was re-seated
        self.walk_dir = self.approach_dir.copy()

    # -- what the world knows about the hand -------------------------------------------
    def hand_pos(self) -> Vec:
        return np.array(self.client.getBasePositionAndOrientation(self.hand)[0])

    # -- behaviour ----------------------------------------------------------------------
    def step(
        self, t_s: float, dt_s: float, grip_point_world: Vec, robot_released: bool, hand: Vec
    ) -> None:
        """Advance the person's intent by dt_s and move the drive target.

        `grip_point_world` is the point on the bottle's axis where the person means to hold
        it; the hand aims at the bottle's surface facing them, HAND_STANDOFF_M from the axis.
        `hand` is the hand's position now (world, m).
        """
        p = self.person
        grip_point_world = (
            grip_point_world - self.approach_dir * HAND_STANDOFF_M + self.side_dir * p.aim_miss_m
        )
        self.phase_time_s += dt_s
        max_force = APPROACH_FORCE_N
        if self.phase is Phase.APPROACH:
            to_grip = grip_point_world - hand
            dist = math.hypot(*to_grip)
            if p.dynamic:
                speed = p.speed_m_per_s
                if dist > 0.15:
                    self.walk_dir = _unit(to_grip)
            elif dist > p.reach_distance_m:
                speed = p.speed_m_per_s
                self.walk_dir = _unit(to_grip)
            else:
                # The reach: a smooth stop on the grip point (speed ∝ distance near the end).
                speed = min(p.reach_speed_m_per_s, 8.0 * dist)
                self.walk_dir = _unit(to_grip)
            self.target = self._advance(hand, self.walk_dir * speed, dt_s)
            if dist < GRASP_RADIUS_M:
                self.arrival_time_s = t_s
                self._set_phase(Phase.WAIT_TO_CLOSE)
        elif self.phase is Phase.WAIT_TO_CLOSE:
            if not p.dynamic:
                self.target = grip_point_world.copy()
            else:  # walking on and turning away: it closes one reaction delay later
                speed = p.keep_speed_fraction * p.speed_m_per_s
                self.walk_dir = self._turned(smooth_step(self._since_arrival(t_s) / TURN_S))
                self.target = self._advance(hand, self.walk_dir * speed, dt_s)
                max_force = p.pull_start_n
            if self.phase_time_s >= p.reaction_delay_s:
                self._close(
                    t_s, float(np.dot(hand - grip_point_world, self.side_dir)) + p.aim_miss_m
                )
                self._set_phase(Phase.PULL)
                if not p.dynamic:
                    back = -self.approach_dir
                    self.walk_dir = _unit(back + np.array([0.0, 0.0, 0.35]))
        elif self.phase is Phase.PULL:
            held = t_s - (self.grasp_time_s or t_s)
            closed = self._tighten(held)
            max_force = min(p.pull_max_n, p.pull_start_n + p.pull_rate_n_per_s * held)
            speed = p.pull_speed_m_per_s
            if p.dynamic:  # the hand slows a little to grasp, then walks on at full speed,
                # turning from the approach to the leaving direction at that speed
                speed *= p.keep_speed_fraction + (1.0 - p.keep_speed_fraction) * closed
                self.walk_dir = self._turned(smooth_step(self._since_arrival(t_s) / TURN_S))
            else:  # the pull back starts smoothly (a minimum-jerk velocity profile)
                speed *= smooth_step(held / PULL_RAMP_S)
            self.target = self._advance(hand, self.walk_dir * speed, dt_s)
            if self.grip is None:  # the bottle slipped out of the person's hand
                self.walk_dir = _unit(-self.approach_dir) if not p.dynamic else self.walk_dir
                self._set_phase(Phase.GAVE_UP)
            elif robot_released:
                self._set_phase(Phase.WALK_ON)
            elif held >= p.give_up_after_s:
                self._open()
                self.walk_dir = _unit(-self.approach_dir) if not p.dynamic else self.walk_dir
                self._set_phase(Phase.GAVE_UP)
        else:  # WALK_ON or GAVE_UP: carry on, with or without the bottle
            max_force = CARRY_FORCE_N
            if self.grasp_time_s is not None:
                self._tighten(t_s - self.grasp_time_s)
            if p.dynamic and self.arrival_time_s is not None and self.phase is Phase.WALK_ON:
                self.walk_dir = self._turned(smooth_step(self._since_arrival(t_s) / TURN_S))
            self.target = self._advance(hand, self.walk_dir * p.pull_speed_m_per_s, dt_s)
        self.client.changeConstraint(
            self.drive, self.target.tolist(), self.hand_orn, maxForce=max_force
        )

    def _since_arrival(self, t_s: float) -> float:
        return t_s - (self.arrival_time_s if self.arrival_time_s is not None else t_s)

    def _turned(self, fraction: float) -> Vec:
        """The walking direction `fraction` (0 .. 1) of the way through the turn from the
        approach direction to the leaving one (cos θ, −sin θ, 0), by the shorter way round."""
        start = math.atan2(self.approach_dir[1], self.approach_dir[0])
        turn = (-self.person.heading_rad - start + math.pi) % (2.0 * math.pi) - math.pi
        angle = start + fraction * turn
        return np.array([math.cos(angle), math.sin(angle), 0.0])

    def _advance(self, hand: Vec, vel: Vec, dt_s: float) -> Vec:
        """Move the target by vel·dt, but never more than MAX_TARGET_LEAD_M ahead of the hand."""
        target = self.target + vel * dt_s
        lead = target - hand
        n = math.hypot(*lead)
        if n > MAX_TARGET_LEAD_M:
            target = hand + lead * (MAX_TARGET_LEAD_M / n)
        return np.asarray(target, dtype=np.float64)

    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self.phase_time_s = 0.0

    def _close(self, t_s: float, miss_m: float) -> None:
        """Close the grip where the hand is; `miss_m` is how far to the side of the bottle's
        axis the hand is (the grasp offset, signed), which sets how much the grip holds."""
        self.grasp_offset_m = abs(miss_m)
        self.grip_capacity = 1.0 - (1.0 - PINCH_FRACTION) * min(
            1.0, self.grasp_offset_m / HALF_HAND_BREADTH_M
        )
        # From now on the grip holds the bottle; their contact would fight the constraint.
        self.client.setCollisionFilterPair(self.hand, self.bottle, -1, -1, enableCollision=0)
        self._seat_grip(self.grip_capacity * GRIP_TOUCH_FRACTION * self.person.grip_strength_n)
        self.grasp_time_s = t_s

    def _seat_grip(self, max_force_n: float) -> None:
        """(Re)make the grip constraint where the bottle now sits in the hand."""
        c = self.client
        self._open()
        hand_pos, hand_orn = c.getBasePositionAndOrientation(self.hand)
        bottle_pos, bottle_orn = c.getBasePositionAndOrientation(self.bottle)
        inv_pos, inv_orn = c.invertTransform(hand_pos, hand_orn)
        rel_pos, rel_orn = c.multiplyTransforms(inv_pos, inv_orn, bottle_pos, bottle_orn)
        self.grip = c.createConstraint(
            self.hand,
            -1,
            self.bottle,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            rel_pos,
            [0, 0, 0],
            parentFrameOrientation=rel_orn,
        )
        c.changeConstraint(self.grip, maxForce=max_force_n)
        self.grip_rel_pos = rel_pos

    def _tighten(self, held_s: float) -> float:
        """Close the grip over grip_close_s; return how closed it is (0 .. 1).

        The grip's force cap rises from GRIP_TOUCH_FRACTION of the grip strength at first
        touch to all of it. A bottle dragged more than GRIP_SLIP_OFF_M out of the grip's pose
        has slipped out of the person's hand: the grip opens. A slip of SLIP_FELT_M is
        answered SLIP_REFLEX_S later: the whole hand takes the bottle where it then sits
        (the grip is re-seated there, so nothing pulls it back; the slide so far is kept).
        """
        closed = min(1.0, held_s / self.person.grip_close_s)
        if self.grip is None:
            return closed
        slip = self.grip_offset_m()
        self.max_slip_m = max(self.max_slip_m, self.slid_before_m + slip)
        if slip > GRIP_SLIP_OFF_M:
            self._open()
            return closed
        if slip > SLIP_FELT_M and self.regrip_at_s is None:
            self.regrip_at_s = held_s + SLIP_REFLEX_S
        if self.regrip_at_s is not None and held_s >= self.regrip_at_s and self.grip_capacity < 1.0:
            self.grip_capacity = 1.0  # the slip made the person take it in the whole hand
            self.slid_before_m += slip
            self._seat_grip(0.0)
        cap = (
            self.grip_capacity
            * self.person.grip_strength_n
            * (GRIP_TOUCH_FRACTION + (1.0 - GRIP_TOUCH_FRACTION) * closed)
        )
        self.client.changeConstraint(self.grip, maxForce=cap)
        return closed

    def grip_offset_m(self) -> float:
        """How far the bottle has moved from where the person's grip closed on it (m)."""
        if self.grip is None or self.grip_rel_pos is None:
            return 0.0
        c = self.client
        hand_pos, hand_orn = c.getBasePositionAndOrientation(self.hand)
        bottle_pos = c.getBasePositionAndOrientation(self.bottle)[0]
        expected, _ = c.multiplyTransforms(hand_pos, hand_orn, self.grip_rel_pos, [0, 0, 0, 1])
        return float(np.linalg.norm(np.array(bottle_pos) - np.array(expected)))

    def _open(self) -> None:
        if self.grip is not None:
            self.client.removeConstraint(self.grip)
            self.grip = None
