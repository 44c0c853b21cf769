"""Physical outcomes of simulated handovers (each assertion is about the physics)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from sim import taker
from sim.params import HIGH, INITIAL_MEAN, LOW
from sim.tracker import TrackerConfig
from sim.trial import G_BOTTLE_N, TrialConfig, run_trial
from tests.sim.conftest import cached_trial, omega_with

STATIC_SEEDS = range(4)
NO_TRACKING_LOSS = TrialConfig(tracker=TrackerConfig(loss_probability=0.0))


@pytest.mark.parametrize("seed", STATIC_SEEDS)
def test_initial_policy_static_handover_lands_in_the_real_robots_ranges(seed: int) -> None:
    """The real robot (docs/sources.md): its handovers had peak force 20-75 N, contact
    0.16-0.46 s and were done in 0.4-1.0 s."""
    m = cached_trial(0.2, tuple(INITIAL_MEAN), seed, NO_TRACKING_LOSS).metrics
    assert m.success, m.failure_kind
    assert 20.0 <= m.peak_human_force_n <= 75.0
    assert m.contact_to_release_s is not None and 0.16 <= m.contact_to_release_s <= 0.46
    assert m.handover_duration_s is not None and 0.4 <= m.handover_duration_s <= 1.0
    assert m.context_estimated_m_per_s == pytest.approx(0.2, rel=0.1)


EVENT_OF_FAILURE = {
    "tracking_lost": "track_lost_s",
    "collision": "collision_s",
    "dropped": "drop_s",
}


def assert_outcome_matches_events(result) -> None:  # type: ignore[no-untyped-def]
    """The reported outcome is the one the trial's events imply."""
    m, ev = result.metrics, result.events
    if m.success:
        assert ev.release_s is not None and ev.first_contact_s is not None
        assert ev.release_s > ev.first_contact_s
        assert all(getattr(ev, e) is None for e in EVENT_OF_FAILURE.values())
    elif m.failure_kind == "not_released":
        assert ev.release_s is None or ev.gave_up_s is not None
    else:
        assert getattr(ev, EVENT_OF_FAILURE[m.failure_kind]) is not None


@pytest.mark.parametrize("context", [0.42, 0.58])
def test_a_person_passing_at_the_authors_speeds_walks_through_the_handover(context: float) -> None:
    """At the authors' dynamic speeds (about 0.4-0.6 m/s) the initial mean hands over while
    the person walks on: the hand keeps at least half the walking speed through contact,
    which lasts the paper's 0.3-0.6 s."""
    for seed in range(3):
        result = cached_trial(context, tuple(INITIAL_MEAN), seed, NO_TRACKING_LOSS)
        m = result.metrics
        assert m.dynamic
        assert m.context_estimated_m_per_s == pytest.approx(context, rel=0.1)
        assert_outcome_matches_events(result)
        assert m.success, m.failure_kind
        # The person walked on with the bottle, well away from the robot's hand.
        bottle = result.trajectory.arrays["bottle_pos_world"]
        palm = result.trajectory.arrays["palm_pos_world"]
        assert np.linalg.norm(bottle[-1] - palm[-1]) > 0.3
        assert m.taker_speed_kept_ratio is not None and m.taker_speed_kept_ratio >= 0.5
        assert m.contact_to_release_s is not None and 0.3 <= m.contact_to_release_s <= 0.6


def test_a_faster_walker_closes_farther_off_the_bottle_and_the_bottle_slips_more() -> None:
    """The grasp offset grows with the speed (latency times speed, sim/taker.py), and the
    weaker, off-centre grasp lets the bottle slide farther in the hand."""

    def mean(context: float, key: str) -> float:
        return float(
            np.mean(
                [
                    getattr(
                        cached_trial(context, tuple(INITIAL_MEAN), seed, NO_TRACKING_LOSS).metrics,
                        key,
                    )
                    for seed in range(3)
                ]
            )
        )

    static = cached_trial(0.2, tuple(INITIAL_MEAN), 0, NO_TRACKING_LOSS).metrics
    assert static.grasp_offset_m is not None and static.grasp_offset_m < 0.005
    assert mean(0.58, "grasp_offset_m") > mean(0.42, "grasp_offset_m") > static.grasp_offset_m
    assert mean(0.58, "bottle_slip_in_grip_m") > static.bottle_slip_in_grip_m + 0.005


def test_without_the_slip_reflex_a_fast_takers_bottle_slips_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The counterfactual of the slip reflex (sim/taker.py): with it, every one of six
    people at 0.58 m/s takes the bottle; a person who never answers a felt slip lets it
    slide out of an off-centre grasp (the same people, the same seeds)."""
    with_reflex = [
        cached_trial(0.58, tuple(INITIAL_MEAN), seed, NO_TRACKING_LOSS).metrics for seed in range(6)
    ]
    assert all(m.success for m in with_reflex)
    monkeypatch.setattr(taker, "SLIP_REFLEX_S", float("inf"))
    without = [
        run_trial(0.58, INITIAL_MEAN, seed, config=NO_TRACKING_LOSS).metrics for seed in range(6)
    ]
    slipped_out = [
        m
        for m in without
        if m.failure_kind == "not_released" and m.bottle_slip_in_grip_m > taker.GRIP_SLIP_OFF_M
    ]
    assert slipped_out


def test_a_runner_grasps_off_the_bottle_and_it_slips_out() -> None:
    """At a runner's 1.2 m/s (ours, twice anything the authors ran) the latency miss and the
    turn to walk on put the grasp far off the bottle's axis, and the bottle slides out of
    that pinch before the slip reflex answers: the known failure of the `runner` preset
    (docs/results/2026-12-17-fidelity.md)."""
    for seed in range(3):
        result = cached_trial(1.2, tuple(INITIAL_MEAN), seed, NO_TRACKING_LOSS)
        m = result.metrics
        assert m.dynamic
        assert_outcome_matches_events(result)
        assert m.grasp_offset_m is not None and m.grasp_offset_m > taker.HALF_HAND_BREADTH_M
        assert m.failure_kind == "not_released"
        assert m.bottle_slip_in_grip_m > taker.GRIP_SLIP_OFF_M


@pytest.mark.parametrize("seed", range(3))
def test_firmer_finger_releases_later_and_at_higher_force(seed: int) -> None:
    """A smaller slope opens the fingers more slowly as the person pulls (sim/params.py)."""
    firm = cached_trial(
        0.2, tuple(omega_with(finger_slope_counts_per_n=0.5)), seed, NO_TRACKING_LOSS
    ).metrics
    soft = cached_trial(
        0.2, tuple(omega_with(finger_slope_counts_per_n=5.0)), seed, NO_TRACKING_LOSS
    ).metrics
    assert firm.success and soft.success
    assert firm.contact_to_release_s > soft.contact_to_release_s  # type: ignore[operator]
    # The pull it takes before the grip gives way (the force falls once the bottle is free).
    assert firm.peak_human_force_n > soft.peak_human_force_n + 2.0


@pytest.mark.parametrize("seed", range(3))
def test_a_fast_takers_first_touch_opens_a_soft_finger_but_not_a_firm_one(seed: int) -> None:
    """The hand's impact at 1.5 m/s reads as human force on the wrist sensor before the
    person's grip closes: the finger law opens a soft finger (slope 5) well below p_min, a
    firm one (slope 0.5) only a little."""
    lowest = {}
    for slope in (0.5, 5.0):
        result = cached_trial(
            1.5, tuple(omega_with(finger_slope_counts_per_n=slope)), seed, NO_TRACKING_LOSS
        )
        contact = result.events.first_contact_s
        assert contact is not None
        t = result.trajectory.arrays["step_time_s"]
        before = (t > contact - 0.1) & (t <= contact)
        lowest[slope] = float(result.trajectory.arrays["finger_command_counts"][before].min())
        assert float(result.trajectory.arrays["human_force_n"][before].max()) > G_BOTTLE_N
    p_min = TrialConfig().p_min_counts
    assert lowest[5.0] < p_min - 20.0
    assert lowest[0.5] > p_min - 15.0
    assert lowest[0.5] - lowest[5.0] > 10.0


def test_a_hand_that_cannot_hold_drops_the_bottle_and_says_so() -> None:
    """With p_min far below the holding position the fingers never grip: the bottle falls."""
    result = run_trial(
        0.4,
        INITIAL_MEAN,
        0,
        config=TrialConfig(p_min_counts=0.0, pre_context_slope_counts_per_n=0.5),
    )
    assert result.metrics.failure_kind == "dropped"
    bottle = result.trajectory.arrays["bottle_pos_world"]
    assert bottle[-1, 2] < 0.6  # it fell from its 1.05 m handover height


def test_window_that_never_contains_the_hand_keeps_the_arm_home() -> None:
    empty = cached_trial(
        0.2,
        tuple(omega_with(track_min_distance_m=0.3, track_max_distance_m=0.3)),
        0,
        NO_TRACKING_LOSS,
    )
    normal = cached_trial(0.2, tuple(INITIAL_MEAN), 0, NO_TRACKING_LOSS)

    def moved_before_contact(result) -> float:  # type: ignore[no-untyped-def]
        arrays = result.trajectory.arrays
        before = arrays["step_time_s"] < result.events.first_contact_s
        ref = arrays["reference_pos_world"][before]
        palm = arrays["palm_pos_world"][before]
        assert np.ptp(ref, axis=0).max() <= 1e-9 or result is normal
        return float(np.max(np.linalg.norm(palm - palm[0], axis=1)))

    assert moved_before_contact(empty) < 0.01
    assert moved_before_contact(normal) > 0.10


def test_lost_track_is_reported_and_the_arm_stops_following() -> None:
    config = TrialConfig(
        tracker=TrackerConfig(loss_probability=1.0, loss_after_context_s=(0.5, 0.5))
    )
    result = run_trial(0.4, INITIAL_MEAN, 5, config=config)
    assert result.metrics.failure_kind == "tracking_lost"
    assert not result.metrics.success
    lost = result.events.track_lost_s
    assert lost is not None and result.events.context_time_s is not None
    arrays = result.trajectory.arrays
    after = arrays["step_time_s"] > lost + 0.35  # past the tracker's staleness limit
    ref = arrays["reference_pos_world"][after]
    assert np.ptp(ref, axis=0).max() < 1e-9


def test_wrist_sensor_reads_the_bottle_weight_while_holding() -> None:
    result = cached_trial(0.2, tuple(INITIAL_MEAN), 0, NO_TRACKING_LOSS)
    arrays = result.trajectory.arrays
    holding = arrays["step_time_s"] < 1.0  # the person is still far away
    load = arrays["ft_force_world_n"][holding]
    assert np.median(load[:, 2]) == pytest.approx(G_BOTTLE_N, rel=0.03)
    assert np.median(np.linalg.norm(load[:, :2], axis=1)) < 0.03 * G_BOTTLE_N
    # After the handover the sensor no longer carries the bottle.
    after = arrays["step_time_s"] > result.events.release_s + 0.3
    assert abs(np.median(arrays["ft_force_world_n"][after][:, 2])) < 0.2 * G_BOTTLE_N


def test_a_hand_lost_after_the_handover_does_not_spoil_it() -> None:
    late_loss = TrialConfig(
        tracker=TrackerConfig(loss_probability=1.0, loss_after_context_s=(2.5, 2.5))
    )
    result = run_trial(0.5, INITIAL_MEAN, 0, config=late_loss)
    assert result.events.release_s is not None
    assert result.events.release_s < result.events.context_time_s + 2.5  # lost afterwards
    assert result.metrics.success and result.events.track_lost_s is None


def test_frames_and_steps_describe_the_same_moments() -> None:
    arrays = cached_trial(1.0, tuple(INITIAL_MEAN), 0).trajectory.arrays
    steps = np.searchsorted(arrays["step_time_s"], arrays["frame_time_s"])
    np.testing.assert_allclose(arrays["step_time_s"][steps], arrays["frame_time_s"])
    # Body 0 of every frame is the bottle; the step channel holds the same positions.
    np.testing.assert_allclose(
        arrays["body_pos_world"][:, 0], arrays["bottle_pos_world"][steps], atol=1e-12
    )
    np.testing.assert_allclose(
        arrays["body_pos_world"][:, 1], arrays["taker_hand_pos_world"][steps], atol=1e-12
    )


def test_same_inputs_give_identical_bytes() -> None:
    a = run_trial(0.7, INITIAL_MEAN, 11)
    b = run_trial(0.7, INITIAL_MEAN, 11)
    assert a.trajectory.npz_bytes() == b.trajectory.npz_bytes()
    assert a.trajectory.sidecar_bytes() == b.trajectory.sidecar_bytes()
    c = run_trial(0.7, INITIAL_MEAN, 12)
    assert c.trajectory.npz_bytes() != a.trajectory.npz_bytes()


def test_policy_is_called_with_the_estimated_context() -> None:
    seen: list[float] = []

    def policy(speed: float) -> np.ndarray:
        seen.append(speed)
        return omega_with(trans_stiffness_x_n_per_m=100.0)

    result = run_trial(0.6, policy, 3, config=NO_TRACKING_LOSS)
    assert len(seen) == 1
    assert seen[0] == result.context_estimated_m_per_s
    assert seen[0] != 0.6 and seen[0] == pytest.approx(0.6, rel=0.1)
    assert result.params is not None and result.params.trans_stiffness_x_n_per_m == 100.0


def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"context speed 5.0 m/s is outside"):
        run_trial(5.0, INITIAL_MEAN, 0)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        run_trial(0.5, INITIAL_MEAN, -1)
    with pytest.raises(ValueError, match=r"trans_stiffness_y_n_per_m = 900 is outside"):
        run_trial(0.5, omega_with(trans_stiffness_y_n_per_m=900.0), 0)


CORNERS = list(itertools.product(*zip(LOW, HIGH, strict=True)))


@pytest.mark.parametrize("context", [taker.CONTEXT_MIN_M_PER_S, taker.CONTEXT_MAX_M_PER_S])
@pytest.mark.parametrize("corner", range(len(CORNERS)))
def test_no_divergence_at_any_corner_of_the_box(context: float, corner: int) -> None:
    omega = np.array(CORNERS[corner])
    result = run_trial(context, omega, corner, config=TrialConfig())
    arrays = result.trajectory.arrays
    for name in ("body_pos_world", "ft_force_world_n", "finger_q_rad", "bottle_pos_world"):
        assert np.all(np.isfinite(arrays[name])), name
    # a divergence reads thousands of newtons; a hand striking at 1.6 m/s a few hundred
    assert np.max(np.abs(arrays["ft_force_world_n"])) < 600.0
    assert np.max(np.abs(arrays["pull_force_world_n"])) < 200.0
    palm = arrays["palm_pos_world"]
    assert np.max(np.linalg.norm(palm - palm[0], axis=1)) < 0.6
    m = result.metrics
    assert np.isfinite(
        [m.peak_human_force_n, m.peak_bottle_jerk_m_per_s3, m.robot_peak_speed_m_per_s]
    ).all()
    assert_outcome_matches_events(result)
