"""A real `handover serve` (uvicorn) on loopback: concurrent raters, then SIGKILL mid-batch.

Every answer the server acknowledged (2xx) must be in the database after the restart, the
trials left running must be requeued and finished, and the batch must complete.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from bench.live_server import ADMIN, LiveServer


@pytest.fixture()
def real_server(tmp_path: Path) -> Iterator[LiveServer]:
    server = LiveServer(tmp_path)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _answer(
    client: httpx.Client,
    url: str,
    sid: int,
    rater: dict[str, str],
    task: dict[str, Any],
    client_id: str,
) -> httpx.Response:
    if task["kind"] == "rate":
        return client.post(
            f"{url}/api/trials/{task['trial']['id']}/scores",
            headers=rater,
            json={"score": 5 + len(client_id) % 5, "client_id": client_id},
        )
    return client.post(
        f"{url}/api/sessions/{sid}/preferences",
        headers=rater,
        json={
            "trial_a": task["trial_a"]["id"],
            "trial_b": task["trial_b"]["id"],
            "choice": "a",
            "client_id": client_id,
        },
    )


def test_concurrent_raters_then_sigkill_loses_no_acknowledged_answer(
    real_server: LiveServer,
) -> None:
    url = real_server.url
    with httpx.Client(timeout=30) as c:
        session = c.post(
            f"{url}/api/sessions",
            headers=ADMIN,
            json={
                "name": "crash",
                "config": {
                    "n_initial_trials": 4,
                    "batch_size": 2,
                    "max_trials": 6,
                    "overlap": True,
                    "watch_gate": False,
                },
            },
        ).json()
        sid = session["id"]
        raters = []
        for name in ("ann", "bob"):
            token = c.post(
                f"{url}/api/sessions/{sid}/raters",
                json={"name": name, "join_code": session["join_code"]},
            ).json()
            raters.append({"Authorization": f"Bearer {token['token']}"})

    acknowledged: list[tuple[int, str]] = []
    lock = threading.Lock()
    stop = threading.Event()

    def rate(k: int, rater: dict[str, str]) -> None:
        n = 0
        with httpx.Client(timeout=30) as client:
            while not stop.is_set() and n < 6:
                try:
                    task = client.get(f"{url}/api/sessions/{sid}/next", headers=rater).json()
                    if task["kind"] == "wait":
                        time.sleep(0.2)
                        continue
                    client_id = f"{k}-{n}"
                    r = _answer(client, url, sid, rater, task, client_id)
                except httpx.HTTPError:
                    return  # the server was killed under us
                if r.status_code in (200, 201):
                    with lock:
                        acknowledged.append((k, client_id))
                n += 1

    threads = [threading.Thread(target=rate, args=(k, r)) for k, r in enumerate(raters)]
    for t in threads:
        t.start()

    def both_answered_enough() -> bool:
        with lock:
            return len(acknowledged) >= 4 and {k for k, _ in acknowledged} == {0, 1}

    # kill once both raters are in: one rater alone can get 4 answers acknowledged while
    # the other still sleeps on a "wait" from before the first trials finished
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not both_answered_enough():
        time.sleep(0.05)
    real_server.kill()  # mid-batch: the batch needs every trial answered first
    stop.set()
    for t in threads:
        t.join(timeout=30)
    assert len(acknowledged) >= 4
    assert {k for k, _ in acknowledged} == {0, 1}  # both raters got answers in

    real_server.start()
    with httpx.Client(timeout=30) as c:
        exported = c.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN).json()
        stored = {
            (r["rater_id"], r["client_id"])
            for kind in ("scores", "preferences")
            for r in exported[kind]
        }
        rater_ids = sorted({r["id"] for r in exported["raters"]})
        for k, client_id in acknowledged:
            assert (rater_ids[k], client_id) in stored, (k, client_id)
        # the batch completes after the restart: answer until the first refit
        n = 0
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            status = c.get(f"{url}/api/sessions/{sid}", headers=ADMIN).json()
            if status["progress"]["policy_version"] >= 1:
                break
            task = c.get(f"{url}/api/sessions/{sid}/next", headers=raters[0]).json()
            if task["kind"] == "wait":
                time.sleep(0.3)
                continue
            assert _answer(c, url, sid, raters[0], task, f"after-{n}").status_code in (200, 201)
            n += 1
        assert status["progress"]["policy_version"] >= 1
        counts = c.get(f"{url}/api/sessions/{sid}", headers=ADMIN).json()["trial_counts"]
        assert counts["running"] + counts["queued"] <= 2  # only the new batch may be pending
        assert counts["failed"] == 0
