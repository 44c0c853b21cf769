"""A server whose trial files live at a storage URL (`HANDOVER_STORAGE_URL`,
app.services.storage), here fsspec's memory store: the trial pool's worker processes never
see it (they send bytes back), every route that reads a trial's files answers from it, a
pair replay and the views are kept in it, an import's trials are restored into it, and the
data folder holds none of these files."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import fsspec
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from tests.api.conftest import ADMIN, ADMIN_TOKEN, Server
from tests.api.test_files import _file_responses, _import


@pytest.fixture(scope="module")
def in_memory(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Server, str]]:
    """The app on a SQLite file with its trial files in memory; (server, memory root)."""
    root: Path = tmp_path_factory.mktemp("storage-url")
    memory_root = f"/handover-{uuid.uuid4().hex}"
    settings = Settings(
        database_url=f"sqlite:///{root / 'h.db'}",
        data_dir=root / "data",
        storage_url=f"memory://{memory_root}",
        admin_token=ADMIN_TOKEN,
        worker_processes=1,
    )
    with TestClient(create_app(settings)) as client:
        yield Server(client, settings), memory_root
    memory = fsspec.filesystem("memory")
    if memory.exists(memory_root):
        memory.rm(memory_root, recursive=True)


def _stored(memory_root: str, pattern: str) -> list[str]:
    return sorted(fsspec.filesystem("memory").glob(f"{memory_root}/{pattern}"))


def _done_session(server: Server) -> tuple[int, list[int]]:
    sid = server.create_session("in memory")["id"]
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    server.client.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)
    exported = server.client.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    return sid, [int(t["id"]) for t in exported["trials"]]


def test_every_file_route_answers_from_the_storage_url(in_memory: tuple[Server, str]) -> None:
    server, memory_root = in_memory
    _, trial_ids = _done_session(server)
    replays = _stored(memory_root, "sessions/*/trials/*/replay.viser")
    assert len(replays) == 3
    assert len(_stored(memory_root, "sessions/*/trials/*/trajectory.json")) == 3
    for url, status, body in _file_responses(server, trial_ids):
        assert status == 200 and len(body) > 100, (url, status, body[:200])
    # the replay served is the stored one, byte for byte
    memory = fsspec.filesystem("memory")
    served = {server.client.get(f"/api/trials/{t}/replay.viser").content for t in trial_ids}
    assert served == {memory.cat_file(path) for path in replays}
    a, b = trial_ids[0], trial_ids[1]
    assert _stored(memory_root, "pairs/*.viser") == [f"{memory_root}/pairs/{a}_{b}.viser"]
    views = {Path(p).name for p in _stored(memory_root, "views/*.json")}
    assert {f"{a}_{b}.json", *(f"{t}.json" for t in trial_ids)} <= views
    assert not server.settings.data_dir.exists()  # the server wrote nothing there


def test_a_rater_is_told_the_watch_time_from_the_stored_sidecar(
    in_memory: tuple[Server, str],
) -> None:
    server, _ = in_memory
    session = server.create_session("watch", watch_gate=True)
    rater = server.join(session)
    item: dict[str, Any] = server.next_task(session["id"], rater)
    assert item["kind"] == "rate"
    assert item["watch_s"] is not None and 1.0 < item["watch_s"] < 10.0


def test_an_imports_trials_are_restored_into_the_storage_url(
    in_memory: tuple[Server, str],
) -> None:
    server, memory_root = in_memory
    sid, originals = _done_session(server)
    exported = server.client.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    before = set(_stored(memory_root, "sessions/*/trials/*/replay.viser"))
    imported = _import(server, exported)
    server.wait_until(
        lambda: all(
            server.client.get(f"/api/trials/{t}/replay.viser").status_code == 200 for t in imported
        )
    )
    added = set(_stored(memory_root, "sessions/*/trials/*/replay.viser")) - before
    assert len(added) == len(imported)
    for old, new in zip(originals, imported, strict=True):
        assert (
            server.client.get(f"/api/trials/{new}/replay.viser").content
            == server.client.get(f"/api/trials/{old}/replay.viser").content
        )
