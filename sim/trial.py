"""run_trial(context, params, seed) -> TrialResult: one handover in a fresh world.

Deterministic: the same (context, params, seed, config) give byte-identical trajectories
and metrics, in any process, because each trial builds its own world and draws every random
number from generators seeded by `seed` alone.

The robot acts on the context it ESTIMATES: `params` may be a fixed ω or a policy, a
callable from the estimated approach speed (m/s) to ω, called once when the tracked hand
first comes within 1 m of the bottle (the estimate uses the tracker's samples from beyond
1 m, or all it delivered if fewer than 3 came from there). Until then the arm holds still
and the fingers hold with the initial policy's slope.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np
import numpy.typing as npt
import pybullet

from sim import assets, control, taker, world
from sim import metrics as outcome
from sim.params import PARAM_NAMES, ControllerParams, validate
from sim.trajectory import Trajectory

Vec = npt.NDArray[np.float64]
Policy = Callable[[float], "ControllerParams | Sequence[float] | npt.NDArray[np.float64]"]
ParamsOrPolicy = ControllerParams | Sequence[float] | npt.NDArray[np.float64] | Policy

SIM_VERSION = "1"
RECORD_FPS = 30
# Calibrated by sim.calibration.calibrate_p_min (a test keeps the two in agreement).
P_MIN_COUNTS = 92.0
G_BOTTLE_N = assets.BOTTLE.mass_kg * world.GRAVITY_M_PER_S2
FORCE_FILTER_TIME_CONSTANT_S = 0.015
RELEASE_CLEAR_S = 0.05
COLLISION_FORCE_N = 10.0
DROP_HEIGHT_M = 0.6
HAND_WEIGHT_WORLD_N = np.array([0.0, 0.0, assets.HAND_MASS_KG * world.GRAVITY_M_PER_S2])
# The control law runs every physics step; its model terms (J, M, Λ, D, null space) are
# refreshed every MODEL_EVERY_STEPS steps (30 Hz), as robot controllers update their
# dynamics model slower than the servo loop. Errors and velocities are always current.
MODEL_EVERY_STEPS = 8
PAYLOAD_FADE_S = 0.1


@dataclass(frozen=True)
class TrialConfig:
    """Everything about a trial that is not the context, the parameters or the seed."""

    # Time after the person's approach would reach the bottle before the trial is cut off.
    max_after_arrival_s: float = 5.0
    settle_s: float = 0.1  # from world.FINGER_GRASP_Q_RAD the grasp settles within 0.1 s
    after_release_s: float = 0.6
    after_failure_s: float = 0.4
    tracker: taker.TrackerConfig = field(default_factory=taker.TrackerConfig)
    p_min_counts: float = P_MIN_COUNTS
    # Holding command before ω is known (the initial policy's slope).
    pre_context_slope_counts_per_n: float = 2.75
    # Fingers a pull cannot push open, so the finger law alone decides the release
    # (sim/control.py FingerDrive; off by default until the rest of that world is in,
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


def _resolve(params: ParamsOrPolicy, estimated: float) -> ControllerParams:
    if isinstance(params, ControllerParams):
        return params
    if callable(params):
        chosen = params(estimated)
        if isinstance(chosen, ControllerParams):
            return chosen
        try:
            return validate(chosen)
        except ValueError as exc:
            raise ValueError(
                f"the policy returned an invalid ω for the estimated context "
                f"{estimated:.3f} m/s: {exc}"
            ) from exc
    return validate(params)


@functools.cache
def _versions() -> dict[str, str]:
    out = {"sim": SIM_VERSION, "numpy": np.__version__}
    for pkg in ("pybullet", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:  # pragma: no cover - installed with the project
            out[pkg] = "unknown"
    return out


class _Recorder:
    """Collects the arrays of sim/trajectory.py while the trial runs."""

    def __init__(self, body_count: int) -> None:
        self.steps: dict[str, list[Any]] = {
            k: []
            for k in (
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
        }
        self.frame_time: list[float] = []
        self.frame_pos: list[Vec] = []
        self.frame_quat: list[Vec] = []
        self.body_count = body_count

    def arrays(self, tracked: list[tuple[float, Vec]]) -> dict[str, npt.NDArray[Any]]:
        out: dict[str, npt.NDArray[Any]] = {
            k: np.asarray(v, dtype=np.float64) for k, v in self.steps.items()
        }
        n = self.body_count
        out["frame_time_s"] = np.asarray(self.frame_time, dtype=np.float64)
        out["body_pos_world"] = np.asarray(self.frame_pos, dtype=np.float64).reshape(-1, n, 3)
        out["body_quat_xyzw"] = np.asarray(self.frame_quat, dtype=np.float64).reshape(-1, n, 4)
        out["tracked_time_s"] = np.array([s[0] for s in tracked], dtype=np.float64)
        out["tracked_hand_world"] = np.array([s[1] for s in tracked], dtype=np.float64).reshape(
            -1, 3
        )
        return out


def run_trial(
    context: float, params: ParamsOrPolicy, seed: int, *, config: TrialConfig | None = None
) -> TrialResult:
    """Simulate one handover at true approach speed `context` (m/s).

    Raises ValueError for a context outside [0.1, 1.6] m/s, a negative or non-integer seed,
    or parameters out of their box (naming the parameter and its bounds).
    """
    cfg = config or TrialConfig()
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    fixed: ControllerParams | None = None
    if not callable(params) or isinstance(params, ControllerParams):
        fixed = _resolve(params, math.nan)
    person_seq, tracker_seq = np.random.SeedSequence(seed).spawn(2)
    person = taker.sample_person(float(context), np.random.default_rng(person_seq))
    tracker = taker.Tracker(cfg.tracker, np.random.default_rng(tracker_seq))

    with world.fresh_world() as w:
        return _simulate(w, cfg, float(context), params, fixed, seed, person, tracker)


def _simulate(
    w: world.World,
    cfg: TrialConfig,
    context: float,
    params: ParamsOrPolicy,
    fixed: ControllerParams | None,
    seed: int,
    person: taker.Person,
    tracker: taker.Tracker,
) -> TrialResult:
    client = w.client
    for j, q_rad in zip(w.finger_joints, world.FINGER_GRASP_Q_RAD, strict=True):
        client.resetJointState(w.robot, j, float(q_rad))
    dt = world.TIME_STEP_S
    n_mov = w.n_movable
    zeros = [0.0] * n_mov
    arm_cols = list(range(len(w.arm_joints)))
    finger_cols = [w.movable_joints.index(j) for j in w.finger_joints]
    robot_links = list(range(client.getNumJoints(w.robot)))
    q_ref = np.array(world.quat_xyzw_from_matrix(world.R_WORLD_HAND))
    # The controlled point: the bottle's centre in the hand frame. Nominal until the grasp
    # has settled, then identified once from where the bottle actually sits (as a robot
    # identifies its load), so the payload's weight makes no torque the wrist must resist.
    # (calculateJacobian's local position is measured here to be in the URDF link frame:
    # a test checks the Jacobian against finite differences.)
    bottle_in_hand = world.BOTTLE_POS_HAND.copy()
    grip_offset_bottle = np.array([0.0, 0.0, assets.BOTTLE.taker_grip_above_centre_m])

    bottle_home = np.array(client.getBasePositionAndOrientation(w.bottle)[0])
    grip_home = bottle_home + grip_offset_bottle
    far_samples: list[tuple[float, Vec]] = []  # tracker samples > 1 m away, for the context
    active: ControllerParams = fixed or ControllerParams.initial_mean()
    stiffness = control.stiffness_matrix(active)
    generator = control.TrajectoryGenerator(
        home_world=bottle_home.copy(),
        grip_offset_world=grip_offset_bottle,
        d_min_m=math.inf,
        d_max_m=-math.inf,
    )  # inactive until ω is known
    slope = cfg.pre_context_slope_counts_per_n
    estimated: float | None = None
    chosen: ControllerParams | None = fixed

    the_taker: taker.Taker | None = None
    recorder = _Recorder(2 + len(robot_links))
    payload_up_n = G_BOTTLE_N
    f_human = 0.0
    alpha = dt / (FORCE_FILTER_TIME_CONSTANT_S + dt)
    ev: dict[str, float | None] = {k: None for k in outcome.Events.__dataclass_fields__}
    no_contact_since: float | None = None
    p_cmd = control.finger_command_counts(0.0, slope, cfg.p_min_counts, G_BOTTLE_N)
    settle_steps = round(cfg.settle_s / dt)
    frame_every = world.PHYSICS_HZ // RECORD_FPS
    max_duration_s = person.start_distance_m / context + cfg.max_after_arrival_s
    max_steps = settle_steps + round(max_duration_s / dt)
    end_step = max_steps

    model: control.TaskModel | None = None
    model_stiffness = stiffness
    fingers = control.FingerDrive()
    for k in range(max_steps):
        if k >= end_step:
            break
        settled = k >= settle_steps
        t = (k - settle_steps) * dt  # trial time; negative while the grasp settles
        joint_states = client.getJointStates(w.robot, w.movable_joints)
        q = np.array([s[0] for s in joint_states])
        qd = np.array([s[1] for s in joint_states])
        # computeForwardKinematics: without it PyBullet returns the pose from before the
        # last step.
        palm_state = client.getLinkState(w.robot, w.palm_link, computeForwardKinematics=1)
        pos_palm = np.array(palm_state[4])
        r_palm = np.array(client.getMatrixFromQuaternion(palm_state[5])).reshape(3, 3)
        bottle_pos = np.array(client.getBasePositionAndOrientation(w.bottle)[0])
        if k == settle_steps:
            bottle_in_hand = r_palm.T @ (bottle_pos - pos_palm)
            model = None
        tool = pos_palm + r_palm @ bottle_in_hand
        if k == settle_steps:
            generator.home_world = tool.copy()
            generator.ref_world = tool.copy()

        # Wrist F/T: reaction on the hand, sensor frame -> world, tared for the hand's weight.
        ft = client.getJointState(w.robot, w.ft_joint)[2]
        f_load = r_palm @ np.array(ft[:3]) - HAND_WEIGHT_WORLD_N
        if k > 0:
            fx, fy, fz = f_load
            f_human_raw = math.sqrt(fx * fx + fy * fy + (fz - G_BOTTLE_N) ** 2)
            f_human += alpha * (f_human_raw - f_human)
            # The configured payload: the bottle's weight while the fingers hold it, fading
            # out once the finger law opens below p_min (the robot knows it let go).
            holding = p_cmd >= cfg.p_min_counts
            payload_up_n += (dt / PAYLOAD_FADE_S) * (
                (G_BOTTLE_N if holding else 0.0) - payload_up_n
            )

        if settled and the_taker is None:
            the_taker = taker.Taker(
                client, w.taker_hand, w.bottle, person, bottle_pos + grip_offset_bottle
            )
        hand_true = the_taker.hand_pos() if the_taker else None
        tracked = None
        if the_taker is not None and hand_true is not None:
            tracker.observe(t, hand_true)
            tracked = tracker.hand(t)
            if (
                tracker.lost_at_s is not None
                and ev["track_lost_s"] is None
                and ev["release_s"] is None
            ):  # a loss after the handover harms nothing
                ev["track_lost_s"] = tracker.lost_at_s
            if (
                estimated is None
                and tracker.samples
                and (len(far_samples) == 0 or tracker.samples[-1] is not far_samples[-1])
            ):
                latest = tracker.samples[-1]
                if math.hypot(*(latest[1] - grip_home)) > taker.CONTEXT_WINDOW_M:
                    far_samples.append(latest)
                elif len(far_samples) >= 3 or len(tracker.samples) >= 3:
                    # Normally from the samples beyond 1 m; if the tracker delivered too
                    # few of those, from everything it delivered so far.
                    estimated = taker.estimate_speed(
                        far_samples if len(far_samples) >= 3 else tracker.samples
                    )
                    ev["context_time_s"] = t
                    tracker.context_time_s = t
                    chosen = _resolve(params, estimated)
                    active = chosen
                    stiffness = control.stiffness_matrix(active)
                    slope = active.finger_slope_counts_per_n
                    generator.d_min_m = active.track_min_distance_m
                    generator.d_max_m = active.track_max_distance_m

        # Finger law; once the hand is lost, the safe hold: the grip of an untouched bottle.
        f_for_fingers = f_human if ev["track_lost_s"] is None else 0.0
        p_cmd = control.finger_command_counts(f_for_fingers, slope, cfg.p_min_counts, G_BOTTLE_N)
        q_fingers = q[finger_cols]
        q_target, caps = fingers.command(
            p_cmd, q_fingers, qd[finger_cols] if cfg.finger_gear else None
        )
        client.setJointMotorControlArray(
            w.robot,
            w.finger_joints,
            pybullet.POSITION_CONTROL,
            targetPositions=q_target.tolist(),
            forces=caps.tolist(),
            positionGains=fingers.position_gains(),
        )

        # Arm: trajectory generator + operational-space impedance + gravity + payload.
        released = ev["release_s"] is not None
        x_ref = generator.update(
            tracked if ev["track_lost_s"] is None else None, tool, returning=released, dt_s=dt
        )
        q_list = q.tolist()
        if model is None or k % MODEL_EVERY_STEPS == 0 or stiffness is not model_stiffness:
            jac_t, jac_r = client.calculateJacobian(
                w.robot, w.palm_link, bottle_in_hand.tolist(), q_list, zeros, zeros
            )
            jac = np.vstack([np.array(jac_t)[:, arm_cols], np.array(jac_r)[:, arm_cols]])
            mass = np.array(client.calculateMassMatrix(w.robot, q_list))[np.ix_(arm_cols, arm_cols)]
            model = control.task_model(jac, mass, stiffness)
            model_stiffness = stiffness
        jac = model.jacobian
        bias = np.array(client.calculateInverseDynamics(w.robot, q_list, qd.tolist(), zeros))
        tau, _ = control.impedance_torques(
            model,
            qd_rad_per_s=qd[arm_cols],
            q_rad=q[arm_cols],
            q_home_rad=w.home_q_rad,
            pos_error_m=x_ref - tool,
            rot_error_rad=control.orientation_error(q_ref, palm_state[5]),
            vel_ref_m_per_s=generator.vel_world,
            stiffness=stiffness,
        )
        tau += bias[arm_cols] + jac[2] * payload_up_n  # Jᵀ (0, 0, payload): the z row
        client.setJointMotorControlArray(
            w.robot, w.arm_joints, pybullet.TORQUE_CONTROL, forces=tau.tolist()
        )

        # The person.
        if the_taker is not None and hand_true is not None:
            grip_point = bottle_pos + grip_offset_bottle
            if (
                ev["reach_start_s"] is None
                and math.hypot(*(hand_true - grip_point)) < outcome.REACH_ZONE_M
            ):
                ev["reach_start_s"] = t
            the_taker.step(t, dt, grip_point, robot_released=released, hand=hand_true)
            if the_taker.grasp_time_s is not None and ev["first_contact_s"] is None:
                ev["first_contact_s"] = the_taker.grasp_time_s
            if the_taker.phase is taker.Phase.GAVE_UP and ev["gave_up_s"] is None:
                ev["gave_up_s"] = t
                end_step = min(end_step, k + int(cfg.after_failure_s / dt))

        # Record the state at time t, before the step moves it on.
        if settled:
            rec = recorder.steps
            rec["step_time_s"].append(t)
            rec["ft_force_world_n"].append(f_load)
            rec["ft_torque_sensor_nm"].append(ft[3:])
            rec["human_force_n"].append(f_human)
            pull = np.zeros(3)
            if the_taker is not None:
                pull = np.array(client.getConstraintState(the_taker.drive)[:3])
            rec["pull_force_world_n"].append(pull)
            rec["finger_command_counts"].append(p_cmd)
            rec["finger_q_rad"].append(q_fingers)
            rec["reference_pos_world"].append(x_ref.copy())
            rec["bottle_pos_world"].append(bottle_pos)
            rec["palm_pos_world"].append(pos_palm)
            rec["taker_hand_pos_world"].append(hand_true if hand_true is not None else np.zeros(3))
            if (k - settle_steps) % frame_every == 0:
                _record_frame(client, w, robot_links, recorder, t)

        client.stepSimulation()
        t_after = t + dt

        # Events that follow from contacts and positions after the step.
        if settled and the_taker is not None:
            if ev["first_contact_s"] is not None and ev["release_s"] is None:
                touching = len(client.getContactPoints(w.robot, w.bottle)) > 0
                if touching:
                    no_contact_since = None
                elif no_contact_since is None:
                    no_contact_since = t_after
                elif t_after - no_contact_since >= RELEASE_CLEAR_S:
                    ev["release_s"] = no_contact_since
                    end_step = min(end_step, k + int(cfg.after_release_s / dt))
            if ev["drop_s"] is None and bottle_pos[2] < DROP_HEIGHT_M:
                ev["drop_s"] = t
                end_step = min(end_step, k + int(cfg.after_failure_s / dt))
            if ev["collision_s"] is None:
                hits = client.getContactPoints(w.taker_hand, w.robot)
                if sum(c[9] for c in hits) > COLLISION_FORCE_N:
                    ev["collision_s"] = t_after

    events = outcome.Events(**ev)
    arrays = recorder.arrays(tracker.samples)
    result_metrics = outcome.compute_metrics(
        arrays,
        events,
        context_true=context,
        context_estimated=estimated,
        dynamic=person.dynamic,
        grasp_offset_m=the_taker.grasp_offset_m if the_taker else None,
        bottle_slip_in_grip_m=the_taker.max_slip_m if the_taker else 0.0,
    )
    body_names = ["bottle", "taker_hand"] + [
        client.getJointInfo(w.robot, j)[12].decode() for j in robot_links
    ]
    meta = {
        "context_m_per_s": context,
        "context_estimated_m_per_s": estimated,
        "params": chosen.as_dict() if chosen else None,
        "param_names": list(PARAM_NAMES),
        "seed": seed,
        "versions": dict(_versions()),
        "physics_hz": world.PHYSICS_HZ,
        "record_fps": RECORD_FPS,
        "body_names": body_names,
        "robot_base_pos_world": list(world.ROBOT_BASE_POS_WORLD),
        "person": person.__dict__,
        "events": events.__dict__,
        "metrics": result_metrics.as_dict(),
        "config": {
            "max_after_arrival_s": cfg.max_after_arrival_s,
            "p_min_counts": cfg.p_min_counts,
            "finger_gear": cfg.finger_gear,
            "tracker": cfg.tracker.__dict__,
        },
    }
    return TrialResult(
        context_m_per_s=context,
        context_estimated_m_per_s=estimated,
        params=chosen,
        seed=seed,
        metrics=result_metrics,
        events=events,
        trajectory=Trajectory(arrays=arrays, meta=meta),
    )


def _record_frame(
    client: Any, w: world.World, robot_links: list[int], recorder: _Recorder, t: float
) -> None:
    bottle = client.getBasePositionAndOrientation(w.bottle)
    hand = client.getBasePositionAndOrientation(w.taker_hand)
    links = client.getLinkStates(w.robot, robot_links, computeForwardKinematics=1)
    recorder.frame_time.append(t)
    recorder.frame_pos.append(np.array([bottle[0], hand[0]] + [s[4] for s in links]))
    recorder.frame_quat.append(np.array([bottle[1], hand[1]] + [s[5] for s in links]))
