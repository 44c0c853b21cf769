import json
from pathlib import Path

import numpy as np
import pytest
import zstandard

from sim import replay, trajectory
from sim.params import INITIAL_MEAN
from tests.sim.conftest import cached_trial


@pytest.fixture(scope="module")
def pair() -> tuple[trajectory.Trajectory, trajectory.Trajectory]:
    return (cached_trial(0.2, tuple(INITIAL_MEAN), 0).trajectory,
            cached_trial(1.0, tuple(INITIAL_MEAN), 1).trajectory)


def test_save_load_round_trip_with_sidecar(tmp_path: Path, pair: tuple) -> None:
    traj = pair[0]
    npz, side = traj.save(tmp_path)
    meta = json.loads(side.read_text())
    for key in ("context_m_per_s", "params", "seed", "versions", "metrics", "array_shapes",
                "body_names", "events", "estimated_context_m_per_s"):
        assert key in meta
    assert meta["array_shapes"]["body_pos_world"] == list(traj.arrays["body_pos_world"].shape)
    loaded = trajectory.load(npz)
    for name in trajectory.ARRAY_NAMES:
        np.testing.assert_array_equal(loaded.arrays[name], traj.arrays[name])
    assert loaded.npz_bytes() == traj.npz_bytes()


def test_recording_rates(pair: tuple) -> None:
    traj = pair[0]
    frames = traj.arrays["frame_time_s"]
    steps = traj.arrays["step_time_s"]
    assert np.allclose(np.diff(frames), 1 / 30)
    assert np.allclose(np.diff(steps), 1 / 240)
    n_bodies = len(traj.body_names)
    assert traj.arrays["body_pos_world"].shape == (len(frames), n_bodies, 3)
    quat_norms = np.linalg.norm(traj.arrays["body_quat_xyzw"], axis=2)
    np.testing.assert_allclose(quat_norms, 1.0, atol=1e-6)


def test_quaternion_order_is_converted_once() -> None:
    assert replay.wxyz_from_xyzw([0.1, 0.2, 0.3, 0.9]) == (0.9, 0.1, 0.2, 0.3)


def test_force_arrow_is_the_persons_force_on_the_bottle(pair: tuple) -> None:
    traj = pair[0]
    force = replay.human_force_on_bottle_world(traj)
    arrays = traj.arrays
    holding = arrays["step_time_s"] < 1.0
    assert np.median(np.linalg.norm(force[holding], axis=1)) < 1.0  # nobody touches it
    during = (arrays["step_time_s"] > traj.meta["events"]["first_contact_s"]) & (
        arrays["step_time_s"] < traj.meta["events"]["release_s"])
    # While both hold it, the person pulls back towards themselves (+x) in a static handover.
    assert np.median(force[during][:, 0]) > 2.0


def _messages(recording: bytes) -> bytes:
    """The msgpack stream inside a `.viser` file (an 8-byte length, then one zstd frame)."""
    return zstandard.ZstdDecompressor().stream_reader(recording[8:]).read()


def test_single_and_pair_replays_are_viser_recordings(pair: tuple) -> None:
    one = _messages(replay.single_replay(pair[0]))
    both = _messages(replay.pair_replay(*pair))
    assert b"/trial/lbr_iiwa_link_4" in one
    for side in (b"/a/", b"/b/"):
        assert both.count(side + b"lbr_iiwa_link_4") >= 2  # added, then moved frame by frame
        assert side + b"force" in both
        assert side + b"contact_marker" in both and side + b"release_marker" in both
        assert side + b"label" in both
    assert b"/a/label" not in one


def test_replay_starts_shortly_before_the_reach(pair: tuple) -> None:
    traj = pair[0]
    start = replay._replay_start(traj)
    assert start == pytest.approx(traj.meta["events"]["reach_start_s"] - replay.LEAD_IN_S)
