"""How a replay's nodes are moved frame by frame: only the poses that changed, sent past
viser's setter where that gives the setter's very recording (sim/replay_scene.py places
the nodes; sim/replay_figure.py draws the person).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt
import viser
from viser import _messages as viser_messages

Vec = npt.NDArray[np.float64]


def _set_position(node: viser.SceneNodeHandle, position: tuple[float, ...]) -> None:
    """viser's public position setter (it skips a pose allclose to the node's)."""
    node.position = cast(tuple[float, float, float], position)


def _set_wxyz(node: viser.SceneNodeHandle, wxyz: tuple[float, ...]) -> None:
    """viser's public orientation setter (it skips a pose allclose to the node's)."""
    node.wxyz = cast(tuple[float, float, float, float], wxyz)


def _send_position(node: viser.SceneNodeHandle, position: tuple[float, ...]) -> None:
    """viser's position setter without its `np.allclose` check against the node's pose.

    viser 1.1's setter (viser/_scene_handles.py, `_set_pose_vector`) casts the value, skips
    it when allclose to the node's, stores it and queues a SetPositionMessage through the
    scene's `_queue_scene_message`; this does the last two. Private API, pinned by
    pyproject.toml's viser bound; tests/sim/test_trajectory_and_replay.py
    (test_a_replay_is_the_one_viser_s_public_setters_make) checks that recordings stay byte
    for byte those of the public setters.
    """
    impl = node._impl
    impl.position[:] = position
    impl.api._queue_scene_message(
        viser_messages.SetPositionMessage(impl.name, cast(tuple[float, float, float], position))
    )


def _send_wxyz(node: viser.SceneNodeHandle, wxyz: tuple[float, ...]) -> None:
    """viser's orientation setter without its allclose check (see :func:`_send_position`)."""
    impl = node._impl
    impl.wxyz[:] = wxyz
    impl.api._queue_scene_message(
        viser_messages.SetOrientationMessage(
            impl.name, cast(tuple[float, float, float, float], wxyz)
        )
    )


# Below this size (m) a change of a pose rounded to 1e-4 is never within np.allclose's
# tolerance (atol 1e-8 + rtol 1e-5 · |value| < 1e-4 for |value| < 9.999): a track whose
# poses all stay under it may send past viser's check, any other goes through the setters.
DIRECT_SEND_MAX = 9.0


@dataclass
class _PoseTrack:
    """Scene nodes' per-frame poses, rounded, so that a frame sends only the poses that
    changed since the frame shown before.

    viser compares each pose it is given with the node's own (`np.allclose`, rtol 1e-5,
    atol 1e-8) and sends nothing for an equal one; that check and the setter's casting were
    most of a replay's build (cProfile, 2026-12-18). The first frame goes through the public
    setters, which skip what equals a new node's default pose. After it, a pose is sent only
    when it differs exactly from the frame shown before; rounded to 1e-3 or 1e-4 and under
    DIRECT_SEND_MAX in size (metres, quaternion components), any such change is beyond
    allclose's tolerance, so it is sent straight (:func:`_send_position`) and the recording
    stays byte for byte the one the setters make. A track with a larger pose keeps the
    setters throughout."""

    nodes: list[viser.SceneNodeHandle]
    position: Vec  # (n_frames, n_nodes, 3)
    wxyz: Vec  # (n_frames, n_turning, 4) for the first n_turning nodes
    shown_frame: int | None = None  # the frame whose poses the nodes hold
    # each node's position then its orientation (the bodies' order), or every position
    # and then every orientation (the figure's): the recording's message order
    node_by_node: bool = False

    def __post_init__(self) -> None:
        self.direct = bool(np.abs(self.position).max(initial=0.0) < DIRECT_SEND_MAX)

    def show(self, frame: int) -> None:
        """Give the nodes frame `frame`'s poses, those that changed only."""
        if self.shown_frame == frame:
            return
        n_turning = self.wxyz.shape[1]
        send_position, send_wxyz = _set_position, _set_wxyz
        if self.shown_frame is None:
            moved = np.ones(len(self.nodes), dtype=bool)
            turned = np.ones(n_turning, dtype=bool)
        else:
            moved = np.any(self.position[frame] != self.position[self.shown_frame], axis=1)
            turned = np.any(self.wxyz[frame] != self.wxyz[self.shown_frame], axis=1)
            if self.direct:
                send_position, send_wxyz = _send_position, _send_wxyz
        positions = self.position[frame].tolist()
        quats = self.wxyz[frame].tolist()
        if self.node_by_node:
            for i, node in enumerate(self.nodes):
                if moved[i]:
                    send_position(node, tuple(positions[i]))
                if i < n_turning and turned[i]:
                    send_wxyz(node, tuple(quats[i]))
        else:
            for i in np.flatnonzero(moved).tolist():
                send_position(self.nodes[i], tuple(positions[i]))
            for i in np.flatnonzero(turned).tolist():
                send_wxyz(self.nodes[i], tuple(quats[i]))
        self.shown_frame = frame


@dataclass
class _BatchTrack:
    """One batched mesh's per-frame instance poses (rounded), sent as one message each
    when any instance changed since the frame shown before."""

    handle: viser.BatchedMeshHandle
    position: Vec  # (n_frames, n_instances, 3)
    wxyz: Vec | None  # (n_frames, n_instances, 4), or None for instances that never turn
    shown_frame: int | None = None

    def show(self, frame: int) -> None:
        if self.shown_frame == frame:
            return
        last = self.shown_frame
        if last is None or np.any(self.position[frame] != self.position[last]):
            self.handle.batched_positions = self.position[frame].astype(np.float32)
        if self.wxyz is not None and (last is None or np.any(self.wxyz[frame] != self.wxyz[last])):
            self.handle.batched_wxyzs = self.wxyz[frame].astype(np.float32)
        self.shown_frame = frame
