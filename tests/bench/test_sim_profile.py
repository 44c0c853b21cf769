"""`handover bench sim --profile` (bench/sim_speed.py run_profile)."""

from __future__ import annotations

import pytest

from bench.sim_speed import format_profile, run_profile
from sim.step_clock import SECTIONS


def test_the_profile_accounts_for_every_section_and_the_floor() -> None:
    figures = run_profile(2)
    assert set(figures["seconds"]) == {*SECTIONS, "replay build"}
    assert sum(figures["shares"].values()) == pytest.approx(1.0)
    physics_per_step = figures["seconds"]["physics stepping"] / figures["steps"]
    assert figures["physics_s_per_step"] == pytest.approx(physics_per_step)
    assert figures["loop_s_per_step"] > physics_per_step > 0.0
    assert 0.0 < figures["trial_over_physics"] < 1.0  # a trial is slower than its engine
    assert figures["floor_s_per_step"] > 0.0
    assert figures["pair_replay_s_median"] > 0.0  # the second trial beside the first
    text = format_profile(figures)
    assert "replay build" in text and "physics-only floor" in text
    with pytest.raises(ValueError, match="at least 1 trial"):
        run_profile(0)
