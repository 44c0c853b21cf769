"""The server's trials on a real Ray cluster (issue 17, item 2): a `ray start` head of 2 CPUs
on loopback that the module starts and stops, and real `handover serve` processes with
`HANDOVER_RAY_ADDRESS` set. Trials and pair replays run as Ray tasks and come back as
bytes; the outcomes are the local pool's; a server killed while its Ray tasks run, and a
Ray worker killed mid-trial, leave every trial stored exactly once."""

from __future__ import annotations

import datetime as dt
import os
import re
import signal
import sqlite3
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from bench.live_server import ADMIN, LiveServer
from tests.ray_head import (
    LOOPBACK,
    RayHead,
    listening_addresses,
    process_titles,
    process_tree,
)

N_TRIALS = 6
CONFIG = {
    "n_initial_trials": N_TRIALS,
    "batch_size": 2,
    "max_trials": N_TRIALS,
    "watch_gate": False,
    "seed": 11,
}
STORED = re.compile(r"trial (\d+) stored")


@pytest.fixture(scope="module")
def ray_head(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RayHead]:
    head = RayHead(tmp_path_factory.mktemp("ray-head") / "ray.log")
    try:
        head.start()
        yield head
    finally:
        head.stop()


def _server(root: Path, head: RayHead, **settings: str) -> LiveServer:
    return LiveServer(root, settings={"RAY_ADDRESS": head.address, **settings})


def _create(client: httpx.Client, url: str, n_trials: int = N_TRIALS) -> dict[str, Any]:
    config = {**CONFIG, "n_initial_trials": n_trials, "max_trials": n_trials}
    response = client.post(
        f"{url}/api/sessions", headers=ADMIN, json={"name": "on ray", "config": config}
    )
    assert response.status_code == 201, response.text
    return dict(response.json())


def _wait_done(
    client: httpx.Client, url: str, sid: int, n_trials: int = N_TRIALS, timeout_s: float = 180
) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        counts = client.get(f"{url}/api/sessions/{sid}", headers=ADMIN).json()["trial_counts"]
        if counts["done"] + counts["failed"] == n_trials:
            assert counts["failed"] == 0, counts
            return
        time.sleep(0.3)
    raise AssertionError(f"the trials did not finish: {counts}")


def _trials(client: httpx.Client, url: str, sid: int) -> list[dict[str, Any]]:
    exported = client.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN).json()
    return sorted(exported["trials"], key=lambda t: t["index_in_session"])


def _stored_counts(server: LiveServer) -> Counter[int]:
    return Counter(int(m) for m in STORED.findall((server.root / "server.log").read_text()))


def test_trials_and_pair_replays_run_on_ray_with_the_local_pools_outcomes(
    ray_head: RayHead, tmp_path: Path
) -> None:
    outcomes = []
    shared = tmp_path / "shared"  # a storage URL: a folder other machines could mount
    on_ray = {"RAY_ADDRESS": ray_head.address, "STORAGE_URL": f"file://{shared}"}
    for name, settings in (("ray", on_ray), ("local", {})):
        root = tmp_path / name
        root.mkdir()
        server = LiveServer(root, settings=settings)
        try:
            server.start()
            with httpx.Client(timeout=60) as c:
                session = _create(c, server.url)
                sid = session["id"]
                _wait_done(c, server.url, sid)
                trials = _trials(c, server.url, sid)
                outcomes.append([(t["params"], t["metrics"]) for t in trials])
                if name == "ray":
                    # the files came back as bytes and were stored by the server
                    for t in trials:
                        replay = c.get(
                            f"{server.url}/api/trials/{t['id']}/replay.viser", headers=ADMIN
                        )
                        assert replay.status_code == 200 and len(replay.content) > 1000
                    # a pair replay, built as a Ray task, for a rater's comparison
                    token = c.post(
                        f"{server.url}/api/sessions/{sid}/raters",
                        json={"name": "ann", "join_code": session["join_code"]},
                    ).json()["token"]
                    rater = {"Authorization": f"Bearer {token}"}
                    first = c.get(f"{server.url}/api/sessions/{sid}/next", headers=rater).json()
                    c.post(
                        f"{server.url}/api/trials/{first['trial']['id']}/scores",
                        headers=rater,
                        json={"score": 6, "client_id": "s1"},
                    ).raise_for_status()
                    task = c.get(f"{server.url}/api/sessions/{sid}/next", headers=rater).json()
                    assert task["kind"] == "compare", task
                    pair = c.get(f"{server.url}{task['replay_url']}")
                    assert pair.status_code == 200 and len(pair.content) > 1000
                    assert _stored_counts(server) == Counter(t["id"] for t in trials)
                    # at the storage URL, whole, and none in the data folder
                    assert list(shared.rglob("*.part")) == []
                    assert len(list(shared.glob("sessions/*/trials/*/replay.viser"))) == N_TRIALS
                    assert len(list(shared.glob("pairs/*.viser"))) == 1
                    assert not (root / "data" / "sessions").exists()
        finally:
            server.stop()
    on_ray, local = outcomes
    assert on_ray == local  # same seeds, same bytes: the engine changes nothing


def test_ray_binds_loopback_only(ray_head: RayHead, tmp_path: Path) -> None:
    """The test's head (started as the docs say, with LOOPBACK_ENV), a server joining it,
    and a server with a local Ray of its own: every socket of theirs listens on loopback."""
    joined = _server(tmp_path / "joined", head=ray_head)
    own = LiveServer(tmp_path / "own", settings={"RAY_ADDRESS": "local"})
    try:
        for server in (joined, own):
            server.root.mkdir()
            server.start()
            with httpx.Client(timeout=60) as c:  # a trial: the Ray has started its workers
                _wait_done(c, server.url, _create(c, server.url, n_trials=2)["id"], 2)
        assert server.process is not None
        for pids in (
            ray_head.pids(),
            process_tree(joined.process.pid),
            process_tree(own.process.pid),
        ):
            listening = listening_addresses(pids)
            assert listening  # each listens somewhere
            assert set(listening) <= LOOPBACK, listening
        # the server's own Ray is its own: raylet and GCS among its descendants
        titles = " ".join(process_titles(process_tree(own.process.pid)).values())
        assert "raylet" in titles and "gcs_server" in titles
    finally:
        joined.stop()
        own.stop()


def _running_trials(client: httpx.Client, url: str, sid: int) -> int:
    return int(
        client.get(f"{url}/api/sessions/{sid}", headers=ADMIN).json()["trial_counts"]["running"]
    )


def test_a_server_killed_while_its_ray_tasks_run_stores_each_trial_once(
    ray_head: RayHead, tmp_path: Path
) -> None:
    server = _server(tmp_path, ray_head, TRIAL_LEASE_S="3")
    try:
        server.start()
        with httpx.Client(timeout=60) as c:
            sid = _create(c, server.url)["id"]
            deadline = time.monotonic() + 60
            while _running_trials(c, server.url, sid) == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert _running_trials(c, server.url, sid) > 0
            server.kill()  # its Ray tasks are running: they die with their driver
            server.start()
            _wait_done(c, server.url, sid)
            trials = _trials(c, server.url, sid)
        # none lost, none stored twice across both servers (a kill between a store's
        # commit and its log line can leave one unlogged); the killed ones ran again
        assert {t["state"] for t in trials} == {"done"}
        assert max(_stored_counts(server).values()) == 1
        assert max(t["attempts"] for t in trials) == 2
    finally:
        server.stop()


def _ray_workers_running(head: RayHead, task: str) -> list[int]:
    return [pid for pid, title in process_titles(head.pids()).items() if title == f"ray::{task}"]


def test_a_ray_worker_killed_mid_trial_is_run_again_once_and_stored_once(
    ray_head: RayHead, tmp_path: Path
) -> None:
    server = _server(tmp_path, ray_head)
    try:
        server.start()
        with httpx.Client(timeout=60) as c:
            sid = _create(c, server.url)["id"]
            deadline = time.monotonic() + 60
            killed: list[int] = []
            seen: dict[int, float] = {}  # worker -> when first seen running a trial
            while not killed and time.monotonic() < deadline:
                now = time.monotonic()
                for pid in _ray_workers_running(ray_head, "run_job"):
                    # mid-trial: running for 0.15 s of a trial's 0.5-0.9 s
                    if now - seen.setdefault(pid, now) >= 0.15:
                        os.kill(pid, signal.SIGKILL)
                        killed.append(pid)
                        break
                time.sleep(0.02)
            assert killed, "no Ray worker was seen running a trial"
            _wait_done(c, server.url, sid)
            trials = _trials(c, server.url, sid)
        again = [t for t in trials if t["attempts"] == 2]
        assert len(again) == 1  # the killed worker's trial, and only it, ran twice
        assert all(t["attempts"] == 1 for t in trials if t not in again)
        assert _stored_counts(server) == Counter(t["id"] for t in trials)
        log = (tmp_path / "server.log").read_text()
        assert f"trial {again[0]['id']}: InfrastructureError: the Ray task run_job was lost" in log
    finally:
        server.stop()


def test_a_lease_shorter_than_a_trial_is_renewed_so_no_trial_runs_twice(tmp_path: Path) -> None:
    """A 1 s lease, renewed every 0.33 s, and trials of 1.3-3 s in the local pool (the
    simulation and its replay): no trial's lease lapses while it runs, so each runs once."""
    server = LiveServer(tmp_path, settings={"TRIAL_LEASE_S": "1"})
    try:
        server.start()
        with httpx.Client(timeout=60) as c:
            sid = _create(c, server.url, n_trials=4)["id"]
            _wait_done(c, server.url, sid, 4)
            trials = _trials(c, server.url, sid)
    finally:
        server.stop()
    longest = max(_seconds(t["finished_at"]) - _seconds(t["started_at"]) for t in trials)
    assert longest > 1.0  # some trial ran past its first lease: only renewal kept it
    assert [t["attempts"] for t in trials] == [1, 1, 1, 1]
    assert "leases lapsed" not in (tmp_path / "server.log").read_text()


def _seconds(timestamp: str) -> float:
    return dt.datetime.fromisoformat(timestamp).timestamp()


def test_a_restart_waits_out_a_live_lease_of_another_server(tmp_path: Path) -> None:
    """A trial running under another server's live lease (as a server on another machine
    leaves it) is not run again until that lease lapses; then it runs once."""
    server = LiveServer(tmp_path, settings={"TRIAL_LEASE_S": "3"})
    try:
        server.start()
        with httpx.Client(timeout=60) as c:
            sid = _create(c, server.url, n_trials=3)["id"]
            _wait_done(c, server.url, sid, 3)
        server.stop()  # a clean stop: nothing left running
        first = _trials_in_db(server)[0]
        lapses = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=20)
        with sqlite3.connect(server.root / "h.db") as db:  # as the other server left it
            db.execute(
                "UPDATE trials SET state = 'running', lease_owner = 'elsewhere:1:ab', "
                "lease_expires_at = ?, trajectory_path = NULL, metrics = NULL WHERE id = ?",
                (lapses.strftime("%Y-%m-%d %H:%M:%S.%f"), first),
            )
        server.start()
        time.sleep(2)  # its start-up's requeue, and several renewals of its own
        assert _state_of(server, first) == ("running", 1)
        deadline = time.monotonic() + 30
        while _state_of(server, first)[0] != "done" and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _state_of(server, first) == ("done", 2)  # run again, once, after the lapse
        assert dt.datetime.now(dt.UTC) >= lapses
    finally:
        server.stop()


def _trials_in_db(server: LiveServer) -> list[int]:
    with sqlite3.connect(server.root / "h.db") as db:
        return [row[0] for row in db.execute("SELECT id FROM trials ORDER BY id")]


def _state_of(server: LiveServer, trial_id: int) -> tuple[str, int]:
    with sqlite3.connect(server.root / "h.db") as db:
        state, attempts = db.execute(
            "SELECT state, attempts FROM trials WHERE id = ?", (trial_id,)
        ).fetchone()
    return str(state), int(attempts)
