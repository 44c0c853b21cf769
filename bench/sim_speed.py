"""Simulator speed: real-time factor on one core and throughput with 1 and 2 processes;
with `--profile`, where a trial's time goes beside the physics-only floor.

The batch is the initial policy's mean at contexts spread over the paper's range (static and
dynamic), one seed each. Figures are medians over the batch; the process-pool figures time
the whole batch, so their ratio is the parallel speed-up measured in the same run.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import pybullet

from sim import control, replay, world
from sim.calibration import command_held_hand
from sim.params import INITIAL_MEAN
from sim.step_clock import SECTIONS, StepClock
from sim.trial import G_BOTTLE_N, P_MIN_COUNTS, TrialConfig, run_trial

CONTEXTS_M_PER_S = (0.2, 0.4, 0.7, 1.0, 1.3, 1.6)


def _one(job: tuple[float, int]) -> tuple[float, float]:
    """(wall seconds, simulated seconds) of one trial, recording included."""
    context, seed = job
    start = time.perf_counter()
    result = run_trial(context, INITIAL_MEAN, seed, config=TrialConfig())
    wall = time.perf_counter() - start
    return wall, result.metrics.duration_s


def _jobs(trials: int) -> list[tuple[float, int]]:
    return [(CONTEXTS_M_PER_S[i % len(CONTEXTS_M_PER_S)], i) for i in range(trials)]


def _pool_rate(trials: int, workers: int) -> float:
    jobs = _jobs(trials)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_one, jobs[:workers]))  # warm the workers (imports, first world)
        start = time.perf_counter()
        list(pool.map(_one, jobs))
        return trials / (time.perf_counter() - start)


def run_benchmark(trials: int) -> dict[str, Any]:
    if trials < 2:
        raise ValueError(f"need at least 2 trials per measurement, got {trials}")
    runs = [_one(job) for job in _jobs(trials)]
    per_sim_s = [wall / sim for wall, sim in runs]
    rate_1 = _pool_rate(trials, 1)
    rate_2 = _pool_rate(trials, 2)
    return {
        "trials": trials,
        "median_wall_s_per_sim_s": statistics.median(per_sim_s),
        "median_realtime_factor": statistics.median(1.0 / x for x in per_sim_s),
        "median_trial_wall_s": statistics.median(w for w, _ in runs),
        "median_trial_sim_s": statistics.median(s for _, s in runs),
        "trials_per_s_1_process": rate_1,
        "trials_per_s_2_processes": rate_2,
        "speedup_2_over_1": rate_2 / rate_1,
    }


def format_table(figures: dict[str, Any]) -> str:
    rows = [
        ("trials per measurement", f"{figures['trials']}"),
        ("wall s per simulated s (1 core, median)", f"{figures['median_wall_s_per_sim_s']:.3f}"),
        ("real-time factor (median)", f"{figures['median_realtime_factor']:.1f}x"),
        (
            "trial: wall s / simulated s (median)",
            f"{figures['median_trial_wall_s']:.2f} / {figures['median_trial_sim_s']:.2f}",
        ),
        ("trials/s, 1 process", f"{figures['trials_per_s_1_process']:.2f}"),
        ("trials/s, 2 processes", f"{figures['trials_per_s_2_processes']:.2f}"),
        ("speed-up 2 vs 1 process", f"{figures['speedup_2_over_1']:.2f}x"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)


FLOOR_STEPS = 720  # 3 s at 240 Hz, the length of a trial


def physics_floor_s_per_step(steps: int = FLOOR_STEPS) -> float:
    """Wall seconds per `stepSimulation` of the trial's world with nothing else done.

    The same world as a trial's (sim/world.py), the fingers closed on the bottle at the
    holding command, the arm held at home by PyBullet's position motors and the person's
    hand held where it waits by a constraint, all set once: the engine's own cost per step,
    with the bottle in the hand and the F/T sensor on.
    """
    with world.fresh_world() as w:
        c = w.client
        for j, q_rad in zip(w.finger_joints, world.FINGER_GRASP_Q_RAD, strict=True):
            c.resetJointState(w.robot, j, float(q_rad))
        command_held_hand(
            c,
            w,
            *control.FingerDrive().command(
                P_MIN_COUNTS + 2.75 * G_BOTTLE_N, world.FINGER_GRASP_Q_RAD
            ),
        )
        hand_pos = c.getBasePositionAndOrientation(w.taker_hand)[0]
        c.createConstraint(
            w.taker_hand, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], hand_pos
        )
        for _ in range(24):  # settle before timing
            c.stepSimulation()
        step = c.stepSimulation
        start = time.perf_counter()
        for _ in range(steps):
            step()
        return (time.perf_counter() - start) / steps


def run_profile(trials: int) -> dict[str, Any]:
    """Where a trial's wall time goes (sim/step_clock.py), over `trials` trials of the
    benchmark's batch in this process, with each trial's single replay built after it; and
    the physics-only floor beside it. Shares are of the summed wall time of all sections.
    Each trial after the first is also put in a pair replay beside the one before (not a
    section: a comparison's cost), and both replays' median build times are reported."""
    if trials < 1:
        raise ValueError(f"need at least 1 trial to profile, got {trials}")
    clock = StepClock()
    steps = 0
    sim_s = 0.0
    single_s: list[float] = []
    pair_s: list[float] = []
    previous = None
    config = TrialConfig()
    settle_steps = round(config.settle_s / world.TIME_STEP_S)  # stepped, not recorded
    for context, seed in _jobs(trials):
        result = run_trial(context, INITIAL_MEAN, seed, config=config, clock=clock)
        steps += len(result.trajectory.arrays["step_time_s"]) + settle_steps
        sim_s += result.metrics.duration_s
        start = time.perf_counter()
        replay.single_replay(result.trajectory)
        single_s.append(time.perf_counter() - start)
        clock.seconds["replay build"] += single_s[-1]
        if previous is not None:  # each trial beside the one before: a comparison's replay
            start = time.perf_counter()
            replay.pair_replay(previous, result.trajectory)
            pair_s.append(time.perf_counter() - start)
        previous = result.trajectory
    floor = physics_floor_s_per_step()
    total = sum(clock.seconds.values())
    loop = total - clock.seconds["replay build"] - clock.seconds["world build"]
    physics = clock.seconds["physics stepping"] / steps
    trials_s = total - clock.seconds["replay build"]
    return {
        "trials": trials,
        "steps": steps,
        "simulated_s": sim_s,
        "seconds": dict(clock.seconds),
        "shares": {k: v / total for k, v in clock.seconds.items()},
        "loop_s_per_step": loop / steps,
        "physics_s_per_step": physics,
        "physics_realtime_factor": world.TIME_STEP_S / physics,
        "floor_s_per_step": floor,
        "floor_realtime_factor": world.TIME_STEP_S / floor,
        "trial_realtime_factor": sim_s / trials_s,
        "physics_over_loop": physics / (loop / steps),
        "trial_over_physics": (sim_s / trials_s) / (world.TIME_STEP_S / physics),
        "single_replay_s_median": statistics.median(single_s),
        "pair_replay_s_median": statistics.median(pair_s) if pair_s else None,
    }


def format_profile(figures: dict[str, Any]) -> str:
    n = figures["trials"]
    sections = [*SECTIONS, "replay build"]
    lines = [
        f"{n} trials, {figures['steps']} physics steps, {figures['simulated_s']:.1f} s "
        "simulated; wall time per section (sim/step_clock.py), summed over the trials",
        f"{'section':<30}{'s per trial':>12}{'share':>8}",
    ]
    for name in sections:
        s = figures["seconds"].get(name, 0.0)
        lines.append(f"{name:<30}{s / n:>12.3f}{100 * figures['shares'].get(name, 0.0):>7.1f}%")
    lines += [
        "",
        f"loop per physics step (all but world build and replay): "
        f"{1e6 * figures['loop_s_per_step']:.0f} µs, of which stepSimulation "
        f"{1e6 * figures['physics_s_per_step']:.0f} µs "
        f"({100 * figures['physics_over_loop']:.0f} %; alone "
        f"{figures['physics_realtime_factor']:.1f}x real time)",
        f"physics-only floor (the same world stepped alone, the arm held by motors): "
        f"{1e6 * figures['floor_s_per_step']:.0f} µs a step, "
        f"{figures['floor_realtime_factor']:.1f}x real time",
        f"trials without their replays: {figures['trial_realtime_factor']:.1f}x real time, "
        f"{100 * figures['trial_over_physics']:.0f} % of the in-trial physics' speed",
        f"replay build, median: single {figures['single_replay_s_median']:.3f} s"
        + (
            f", pair {figures['pair_replay_s_median']:.3f} s"
            if figures["pair_replay_s_median"] is not None
            else ""
        ),
    ]
    return "\n".join(lines)
