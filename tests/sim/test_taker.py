import numpy as np
import pytest

from sim import taker


def test_speed_estimate_recovers_a_noisy_straight_walk() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 2.5, 1 / 30)
    truth = np.array([-0.8, 0.3, 0.0])
    samples = [(ti, np.array([2.0, 0.0, 1.1]) + truth * ti + rng.normal(0, 0.01, 3)) for ti in t]
    assert taker.estimate_speed(samples) == pytest.approx(np.linalg.norm(truth), rel=0.02)
    with pytest.raises(ValueError, match="at least 3"):
        taker.estimate_speed(samples[:2])


def test_tracker_rate_latency_noise_and_loss() -> None:
    cfg = taker.TrackerConfig(frame_drop_probability=0.0, loss_probability=0.0)
    tr = taker.Tracker(cfg, np.random.default_rng(1))
    dt = 1 / 240
    for k in range(240 * 4):
        tr.observe(k * dt, np.array([k * dt, 0.0, 0.0]))
    times = np.array([s[0] for s in tr.samples])
    assert len(times) == pytest.approx(4 * 30, abs=3)
    # Each sample shows where the hand was one latency earlier, with centimetre noise.
    errors = np.array([s[1][0] - (s[0] - cfg.latency_s) for s in tr.samples])
    assert abs(errors.mean()) < 0.006
    assert 0.006 < errors.std() < 0.015
    lost = taker.Tracker(taker.TrackerConfig(loss_probability=1.0), np.random.default_rng(2))
    lost.context_time_s = 0.0
    for k in range(240 * 3):
        lost.observe(k * dt, np.zeros(3))
    assert lost.lost_at_s is not None
    assert lost.hand(3.0) is None


def test_person_is_drawn_within_the_documented_ranges() -> None:
    for seed in range(50):
        rng = np.random.default_rng(seed)
        static = taker.sample_person(0.2, rng)
        dynamic = taker.sample_person(1.2, rng)
        assert not static.dynamic and dynamic.dynamic
        for person in (static, dynamic):
            assert person.start_distance_m >= 1.5
            assert 70 <= person.grip_strength_n <= 120
        assert abs(np.degrees(static.heading_rad)) <= 20
        assert 15 <= abs(np.degrees(dynamic.heading_rad)) <= 35
    with pytest.raises(ValueError, match=r"outside \[0.1, 1.6\] m/s"):
        taker.sample_person(3.0, np.random.default_rng(0))


def test_a_walking_hand_misses_its_aim_by_the_unexpected_part_of_its_latency() -> None:
    """(τ − τ̄) · v to the side, v the hand's speed as it closes; a stopped hand misses
    nothing. The same person at another speed misses in proportion to it."""
    lo, hi = taker.DYNAMIC_REACTION_S
    for seed in range(30):
        slow = taker.sample_person(0.42, np.random.default_rng(seed))
        fast = taker.sample_person(0.58, np.random.default_rng(seed))
        still = taker.sample_person(0.2, np.random.default_rng(seed))
        assert still.aim_miss_m == 0.0 and still.keep_speed_fraction == 0.0
        assert lo <= slow.reaction_delay_s <= hi
        v = slow.keep_speed_fraction * slow.speed_m_per_s
        assert slow.aim_miss_m == pytest.approx((slow.reaction_delay_s - (lo + hi) / 2) * v)
        assert abs(slow.aim_miss_m) <= (hi - lo) / 2 * v
        assert fast.aim_miss_m == pytest.approx(slow.aim_miss_m * 0.58 / 0.42)
        assert 0.6 <= slow.keep_speed_fraction <= 0.9
