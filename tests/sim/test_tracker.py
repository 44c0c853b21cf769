"""The hand tracker and the speed estimate (sim/tracker.py)."""

import numpy as np
import pytest

from sim import tracker


def test_speed_estimate_recovers_a_noisy_straight_walk() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 2.5, 1 / 30)
    truth = np.array([-0.8, 0.3, 0.0])
    samples = [(ti, np.array([2.0, 0.0, 1.1]) + truth * ti + rng.normal(0, 0.01, 3)) for ti in t]
    assert tracker.estimate_speed(samples) == pytest.approx(np.linalg.norm(truth), rel=0.02)
    with pytest.raises(ValueError, match="at least 3"):
        tracker.estimate_speed(samples[:2])


def test_tracker_rate_latency_noise_and_loss() -> None:
    cfg = tracker.TrackerConfig(frame_drop_probability=0.0, loss_probability=0.0)
    tr = tracker.Tracker(cfg, np.random.default_rng(1))
    dt = 1 / 240
    for k in range(240 * 4):
        tr.observe(k * dt, np.array([k * dt, 0.0, 0.0]))
    times = np.array([s[0] for s in tr.samples])
    assert len(times) == pytest.approx(4 * 30, abs=3)
    # Each sample shows where the hand was one latency earlier, with centimetre noise.
    errors = np.array([s[1][0] - (s[0] - cfg.latency_s) for s in tr.samples])
    assert abs(errors.mean()) < 0.006
    assert 0.006 < errors.std() < 0.015
    lost = tracker.Tracker(tracker.TrackerConfig(loss_probability=1.0), np.random.default_rng(2))
    lost.context_time_s = 0.0
    for k in range(240 * 3):
        lost.observe(k * dt, np.zeros(3))
    assert lost.lost_at_s is not None
    assert lost.hand(3.0) is None
