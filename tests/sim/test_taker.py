import numpy as np
import pytest

from sim import taker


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
