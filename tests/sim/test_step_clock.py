"""The lap clock of `handover bench sim --profile` (sim/step_clock.py)."""

from __future__ import annotations

import time

from sim.params import INITIAL_MEAN
from sim.step_clock import NO_CLOCK, SECTIONS, StepClock
from sim.trial import run_trial


def test_laps_charge_the_time_between_them_to_their_sections() -> None:
    clock = StepClock()
    clock.start()
    time.sleep(0.02)
    clock.lap("a")
    time.sleep(0.01)
    clock.lap("b")
    clock.lap("a")
    assert 0.02 <= clock.seconds["a"] < 0.5
    assert 0.01 <= clock.seconds["b"] < 0.5
    assert clock.seconds["a"] > clock.seconds["b"] - 0.01
    NO_CLOCK.start()
    NO_CLOCK.lap("a")
    assert not NO_CLOCK.seconds


def test_a_clocked_trial_is_the_same_trial_and_every_section_is_charged() -> None:
    """The clock only reads the time: the trajectory's bytes are those of an unclocked run,
    and every section of the loop is charged, adding up to the trial's wall time."""
    clock = StepClock()
    start = time.perf_counter()
    clocked = run_trial(0.5, INITIAL_MEAN, 3, clock=clock)
    wall = time.perf_counter() - start
    plain = run_trial(0.5, INITIAL_MEAN, 3)
    assert clocked.trajectory.npz_bytes() == plain.trajectory.npz_bytes()
    assert set(clock.seconds) == set(SECTIONS)
    assert all(s > 0.0 for s in clock.seconds.values())
    assert 0.9 * wall < sum(clock.seconds.values()) <= wall
