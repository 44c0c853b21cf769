"""Fingers a pull cannot open (sim/finger_lock.py) and the authors' command filter.

Physical outcomes of a hand held still at home with a fixed finger command, and of trials
with TrialConfig(finger_gear=True).
"""

from __future__ import annotations

import math

import numpy as np
import pybullet
import pytest

from sim import control, world
from sim.calibration import command_held_hand
from sim.finger_lock import FingerLock
from sim.params import INITIAL_MEAN, LOW
from sim.tracker import TrackerConfig
from sim.trial import G_BOTTLE_N, TrialConfig
from tests.sim.conftest import cached_trial

P_MIN = TrialConfig().p_min_counts
HOLDING = P_MIN + G_BOTTLE_N * 2.75  # the untouched bottle's command at the initial slope
GEAR = TrialConfig(tracker=TrackerConfig(loss_probability=0.0), finger_gear=True)


def held_hand(
    commands: list[tuple[float, float]], *, lock: bool, pull_n: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Hold the arm at home and run the fingers through `commands`, (p counts, seconds)
    each, from the settled grasp; `pull_n` pulls the bottle's centre towards the person
    (+x) during the last command. Returns the bottle's displacement (3,) m over the last
    command and the phalanx angles (9,) rad at its end."""
    with world.fresh_world() as w:
        c = w.client
        for j, q_rad in zip(w.finger_joints, world.FINGER_GRASP_Q_RAD, strict=True):
            c.resetJointState(w.robot, j, float(q_rad))
        fingers = control.FingerDrive()
        stops = FingerLock(c, w.robot, w.finger_joints)
        q = world.FINGER_GRASP_Q_RAD.copy()
        start = np.zeros(3)
        for i, (p_counts, seconds) in enumerate(commands):
            last = i == len(commands) - 1
            if last:
                start = np.array(c.getBasePositionAndOrientation(w.bottle)[0])
            for _ in range(round(seconds / world.TIME_STEP_S)):
                q = np.array([s[0] for s in c.getJointStates(w.robot, w.finger_joints)])
                target, caps = fingers.command(p_counts, q)
                if lock:
                    stops.update(target, q)
                command_held_hand(c, w, target, caps)
                if last and pull_n:
                    pos = c.getBasePositionAndOrientation(w.bottle)[0]
                    c.applyExternalForce(
                        w.bottle, -1, [pull_n, 0.0, 0.0], pos, pybullet.WORLD_FRAME
                    )
                c.stepSimulation()
        end = np.array(c.getBasePositionAndOrientation(w.bottle)[0])
        return end - start, q


def pulled_out_m(p_counts: float, pull_n: float, *, lock: bool) -> float:
    """How far (m, towards the person) a pull drags the bottle in 0.6 s at command p."""
    moved, _ = held_hand([(HOLDING, 0.15), (p_counts, 0.6)], lock=lock, pull_n=pull_n)
    return float(moved[0])


def test_a_pull_cannot_open_locked_fingers_only_the_finger_law_frees_the_bottle() -> None:
    """With the stops, 40 N towards the person moves the bottle under 3 cm at p_min and
    10 counts below it; 40 N pulls it out once the command is 30 counts below p_min, and
    20 N once it is 40 below. The springs alone let 40 N drag it out at p_min."""
    for p_counts in (P_MIN, P_MIN - 10.0):
        assert pulled_out_m(p_counts, 40.0, lock=True) < 0.03
    assert pulled_out_m(P_MIN - 30.0, 40.0, lock=True) > 0.3
    assert pulled_out_m(P_MIN - 40.0, 20.0, lock=True) > 0.3
    assert pulled_out_m(P_MIN, 40.0, lock=False) > 0.3


def test_the_stops_add_no_grip_against_the_bottles_weight() -> None:
    """The stops only keep the phalanges from opening: 20 counts below p_min the bottle
    falls out of the locked hand as out of the springs (it slides down along the fingers)."""
    for lock in (True, False):
        moved, _ = held_hand([(HOLDING, 0.15), (P_MIN - 20.0, 0.6)], lock=lock)
        assert moved[2] < -0.3


def test_the_finger_law_closes_a_locked_finger_again() -> None:
    """Opened for 50 ms (command 40 counts) and closed again, the locked fingers come back
    to the grasp they held (within 0.1 rad a phalanx, from up to 0.15 rad or more open),
    catch the bottle within 3 cm and hold a 40 N pull as before."""
    opening = [(HOLDING, 0.15), (40.0, 0.05)]
    _, q_before = held_hand([(HOLDING, 0.4)], lock=True)
    _, q_open = held_hand(opening, lock=True)
    fell, q_after = held_hand([*opening, (HOLDING, 0.4)], lock=True)
    pulled, _ = held_hand([*opening, (HOLDING, 0.25), (HOLDING, 0.6)], lock=True, pull_n=40.0)
    assert np.max(q_before - q_open) > 0.15
    assert np.max(np.abs(q_after - q_before)) < 0.1
    assert fell[2] > -0.03
    assert pulled[0] < 0.03


def test_the_command_filter_is_the_authors_low_pass() -> None:
    """p ← 0.9 p + 0.1 p_law every 10 ms: after a step the command has covered 1 − 0.9^(t/10 ms)
    of it, 63 % at about 95 ms, whatever the physics rate."""
    for dt_s in (1.0 / 240.0, 1.0 / 1000.0):
        f = control.FingerCommandFilter(dt_s)
        assert f.update(100.0) == 100.0
        for _ in range(round(0.1 / dt_s)):  # 100 ms: ten of their cycles
            p = f.update(0.0)
        assert p == pytest.approx(34.87, abs=0.01)  # 100 × 0.9¹⁰
    time_constant_s = -control.AUTHORS_CYCLE_S / math.log(control.AUTHORS_FILTER_KEEP)
    assert 0.090 < time_constant_s < 0.100


@pytest.mark.parametrize("seed", range(4))
def test_the_disliked_static_controller_releases_late_at_a_high_force(seed: int) -> None:
    """The paper: low translational stiffness with a stiff finger releases too late (1-2 s)
    and is disliked. With the stops, the bottle comes free only once the person's pull has
    opened the stiff finger law far enough: every one is released (the paper's were not),
    but the handover takes at least 0.25 s longer than the initial mean's, beyond 1 s, at
    25 N more pull."""
    disliked = INITIAL_MEAN.copy()
    disliked[1:4] = LOW[1:4]
    disliked[4] = LOW[4]
    m = cached_trial(0.2, tuple(disliked), seed, GEAR).metrics
    usual = cached_trial(0.2, tuple(INITIAL_MEAN), seed, GEAR).metrics
    assert usual.success and usual.handover_duration_s is not None
    assert m.success and m.handover_duration_s is not None
    assert m.handover_duration_s > max(1.0, usual.handover_duration_s + 0.25)
    assert m.peak_human_force_n > usual.peak_human_force_n + 25.0
