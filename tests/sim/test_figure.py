"""The person's figure in the replay, checked on real trials: what a viewer would see.

Static people (s < 0.5 m/s) stop and reach; dynamic ones keep walking and walk on. The
contexts span the whole accepted range, 0.1 to 1.6 m/s, several seeds.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sim import figure, taker
from sim.params import INITIAL_MEAN
from sim.trajectory import Trajectory
from tests.sim.conftest import cached_trial

CASES = [(0.1, 3), (0.2, 0), (0.2, 1), (0.4, 2), (0.45, 5), (0.6, 4), (0.9, 3), (1.2, 4), (1.6, 5)]


def _trial(context: float, seed: int) -> tuple[Trajectory, figure.FigureFrames]:
    traj = cached_trial(context, tuple(INITIAL_MEAN), seed).trajectory
    return traj, figure.figure_frames(traj)


@pytest.fixture(scope="module", params=CASES, ids=[f"{c}m/s-seed{s}" for c, s in CASES])
def case(request: pytest.FixtureRequest) -> tuple[Trajectory, figure.FigureFrames]:
    return _trial(*request.param)


def _hand(traj: Trajectory) -> np.ndarray:
    return traj.arrays["body_pos_world"][:, traj.body_names.index("taker_hand")]


def _approach(traj: Trajectory) -> np.ndarray:
    """Frames (bool, n_frames) of the walk up: from 0.5 s (the hand starts from rest) until,
    static, the hand is within its reach distance plus the body's stopping distance of its
    contact point, or, dynamic, 0.2 s before contact and 0.1 s before the hand arrives at
    the bottle (one reaction delay before contact: from its arrival the person turns to
    walk on)."""
    times = traj.arrays["frame_time_s"]
    person, events = traj.meta["person"], traj.meta["events"]
    contact = events["first_contact_s"]
    assert contact is not None
    window = (times > 0.5) & (times < contact - 0.2)
    if person["dynamic"]:
        window &= times < contact - person["reaction_delay_s"] - 0.1
    if not person["dynamic"]:
        hand = _hand(traj)
        at_contact = hand[np.searchsorted(times, contact - 1e-9)]
        far = np.linalg.norm(hand[:, :2] - at_contact[:2], axis=1) > (
            person["reach_distance_m"] + person["speed_m_per_s"] * figure.STOP_S + 0.02
        )
        window &= far
    return np.asarray(window)


def _before_tracking(traj: Trajectory) -> np.ndarray:
    """Frames (bool, n_frames) before the robot starts to move the bottle to meet the hand
    (the hand farther than the tracking window, plus 0.1 m): from then a walking person's
    path bends towards the bottle."""
    bottle = traj.arrays["body_pos_world"][:, traj.body_names.index("bottle")]
    reach = traj.meta["params"]["track_max_distance_m"] + 0.1
    return np.asarray(np.linalg.norm(_hand(traj) - bottle, axis=1) > reach)


def _planted_runs(planted: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frame of each run of True."""
    runs, start = [], None
    for k, p in enumerate(planted):
        if p and start is None:
            start = k
        if not p and start is not None:
            runs.append((start, k - 1))
            start = None
    if start is not None:
        runs.append((start, len(planted) - 1))
    return runs


def test_the_right_hand_is_the_recorded_hand_at_every_frame(case: tuple) -> None:
    traj, fig = case
    np.testing.assert_array_equal(fig.joint("r_hand"), _hand(traj))
    assert fig.joint_pos_world.shape == (len(traj.arrays["frame_time_s"]), len(fig.joint_names), 3)


def test_the_hand_never_leaves_the_arms_reach_and_no_limb_stretches(case: tuple) -> None:
    _, fig = case
    body = fig.body
    reach = np.linalg.norm(fig.joint("r_shoulder") - fig.joint("r_hand"), axis=1)
    assert reach.max() <= body.arm_length_m
    for a, b, length in (
        ("r_shoulder", "r_elbow", body.upper_arm_m),
        ("r_elbow", "r_wrist", body.forearm_m),
        ("l_shoulder", "l_elbow", body.upper_arm_m),
        ("l_elbow", "l_wrist", body.forearm_m),
        ("l_hip", "l_knee", body.thigh_m),
        ("l_knee", "l_ankle", body.shank_m),
        ("r_hip", "r_knee", body.thigh_m),
        ("r_knee", "r_ankle", body.shank_m),
    ):
        seg = np.linalg.norm(fig.joint(a) - fig.joint(b), axis=1)
        np.testing.assert_allclose(seg, length, rtol=1e-6, err_msg=f"{a}-{b}")
    # The right elbow points down and outwards (to the person's right) off the arm's chord.
    chord_mid = (fig.joint("r_shoulder") + fig.joint("r_wrist")) / 2.0
    off = fig.joint("r_elbow") - chord_mid
    right = np.column_stack([np.sin(fig.facing_rad), -np.cos(fig.facing_rad)])
    assert (off[:, 2] < 0.0).all()
    assert (np.sum(off[:, :2] * right, axis=1) > 0.0).all()


def test_a_planted_foot_does_not_slide(case: tuple) -> None:
    _, fig = case
    for j, side in enumerate(("l_", "r_")):
        for part in ("ankle", "toe"):
            pos = fig.joint(side + part)
            for first, last in _planted_runs(fig.foot_planted[:, j]):
                slide = np.linalg.norm(pos[first : last + 1] - pos[first], axis=1).max()
                assert slide < 0.02, (side + part, first, last, slide)


def test_feet_stay_on_the_floor_and_the_head_above_the_shoulders(case: tuple) -> None:
    _, fig = case
    for joint in ("l_ankle", "r_ankle", "l_toe", "r_toe", "l_knee", "r_knee"):
        assert fig.joint(joint)[:, 2].min() >= 0.0
    for j, side in enumerate(("l_", "r_")):  # a planted foot stands on the floor
        ankle_z = fig.joint(side + "ankle")[fig.foot_planted[:, j], 2]
        np.testing.assert_allclose(ankle_z, fig.body.ankle_height_m)
    head = fig.joint("head")[:, 2]
    assert (head > fig.joint("l_shoulder")[:, 2] + 0.1).all()
    assert (head > fig.joint("r_shoulder")[:, 2] + 0.1).all()


def test_the_pelvis_moves_at_the_context_speed_during_the_approach(case: tuple) -> None:
    traj, fig = case
    speed = traj.meta["person"]["speed_m_per_s"]
    approach = _approach(traj)
    assert approach.sum() >= 5
    pelvis_speed = fig.pelvis_speed_m_per_s[approach]
    assert np.median(pelvis_speed) == pytest.approx(speed, rel=0.02)
    # frame by frame until the robot starts to move the bottle to meet the hand
    straight = approach & _before_tracking(traj)
    np.testing.assert_allclose(fig.pelvis_speed_m_per_s[straight], speed, rtol=0.05)


def test_the_torso_faces_the_walking_direction_while_walking(case: tuple) -> None:
    traj, fig = case
    times = fig.time_s
    velocity = np.gradient(fig.pelvis_pos_world[:, :2], times, axis=0)
    walking_dir = np.arctan2(velocity[:, 1], velocity[:, 0])
    off = np.abs((walking_dir - fig.facing_rad + math.pi) % (2 * math.pi) - math.pi)
    approach = _approach(traj)
    straight = approach & _before_tracking(traj)
    assert np.degrees(off[straight]).max() < 5.0
    assert np.degrees(off[approach]).max() < 10.0
    if traj.meta["person"]["dynamic"]:  # walking on, once the turn is over
        turn_rate = np.abs(np.gradient(np.unwrap(fig.facing_rad), times))
        after = times > traj.meta["events"]["first_contact_s"]
        settled = after & (turn_rate < 0.2) & (fig.pelvis_speed_m_per_s > 0.3)
        if settled.any():
            assert np.degrees(off[settled]).max() < 20.0


@pytest.mark.parametrize("context,seed", [c for c in CASES if c[0] < taker.DYNAMIC_SPEED_M_PER_S])
def test_a_static_taker_stands_still_while_reaching(context: float, seed: int) -> None:
    traj, fig = _trial(context, seed)
    times = fig.time_s
    hand = _hand(traj)
    contact = traj.meta["events"]["first_contact_s"]
    at_contact = hand[np.searchsorted(times, contact - 1e-9)]
    to_contact = np.linalg.norm(hand[:, :2] - at_contact[:2], axis=1)
    reach = (times <= contact) & (to_contact <= traj.meta["person"]["reach_distance_m"])
    assert reach.sum() >= 3
    assert fig.foot_planted[reach].all()
    for joint in ("l_ankle", "r_ankle", "l_toe", "r_toe"):
        still = fig.joint(joint)[reach]
        assert np.abs(still - still[0]).max() == 0.0
    assert fig.pelvis_speed_m_per_s[reach].max() < 0.02
    # ... facing the bottle, which the hand is reaching for.
    bottle = traj.arrays["body_pos_world"][:, traj.body_names.index("bottle")]
    k = int(np.flatnonzero(reach)[-1])
    to_bottle = bottle[k, :2] - fig.pelvis_pos_world[k, :2]
    off = abs(
        (math.atan2(to_bottle[1], to_bottle[0]) - fig.facing_rad[k] + math.pi) % (2 * math.pi)
        - math.pi
    )
    assert math.degrees(off) < 35.0


@pytest.mark.parametrize("context,seed", [(0.2, 0), (0.4, 2), (0.9, 3), (1.2, 4), (1.6, 5)])
def test_steps_are_as_long_as_the_walk_ratio_gives_for_the_speed(context: float, seed: int) -> None:
    """Footfalls on the walk up are a step length L = √(WR·v) apart (±15 %)."""
    traj, fig = _trial(context, seed)
    times = fig.time_s
    contact = traj.meta["events"]["first_contact_s"]
    # A foot lands where its hip will be at mid-stance, (STANCE_FRACTION / 2) of a stride
    # later: only landings whose mid-stance comes before the body slows down count.
    to_mid_stance_s = figure.STANCE_FRACTION / figure.step_rate_hz(context)
    slows = times[np.flatnonzero(_approach(traj))[-1]]
    walk_up = (times > 0.3) & (times + to_mid_stance_s < slows)
    landings = []
    for j, side in enumerate(("l_", "r_")):
        for first, _ in _planted_runs(fig.foot_planted[:, j]):
            if first > 0 and walk_up[first]:
                landings.append((first, fig.joint(side + "ankle")[first, :2]))
    landings.sort(key=lambda x: x[0])
    gaps = []
    for (_, p0), (k1, p1) in itertools.pairwise(landings):
        forward = np.array([math.cos(fig.facing_rad[k1]), math.sin(fig.facing_rad[k1])])
        gaps.append(float((p1 - p0) @ forward))
    # Each swing carries a foot a stride, two steps, forward.
    for j, side in enumerate(("l_", "r_")):
        ankle = fig.joint(side + "ankle")
        for first, last in _planted_runs(~fig.foot_planted[:, j]):
            land = min(last + 1, len(times) - 1)
            if first > 0 and walk_up[land]:
                gaps.append(float(np.linalg.norm(ankle[land, :2] - ankle[first - 1, :2])) / 2)
    if gaps:
        assert np.mean(gaps) == pytest.approx(figure.step_length_m(context), rel=0.15)
    # ... and each foot lifts once a stride, 2 / step rate (a walk of 2 m at 1.6 m/s holds
    # too few footfalls to measure a step length, but a stride period).
    periods = []
    for j in range(2):
        lifts = [
            first
            for first, _ in _planted_runs(~fig.foot_planted[:, j])
            if first > 0 and times[first] < contact
        ]
        periods += list(np.diff(times[lifts]))
    if periods:
        assert np.mean(periods) == pytest.approx(2.0 / figure.step_rate_hz(context), rel=0.1)
    assert len(gaps) + len(periods) >= 1


def test_the_left_arm_swings_against_the_right_leg() -> None:
    traj, fig = _trial(0.9, 3)
    approach = _approach(traj)
    forward = np.column_stack([np.cos(fig.facing_rad), np.sin(fig.facing_rad)])
    hand_ahead = np.sum(
        (fig.joint("l_hand")[:, :2] - fig.pelvis_pos_world[:, :2]) * forward, axis=1
    )
    right_foot_ahead = np.sum(
        (fig.joint("r_ankle")[:, :2] - fig.joint("l_ankle")[:, :2]) * forward, axis=1
    )
    r = np.corrcoef(hand_ahead[approach], right_foot_ahead[approach])[0, 1]
    assert r > 0.9


def test_walk_ratio_relation() -> None:
    """Step length × step rate is the speed, and their ratio the walk ratio (SI)."""
    for v in (0.1, 0.5, 1.3):
        assert figure.step_length_m(v) * figure.step_rate_hz(v) == pytest.approx(v)
        assert figure.step_length_m(v) / figure.step_rate_hz(v) == pytest.approx(0.0065 * 60.0)
    # A brisk 1.3 m/s: about 0.71 m steps at 110 steps/min, as people walk.
    assert figure.step_length_m(1.3) == pytest.approx(0.71, abs=0.01)
    assert figure.step_rate_hz(1.3) * 60 == pytest.approx(110, abs=2)


def test_two_link_ik_reaches_and_bends_towards_the_pole() -> None:
    root = np.zeros((1, 3))
    target = np.array([[0.5, 0.0, 0.0]])
    mid = figure.two_link_ik(root, target, 0.3, 0.3, np.array([[0.0, 0.0, -1.0]]))
    assert np.linalg.norm(mid - root) == pytest.approx(0.3)
    assert np.linalg.norm(target - mid) == pytest.approx(0.3)
    assert mid[0, 2] < 0.0 and mid[0, 1] == pytest.approx(0.0)


def test_the_figure_is_a_pure_function_of_the_trajectory() -> None:
    traj, fig = _trial(0.2, 0)
    again = figure.figure_frames(traj)
    np.testing.assert_array_equal(again.joint_pos_world, fig.joint_pos_world)
    np.testing.assert_array_equal(again.foot_planted, fig.foot_planted)


@pytest.mark.parametrize("context,seed", [(0.2, 0), (0.9, 3)])
def test_a_trial_without_contact_still_gets_a_whole_figure(context: float, seed: int) -> None:
    """Without a first contact the stop aims at the hand's closest approach to the bottle."""
    traj, _ = _trial(context, seed)
    events = {**traj.meta["events"], "first_contact_s": None, "release_s": None}
    blind = Trajectory(arrays=traj.arrays, meta={**traj.meta, "events": events})
    fig = figure.figure_frames(blind)
    np.testing.assert_array_equal(fig.joint("r_hand"), _hand(traj))
    reach = np.linalg.norm(fig.joint("r_shoulder") - fig.joint("r_hand"), axis=1)
    assert reach.max() <= fig.body.arm_length_m
    for j, side in enumerate(("l_", "r_")):
        ankle = fig.joint(side + "ankle")
        for first, last in _planted_runs(fig.foot_planted[:, j]):
            assert np.abs(ankle[first : last + 1] - ankle[first]).max() == 0.0
