"""run_trial(context, params, seed) -> TrialResult: one handover in a fresh world.

Deterministic: the same (context, params, seed, config) give byte-identical trajectories
and metrics, in any process, because each trial builds its own world and draws every random
number from generators seeded by `seed` alone.

The robot acts on the context it ESTIMATES: `params` may be a fixed ω or a policy, a
callable from the estimated approach speed (m/s) to ω, called once when the tracked hand
first comes within 1 m of the bottle (the estimate uses the tracker's samples from beyond
1 m, or all it delivered if fewer than 3 came from there). Until then the arm holds still
and the fingers hold with the initial policy's slope.

This module steps the trial; the jobs of each step live beside it: the robot's sensors
(sim/trial_sensors.py), the context estimate (sim/trial_context.py), the commands
(sim/trial_control.py), the episode's events (sim/trial_events.py) and what is recorded
(sim/trial_recorder.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sim import assets, taker, world
from sim import metrics as outcome
from sim.params import ControllerParams
from sim.step_clock import NO_CLOCK, StepClock
from sim.tracker import Tracker, TrackerConfig
from sim.trajectory import Trajectory
from sim.trial_context import ContextEstimator, ParamsOrPolicy, Policy, Vec
from sim.trial_context import resolve as _resolve
from sim.trial_control import MODEL_EVERY_STEPS, PAYLOAD_FADE_S, Controller
from sim.trial_events import COLLISION_FORCE_N, DROP_HEIGHT_M, RELEASE_CLEAR_S, EpisodeEvents
from sim.trial_recorder import RECORD_FPS, SIM_VERSION, Recorder, trajectory_meta
from sim.trial_recorder import versions as _versions
from sim.trial_sensors import (
    FORCE_FILTER_TIME_CONSTANT_S,
    G_BOTTLE_N,
    HAND_WEIGHT_WORLD_N,
    HumanForceFilter,
    read_robot,
    read_wrist,
)

__all__ = [
    "COLLISION_FORCE_N",
    "DROP_HEIGHT_M",
    "FORCE_FILTER_TIME_CONSTANT_S",
    "G_BOTTLE_N",
    "HAND_WEIGHT_WORLD_N",
    "MODEL_EVERY_STEPS",
    "PAYLOAD_FADE_S",
    "P_MIN_COUNTS",
    "RECORD_FPS",
    "RELEASE_CLEAR_S",
    "SIM_VERSION",
    "ParamsOrPolicy",
    "Policy",
    "TrialConfig",
    "TrialResult",
    "Vec",
    "_resolve",
    "_versions",
    "run_trial",
]

# Calibrated by sim.calibration.calibrate_p_min (a test keeps the two in agreement).
P_MIN_COUNTS = 92.0


@dataclass(frozen=True)
class TrialConfig:
    """Everything about a trial that is not the context, the parameters or the seed."""

    # Time after the person's approach would reach the bottle before the trial is cut off.
    max_after_arrival_s: float = 5.0
    settle_s: float = 0.1  # from world.FINGER_GRASP_Q_RAD the grasp settles within 0.1 s
    after_release_s: float = 0.6
    after_failure_s: float = 0.4
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    p_min_counts: float = P_MIN_COUNTS
    # Holding command before ω is known (the initial policy's slope).
    pre_context_slope_counts_per_n: float = 2.75
    # Fingers a pull cannot push open, so the finger law alone decides the release, with
    # the authors' low-pass of the command (sim/finger_lock.py; off by default,
    # docs/world.md#fingers-a-pull-cannot-open).
    finger_gear: bool = False


@dataclass(frozen=True)
class TrialResult:
    context_m_per_s: float
    context_estimated_m_per_s: float | None
    params: ControllerParams | None
    seed: int
    metrics: outcome.Metrics
    events: outcome.Events
    trajectory: Trajectory


def run_trial(
    context: float,
    params: ParamsOrPolicy,
    seed: int,
    *,
    config: TrialConfig | None = None,
    clock: StepClock | None = None,
) -> TrialResult:
    """Simulate one handover at true approach speed `context` (m/s).

    Raises ValueError for a context outside [0.1, 1.6] m/s, a negative or non-integer seed,
    or parameters out of their box (naming the parameter and its bounds). A `clock`
    (sim/step_clock.py) is charged the wall time of each section of the loop.
    """
    cfg = config or TrialConfig()
    clock = clock or NO_CLOCK
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    fixed: ControllerParams | None = None
    if not callable(params) or isinstance(params, ControllerParams):
        fixed = _resolve(params, math.nan)
    person_seq, tracker_seq = np.random.SeedSequence(seed).spawn(2)
    person = taker.sample_person(float(context), np.random.default_rng(person_seq))
    tracker = Tracker(cfg.tracker, np.random.default_rng(tracker_seq))

    clock.start()
    with world.fresh_world() as w:
        clock.lap("world build")
        result = _simulate(w, cfg, float(context), params, fixed, seed, person, tracker, clock)
    clock.lap("world build")  # the client's disconnect
    return result


def _simulate(
    w: world.World,
    cfg: TrialConfig,
    context: float,
    params: ParamsOrPolicy,
    fixed: ControllerParams | None,
    seed: int,
    person: taker.Person,
    tracker: Tracker,
    clock: StepClock,
) -> TrialResult:
    """Step the world, the person, the tracker and the robot until the episode ends."""
    client = w.client
    for j, q_rad in zip(w.finger_joints, world.FINGER_GRASP_Q_RAD, strict=True):
        client.resetJointState(w.robot, j, float(q_rad))
    dt = world.TIME_STEP_S
    robot_links = list(range(client.getNumJoints(w.robot)))
    grip_offset_bottle = np.array([0.0, 0.0, assets.BOTTLE.taker_grip_above_centre_m])
    bottle_home = np.array(client.getBasePositionAndOrientation(w.bottle)[0])
    context_estimator = ContextEstimator(bottle_home + grip_offset_bottle)
    controller = Controller(
        w,
        initial=fixed or ControllerParams.initial_mean(),
        bottle_home_world=bottle_home,
        grip_offset_world=grip_offset_bottle,
        slope_counts_per_n=cfg.pre_context_slope_counts_per_n,
        p_min_counts=cfg.p_min_counts,
        finger_gear=cfg.finger_gear,
    )
    chosen: ControllerParams | None = fixed
    the_taker: taker.Taker | None = None
    recorder = Recorder(robot_links)
    human_force = HumanForceFilter(dt)
    settle_steps = round(cfg.settle_s / dt)
    max_duration_s = person.start_distance_m / context + cfg.max_after_arrival_s
    max_steps = settle_steps + round(max_duration_s / dt)
    events = EpisodeEvents(
        end_step=max_steps,
        after_release_s=cfg.after_release_s,
        after_failure_s=cfg.after_failure_s,
        dt_s=dt,
    )

    clock.lap("world build")
    for k in range(max_steps):
        if k >= events.end_step:
            break
        settled = k >= settle_steps
        t = (k - settle_steps) * dt  # trial time; negative while the grasp settles
        reading = read_robot(client, w)
        bottle_pos = reading.bottle_pos_world
        tool = controller.controlled_point(reading, identify=k == settle_steps)
        f_load, ft = read_wrist(client, w, reading.r_world_palm)
        if k > 0:
            human_force.update(f_load)
            controller.fade_payload(dt)
        clock.lap("state and sensor reads")

        if settled and the_taker is None:
            the_taker = taker.Taker(
                client, w.taker_hand, w.bottle, person, bottle_pos + grip_offset_bottle
            )
        hand_true = the_taker.hand_pos() if the_taker else None
        tracked = None
        if the_taker is not None and hand_true is not None:
            tracker.observe(t, hand_true)
            tracked = tracker.hand(t)
            events.note_tracking(tracker.lost_at_s)
            estimated = context_estimator.update(tracker.samples)
            if estimated is not None:
                events.note_context(t)
                tracker.context_time_s = t
                chosen = _resolve(params, estimated)
                controller.adopt(chosen)
        clock.lap("the taker")

        # Finger law; once the hand is lost, the safe hold: the grip of an untouched bottle.
        f_for_fingers = human_force.force_n if not events.track_lost else 0.0
        p_cmd, q_fingers = controller.command_fingers(client, w, f_for_fingers, reading)
        # Arm: trajectory generator + operational-space impedance + gravity + payload.
        released = events.released
        x_ref = controller.command_arm(
            client,
            w,
            step=k,
            reading=reading,
            tool_world=tool,
            tracked_world=tracked if not events.track_lost else None,
            returning=released,
            dt_s=dt,
        )
        clock.lap("control law")

        # The person.
        if the_taker is not None and hand_true is not None:
            grip_point = bottle_pos + grip_offset_bottle
            events.note_reach(t, hand_true, grip_point)
            the_taker.step(t, dt, grip_point, robot_released=released, hand=hand_true)
            events.note_taker(t, k, the_taker)
        clock.lap("the taker")

        if settled:
            recorder.record_step(
                client,
                w,
                step=k - settle_steps,
                t_s=t,
                f_load_world_n=f_load,
                ft=ft,
                f_human_n=human_force.force_n,
                the_taker=the_taker,
                p_cmd_counts=p_cmd,
                q_fingers_rad=q_fingers,
                x_ref_world=x_ref,
                bottle_pos_world=bottle_pos,
                palm_pos_world=reading.palm_pos_world,
                hand_true_world=hand_true,
            )
        clock.lap("recording")

        client.stepSimulation()
        clock.lap("physics stepping")

        if settled and the_taker is not None:
            events.note_after_step(
                client, w, step=k, t_s=t, t_after_s=t + dt, bottle_pos_world=bottle_pos
            )
        clock.lap("contact queries and events")

    arrays = recorder.arrays(tracker.samples)
    clock.lap("recording")

    return _result(
        w,
        cfg,
        robot_links,
        context=context,
        estimated=context_estimator.estimated_m_per_s,
        chosen=chosen,
        seed=seed,
        person=person,
        the_taker=the_taker,
        events=events.events(),
        arrays=arrays,
        clock=clock,
    )


def _result(
    w: world.World,
    cfg: TrialConfig,
    robot_links: list[int],
    *,
    context: float,
    estimated: float | None,
    chosen: ControllerParams | None,
    seed: int,
    person: taker.Person,
    the_taker: taker.Taker | None,
    events: outcome.Events,
    arrays: dict[str, npt.NDArray[Any]],
    clock: StepClock,
) -> TrialResult:
    """The finished episode's metrics and trajectory."""
    result_metrics = outcome.compute_metrics(
        arrays,
        events,
        context_true=context,
        context_estimated=estimated,
        dynamic=person.dynamic,
        grasp_offset_m=the_taker.grasp_offset_m if the_taker else None,
        bottle_slip_in_grip_m=the_taker.max_slip_m if the_taker else 0.0,
    )
    clock.lap("metrics")
    meta = trajectory_meta(
        w.client,
        w,
        robot_links,
        context_m_per_s=context,
        estimated_m_per_s=estimated,
        chosen=chosen,
        seed=seed,
        person=person,
        events=events.__dict__,
        metrics=result_metrics.as_dict(),
        config={
            "max_after_arrival_s": cfg.max_after_arrival_s,
            "p_min_counts": cfg.p_min_counts,
            "finger_gear": cfg.finger_gear,
            "tracker": cfg.tracker.__dict__,
        },
    )
    clock.lap("recording")
    return TrialResult(
        context_m_per_s=context,
        context_estimated_m_per_s=estimated,
        params=chosen,
        seed=seed,
        metrics=result_metrics,
        events=events,
        trajectory=Trajectory(arrays=arrays, meta=meta),
    )
