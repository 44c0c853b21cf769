"""Only the server's own files are served: an import carries no paths, and its trials' files
are re-simulated from their seeds (app.services.files, app.services.restoring)."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from app.api.views import pair_signature
from app.db import models
from tests.api.conftest import ADMIN, Server

SECRET = b"not a file of the server: 7f3c"


def _import(server: Server, data: dict[str, Any]) -> list[int]:
    """Import `data`; return the new session's trial ids in order."""
    r = server.client.post("/api/sessions/import", content=json.dumps(data).encode(), headers=ADMIN)
    assert r.status_code == 201, r.text
    copied = server.client.get(
        f"/api/sessions/{r.json()['session_id']}/export", headers=ADMIN
    ).json()
    return [int(t["id"]) for t in copied["trials"]]


def _file_responses(server: Server, trial_ids: list[int]) -> list[tuple[str, int, bytes]]:
    """(url, status, body) from every route that reads a trial's files."""
    c = server.client
    secret: bytes = c.app.state.pair_secret  # type: ignore[attr-defined]
    a, b = trial_ids[0], trial_ids[1]
    urls = [
        u
        for t in trial_ids
        for u in (
            f"/api/trials/{t}/replay.viser",
            f"/api/trials/{t}/force",
            f"/api/trials/{t}/view",
        )
    ]
    urls += [
        f"/api/pairs/{a}/{b}/view",
        f"/api/pairs/{a}/{b}/replay.viser?sig={pair_signature(secret, a, b)}",
    ]
    out = []
    for url in urls:
        r = c.get(url, headers=ADMIN)
        out.append((url, r.status_code, r.content))
    return out


@pytest.fixture(scope="module")
def finished(server: Server) -> dict[str, Any]:
    """The export of a session whose 3 trials are simulated."""
    session = server.create_session("files")
    sid = session["id"]
    server.wait_until(lambda: server.status(sid)["trial_counts"]["done"] == 3)
    server.client.post(f"/api/sessions/{sid}/state", json={"state": "paused"}, headers=ADMIN)
    data = server.client.get(f"/api/sessions/{sid}/export", headers=ADMIN).json()
    assert "replay_path" not in data["trials"][0]  # an export names no server paths
    return dict(data)


def test_a_crafted_import_reads_nothing_outside_the_data_root_and_restores_from_seeds(
    server: Server, finished: dict[str, Any], tmp_path: Path
) -> None:
    outside = tmp_path / "secret.txt"
    outside.write_bytes(SECRET)
    crafted = copy.deepcopy(finished)
    for t in crafted["trials"]:  # what an older export, or an attacker, might carry
        t["replay_path"] = str(outside)
        t["trajectory_path"] = "../../" + outside.name
    original = [t["id"] for t in finished["trials"]]
    imported = _import(server, crafted)

    first = _file_responses(server, imported)  # at once: the restore may still run
    for url, status, body in first:
        assert SECRET not in body, url
        assert status in (200, 503), (url, status, body[:200])

    def restored() -> bool:
        return all(
            server.client.get(f"/api/trials/{t}/replay.viser").status_code == 200 for t in imported
        )

    server.wait_until(restored)
    for url, status, body in _file_responses(server, imported):
        assert status == 200 and SECRET not in body, (url, status)
    for old, new in zip(original, imported, strict=True):
        # the same seed and policy sample give the same simulation, byte for byte
        assert (
            server.client.get(f"/api/trials/{new}/replay.viser").content
            == server.client.get(f"/api/trials/{old}/replay.viser").content
        )
        assert (
            server.client.get(f"/api/trials/{new}/force", headers=ADMIN).json()
            == server.client.get(f"/api/trials/{old}/force", headers=ADMIN).json()
        )
    with server.client.app.state.make_db() as db:  # type: ignore[attr-defined]
        paths = db.execute(
            select(models.Trial.trajectory_path, models.Trial.replay_path).where(
                models.Trial.id.in_(imported)
            )
        ).all()
    for trajectory_path, replay_path in paths:
        assert not Path(trajectory_path).is_absolute() and ".." not in trajectory_path
        assert replay_path.startswith("sessions/") and replay_path.endswith("replay.viser")


def test_a_trial_that_its_seed_does_not_reproduce_keeps_no_files_and_says_why(
    server: Server, finished: dict[str, Any]
) -> None:
    changed = copy.deepcopy(finished)
    metrics = changed["trials"][0]["metrics"]
    name = next(k for k, v in metrics.items() if isinstance(v, float) and v > 0)
    metrics[name] = metrics[name] * 1.5  # an export from another world
    imported = _import(server, changed)

    def settled() -> dict[str, Any] | None:
        trial = server.client.get(f"/api/trials/{imported[0]}", headers=ADMIN).json()
        return trial if trial["error"] else None

    trial = server.wait_until(settled)
    assert "metrics" in trial["error"] and "did not reproduce" in trial["error"]
    r = server.client.get(f"/api/trials/{imported[0]}/replay.viser")
    assert r.status_code == 409 and "did not reproduce" in r.json()["detail"]
    server.wait_until(
        lambda: server.client.get(f"/api/trials/{imported[1]}/replay.viser").status_code == 200
    )  # the others do
