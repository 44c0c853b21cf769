import json
from pathlib import Path

import msgspec
import numpy as np
import pytest
import zstandard

from sim import figure, replay, replay_camera, replay_clock, trajectory
from sim.params import INITIAL_MEAN
from tests.sim.conftest import cached_trial


@pytest.fixture(scope="module")
def pair() -> tuple[trajectory.Trajectory, trajectory.Trajectory]:
    return (
        cached_trial(0.2, tuple(INITIAL_MEAN), 0).trajectory,
        cached_trial(0.5, tuple(INITIAL_MEAN), 1).trajectory,
    )


def test_save_load_round_trip_with_sidecar(tmp_path: Path, pair: tuple) -> None:
    traj = pair[0]
    npz, side = traj.save(tmp_path)
    meta = json.loads(side.read_text())
    for key in (
        "context_m_per_s",
        "params",
        "seed",
        "versions",
        "metrics",
        "array_shapes",
        "body_names",
        "events",
        "context_estimated_m_per_s",
    ):
        assert key in meta
    assert meta["array_shapes"]["body_pos_world"] == list(traj.arrays["body_pos_world"].shape)
    loaded = trajectory.load(npz)
    for name in trajectory.ARRAY_NAMES:
        np.testing.assert_array_equal(loaded.arrays[name], traj.arrays[name])
    assert loaded.npz_bytes() == traj.npz_bytes()
    # what a worker sends back reads as the files do
    sent = trajectory.from_bytes(traj.npz_bytes(), traj.sidecar_bytes())
    assert sent.npz_bytes() == traj.npz_bytes() and sent.meta == loaded.meta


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
        arrays["step_time_s"] < traj.meta["events"]["release_s"]
    )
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
        assert side + b"contact_halo" in both and side + b"release_halo" in both
        for part in (b"figure/torso", b"figure/limbs", b"figure/joints"):
            assert both.count(side + part) >= 2  # the person is drawn, and walks
    # No text in the scene: the page draws the A/B badges and the event timeline.
    assert b"LabelMessage" not in one and b"LabelMessage" not in both
    assert b"/a/label" not in both


def test_a_pose_track_sends_a_frame_s_changed_poses_only_and_ends_on_the_frame() -> None:
    """Frames A, A, B, A on real viser nodes: A's poses but the one equal to a new node's
    default (the public setters' skip), nothing, B's changed poses, A's again; each node
    ends holding the shown frame's pose; node by node, a node's position comes before its
    turn. (The recorder's message list is read from viser's serializer.)"""
    from sim.replay import _recording_server
    from sim.replay_tracks import _PoseTrack

    a_pos = np.array([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])  # node 1 starts at viser's default
    b_pos = np.array([[0.1, 0.0, 0.0], [1.0, 0.0, 0.0]])
    a_turn, b_turn = np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([[0.0, 1.0, 0.0, 0.0]])
    with _recording_server() as server:
        nodes = [server.scene.add_frame(f"/n{k}", show_axes=False) for k in range(2)]
        serializer = server.get_scene_serializer()
        track = _PoseTrack(
            nodes=nodes,
            position=np.stack([a_pos, a_pos, b_pos, a_pos]),
            wxyz=np.stack([a_turn, a_turn, b_turn, a_turn]),  # node 0 turns, node 1 does not
            node_by_node=True,
        )
        sent = []
        for frame in range(4):
            before = len(serializer._messages)
            track.show(frame)
            sent.append([(m["name"], m["type"]) for _, m in serializer._messages[before:]])
            for k, node in enumerate(nodes):
                assert tuple(node.position) == tuple(track.position[frame, k])
            assert tuple(nodes[0].wxyz) == tuple(track.wxyz[frame, 0])
    pos, turn = "SetPositionMessage", "SetOrientationMessage"
    assert sent == [
        [("/n0", pos), ("/n0", turn)],
        [],
        [("/n0", turn), ("/n1", pos)],
        [("/n0", turn), ("/n1", pos)],
    ]


def test_a_replay_is_the_one_viser_s_public_setters_make() -> None:
    """The pose track sends poses past viser's setters (sim/replay_tracks.py
    `_send_position`); with every pose through the public setters instead, a single and a
    pair replay come out byte for byte the same."""
    from sim import replay_tracks

    trajectories = [
        cached_trial(c, tuple(INITIAL_MEAN), seed).trajectory for c, seed in ((0.5, 0), (0.2, 1))
    ]
    direct = (replay.single_replay(trajectories[0]), replay.pair_replay(*trajectories))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(replay_tracks, "_send_position", replay_tracks._set_position)
        patch.setattr(replay_tracks, "_send_wxyz", replay_tracks._set_wxyz)
        public = (replay.single_replay(trajectories[0]), replay.pair_replay(*trajectories))
    assert direct == public


def test_a_replay_is_bit_reproducible(pair: tuple) -> None:
    assert replay.single_replay(pair[0]) == replay.single_replay(pair[0])


def test_recording_a_replay_prints_nothing(pair: tuple, capfd: pytest.CaptureFixture) -> None:
    capfd.readouterr()
    replay.single_replay(pair[1])
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")


def test_replay_starts_shortly_before_the_reach(pair: tuple) -> None:
    traj = pair[0]
    start = replay_clock._replay_start(traj)
    assert start == pytest.approx(traj.meta["events"]["reach_start_s"] - replay.LEAD_IN_S)


# -- the view ------------------------------------------------------------------------------

VIEW_CASES = [(0.2, 0), (0.4, 2), (0.9, 3), (1.2, 4), (0.1, 3), (1.6, 5)]


def _traj(context: float, seed: int) -> trajectory.Trajectory:
    return cached_trial(context, tuple(INITIAL_MEAN), seed).trajectory


def test_replay_view_times_are_on_the_recordings_clock(pair: tuple) -> None:
    view = replay.replay_view(list(pair))
    json.dumps(view)  # JSON-able as it is
    fps = pair[0].meta["record_fps"]
    lengths = [float(t.arrays["frame_time_s"][-1]) - replay_clock._replay_start(t) for t in pair]
    assert view["duration_s"] == pytest.approx(np.floor(max(lengths) * fps + 1e-9) / fps + 1 / fps)
    watch = []
    for traj, trial, sign in zip(pair, view["trials"], (-1, 1), strict=True):
        start = replay_clock._replay_start(traj)
        assert trial["start_s"] == start
        np.testing.assert_allclose(
            trial["offset_world"], sign * replay.PAIR_OFFSET_M * replay.VIEW_RIGHT_WORLD
        )
        events = traj.meta["events"]
        assert trial["events_s"]["reach_start"] == pytest.approx(
            min(replay.LEAD_IN_S, events["reach_start_s"])
        )
        assert trial["events_s"]["first_contact"] == pytest.approx(
            events["first_contact_s"] - start
        )
        assert trial["events_s"]["release"] == pytest.approx(events["release_s"] - start)
        assert trial["events_s"]["drop"] is None and trial["events_s"]["gave_up"] is None
        watch.append(events["release_s"] - start + 0.3)
    assert view["watch_until_s"] == pytest.approx(max(watch))
    assert view["watch_until_s"] <= view["duration_s"]


def test_replay_view_fov_is_vertical_in_radians_for_the_url() -> None:
    view = replay.replay_view([_traj(0.2, 0)])
    camera = view["camera"]
    assert 0.2 < camera["fov_rad"] < 1.2  # viser's initialCameraFov is in radians
    assert camera["fov_deg"] == pytest.approx(np.degrees(camera["fov_rad"]))
    assert camera["up"] == [0.0, 0.0, 1.0]


def test_project_to_view_is_a_pinhole_camera() -> None:
    # From +x looking back at the origin, z up: +y is to the right (three.js's lookAt).
    camera = {
        "position": [3.0, 0.0, 1.0],
        "look_at": [0.0, 0.0, 1.0],
        "up": [0, 0, 1],
        "fov_rad": np.radians(60.0),
    }
    tan = np.tan(np.radians(30.0))
    ndc = replay.project_to_view(
        [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0 + 3 * tan], [0.0, 3 * tan * 2.0, 1.0], [4.0, 0.0, 1.0]],
        camera,
        2.0,
    )
    np.testing.assert_allclose(ndc[:3], [[0, 0], [0, 1], [1, 0]], atol=1e-12)
    assert np.isnan(ndc[3]).all()  # behind the camera


def _figure_at_contact(traj: trajectory.Trajectory, offset: np.ndarray) -> np.ndarray:
    fig = figure.figure_frames(traj)
    k = replay_camera._frame_at_contact(traj)
    head_top = fig.joint("head")[k] + [0.0, 0.0, fig.body.head_radius_m]
    return np.vstack([fig.joint_pos_world[k], head_top]) + offset


def _visible_height(ndc: np.ndarray) -> float:
    y = np.clip(ndc[:, 1], -1.0, 1.0)
    return float(y.max() - y.min()) / 2.0


@pytest.mark.parametrize("context,seed", VIEW_CASES)
def test_a_single_view_frames_the_handover_at_first_contact(context: float, seed: int) -> None:
    traj = _traj(context, seed)
    view = replay.replay_view([traj])
    camera = view["camera"]
    k = replay_camera._frame_at_contact(traj)
    fig = figure.figure_frames(traj)
    names = traj.body_names
    must_see = [traj.arrays["body_pos_world"][k, names.index(n)] for n in ("bottle", "hand_palm")]
    must_see += [fig.joint(j)[k] for j in ("head", "l_shoulder", "r_shoulder", "r_hand")]
    ndc = replay.project_to_view(np.array(must_see), camera, view["aspect"])
    assert (np.abs(ndc) < 1.0).all(), ndc
    # The person's upper body and the arm fill most of the view ...
    points = replay.handover_points_world(traj, fig, np.zeros(3))
    spread = replay.project_to_view(points, camera, view["aspect"])
    assert np.ptp(spread[:, 0]) > 1.4 or np.ptp(spread[:, 1]) > 1.4
    # ... and the figure spans well over a third of the view's height.
    assert (
        _visible_height(
            replay.project_to_view(_figure_at_contact(traj, np.zeros(3)), camera, view["aspect"])
        )
        > 0.5
    )
    # Seen from the side: the robot's base left of the person (the view's right axis).
    base = replay.project_to_view([traj.meta["robot_base_pos_world"]], camera, 2.0)[0]
    assert base[0] > replay.project_to_view(must_see[2:3], camera, 2.0)[0, 0]


@pytest.mark.parametrize("a,b", [((0.2, 0), (1.0, 1)), ((1.2, 4), (0.4, 2)), ((0.9, 3), (1.6, 5))])
def test_a_pair_view_shows_a_left_and_b_right_each_framed(a: tuple, b: tuple) -> None:
    trajs = [_traj(*a), _traj(*b)]
    view = replay.replay_view(trajs)
    camera, aspect = view["camera"], view["aspect"]
    for traj, trial, half in zip(trajs, view["trials"], (-1, 1), strict=True):
        offset = np.array(trial["offset_world"])
        fig_ndc = replay.project_to_view(_figure_at_contact(traj, offset), camera, aspect)
        robot = (
            traj.arrays["body_pos_world"][replay_camera._frame_at_contact(traj)][
                [i for i, n in enumerate(traj.body_names) if n.startswith("lbr_iiwa")]
            ]
            + offset
        )
        robot_ndc = replay.project_to_view(robot, camera, aspect)
        for ndc in (fig_ndc, robot_ndc):
            assert (np.abs(ndc) <= 1.0).all()
            assert (half * ndc[:, 0] > 0).all()  # A on the left half, B on the right
        assert _visible_height(fig_ndc) >= 1 / 3


def _scene_extent_along_offset(traj: trajectory.Trajectory) -> tuple[float, float]:
    """The arm (all frames) and the figure's whole path during the replay, projected on
    the pair's offset axis (m), before the offset: (lowest, highest)."""
    fig = figure.figure_frames(traj)
    shown = fig.time_s >= replay_clock._replay_start(traj)
    arm = traj.arrays["body_pos_world"][
        :, [i for i, n in enumerate(traj.body_names) if n != "taker_hand"]
    ].reshape(-1, 3)
    person = fig.joint_pos_world[shown].reshape(-1, 3)
    along = np.vstack([arm, person]) @ replay.VIEW_RIGHT_WORLD
    margin = 0.2  # the limbs' and the torso's thickness, the pedestal
    return float(along.min()) - margin, float(along.max()) + margin


def test_the_two_scenes_of_a_pair_never_overlap() -> None:
    """Over static and dynamic people, both headings' signs, 0.1 to 1.6 m/s: A's scene
    (shifted −PAIR_OFFSET_M along the offset axis) ends before B's (+PAIR_OFFSET_M)
    begins, whichever two trials are paired."""
    cases = [
        (0.1, 3),
        (0.2, 0),
        (0.2, 1),
        (0.4, 2),
        (0.45, 5),
        (0.6, 4),
        (0.9, 3),
        (1.0, 1),
        (1.2, 4),
        (1.6, 5),
    ]
    extents = [_scene_extent_along_offset(_traj(*c)) for c in cases]
    headings = {
        np.sign(_traj(*c).meta["person"]["heading_rad"])
        for c in cases
        if _traj(*c).meta["person"]["dynamic"]
    }
    assert headings == {-1.0, 1.0}  # dynamic people from both sides
    highest_a = max(hi for _, hi in extents) - replay.PAIR_OFFSET_M
    lowest_b = min(lo for lo, _ in extents) + replay.PAIR_OFFSET_M
    assert highest_a < lowest_b


def test_replay_view_of_a_trial_that_never_released_watches_it_to_the_end() -> None:
    traj = _traj(0.2, 0)
    events = {**traj.meta["events"], "release_s": None}
    kept = trajectory.Trajectory(arrays=traj.arrays, meta={**traj.meta, "events": events})
    view = replay.replay_view([kept])
    end = float(traj.arrays["frame_time_s"][-1]) - replay_clock._replay_start(traj)
    assert view["trials"][0]["events_s"]["release"] is None
    assert view["watch_until_s"] == pytest.approx(min(end, view["duration_s"]))


def _recorded(recording: bytes) -> dict:
    """The decoded msgpack part of a `.viser` file: durationSeconds, [(time, message)]..."""
    inner = _messages(recording)
    length = int.from_bytes(inner[:8], "little")
    return dict(msgspec.msgpack.decode(inner[8 : 8 + length]))


def test_halos_flash_at_contact_and_release_on_the_views_clock(pair: tuple) -> None:
    traj = pair[0]
    recorded = _recorded(replay.single_replay(traj))
    view = replay.replay_view([traj])
    assert recorded["durationSeconds"] == pytest.approx(view["duration_s"])
    dt = 1.0 / traj.meta["record_fps"]
    for name, event in (("contact_halo", "first_contact"), ("release_halo", "release")):
        shown = [
            (t, m["visible"])
            for t, m in recorded["messages"]
            if m.get("type") == "SetSceneNodeVisibilityMessage" and m["name"] == f"/trial/{name}"
        ]
        on = [t for t, visible in shown if visible]
        off = [t for t, visible in shown if not visible and t > 0]
        assert len(on) == 1 and len(off) == 1
        when = view["trials"][0]["events_s"][event]
        assert when - 1e-9 <= on[0] < when + dt + 1e-9  # from the first frame at the event ...
        assert off[0] - on[0] == pytest.approx(replay.EVENT_HALO_S, abs=dt + 1e-9)  # ~0.3 s


def test_the_phalanges_are_posed_in_the_palm_s_frame_and_land_where_they_were(
    pair: tuple,
) -> None:
    """The replay's node poses (sim/replay_scene.py `_body_poses`): bodies in the world
    frame, shifted; phalanges in the palm's, which, composed with the palm's node pose as
    the client does, puts each where the simulation had it (within the rounding: 0.5 mm,
    0.005 rad); the trajectory itself is left as it was."""
    from scipy.spatial.transform import Rotation

    from sim.replay_scene import PALM, _body_poses

    traj = pair[1]
    before = {k: v.copy() for k, v in traj.arrays.items()}
    offset = np.array([0.3, -1.95, 0.0])
    position, wxyz = _body_poses(traj, offset)
    world_p = traj.arrays["body_pos_world"] + offset
    world_q = Rotation.from_quat(traj.arrays["body_quat_xyzw"].reshape(-1, 4))
    world_q_nodes = world_q.as_quat().reshape(world_p.shape[0], -1, 4)
    palm = traj.body_names.index(PALM)
    to_world = Rotation.from_quat(wxyz[:, palm][:, [1, 2, 3, 0]])
    phalanges = 0
    for i, name in enumerate(traj.body_names):
        truth = Rotation.from_quat(world_q_nodes[:, i])
        if name.startswith("finger_"):
            phalanges += 1
            p = position[:, palm] + to_world.apply(position[:, i])
            q = to_world * Rotation.from_quat(wxyz[:, i][:, [1, 2, 3, 0]])
            # in the palm's frame, not the world's: a phalanx is close to the palm
            assert np.max(np.linalg.norm(position[:, i], axis=1)) < 0.3
        else:
            p = position[:, i]
            q = Rotation.from_quat(wxyz[:, i][:, [1, 2, 3, 0]])
        assert np.max(np.linalg.norm(p - world_p[:, i], axis=1)) < 5e-4, name
        assert np.max((q.inv() * truth).magnitude()) < 5e-3, name
    assert phalanges == 9
    for key, values in before.items():
        assert np.array_equal(traj.arrays[key], values), key
