"""Raters answering concurrently through a real `handover serve` (uvicorn, the trial pool):
with overlap off, every trial of a whole session ends with feedback from exactly
`raters_per_trial` raters, never more (app.services.tasks: a preference counts for its B
trial). Checked from the session's export.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from app.services.session_config import SessionConfig
from bench.live_server import ADMIN, LiveServer

N_TRIALS = 6


@pytest.fixture(scope="module")
def real_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    server = LiveServer(Path(tmp_path_factory.mktemp("assignment")))
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _rater_loop(
    url: str, sid: int, rater: dict[str, str], seed: int, deadline: float, errors: list[str]
) -> None:
    """Ask and answer (informatively: a score, or "a" / "b") until the session finishes."""
    rng = np.random.default_rng(seed)
    n = 0
    with httpx.Client(timeout=60) as client:
        while time.monotonic() < deadline:
            task = client.get(f"{url}/api/sessions/{sid}/next", headers=rater).json()
            if task["kind"] == "wait":
                if task["reason"] == "finished":
                    return
                time.sleep(0.1 + 0.1 * rng.random())
                continue
            time.sleep(0.03 * rng.random())  # "watching": shuffles the raters' order
            if task["kind"] == "rate":
                r = client.post(
                    f"{url}/api/trials/{task['trial']['id']}/scores",
                    headers=rater,
                    json={"score": int(rng.integers(1, 11)), "client_id": f"{seed}-{n}"},
                )
            else:
                r = client.post(
                    f"{url}/api/sessions/{sid}/preferences",
                    headers=rater,
                    json={
                        "trial_a": task["trial_a"]["id"],
                        "trial_b": task["trial_b"]["id"],
                        "choice": "a" if rng.random() < 0.5 else "b",
                        "client_id": f"{seed}-{n}",
                    },
                )
            if r.status_code not in (200, 201):
                errors.append(f"{r.status_code} {r.text}")
                return
            n += 1
    errors.append(f"rater {seed}: the session did not finish in time")


@pytest.mark.parametrize(("n_raters", "k"), [(2, 1), (3, 1), (2, 2), (3, 2)])
def test_concurrent_raters_give_every_trial_exactly_k_raters(
    real_server: LiveServer, n_raters: int, k: int
) -> None:
    url = real_server.url
    config: dict[str, Any] = {
        "n_initial_trials": N_TRIALS,
        "batch_size": 2,
        "max_trials": N_TRIALS,
        "overlap": False,
        "raters_per_trial": k,
        "ask_scores": True,
    }
    if "watch_gate" in SessionConfig.model_fields:  # answers come at once, not after watching
        config["watch_gate"] = False
    with httpx.Client(timeout=60) as c:
        session = c.post(
            f"{url}/api/sessions",
            headers=ADMIN,
            json={"name": f"assign {n_raters}/{k}", "config": config},
        ).json()
        sid = session["id"]
        raters = []
        for n in range(n_raters):
            token = c.post(
                f"{url}/api/sessions/{sid}/raters",
                json={"name": f"r{n}", "join_code": session["join_code"]},
            ).json()
            raters.append({"Authorization": f"Bearer {token['token']}"})
    errors: list[str] = []
    deadline = time.monotonic() + 240
    threads = [
        threading.Thread(target=_rater_loop, args=(url, sid, rater, 100 * k + n, deadline, errors))
        for n, rater in enumerate(raters)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert errors == []
    with httpx.Client(timeout=60) as c:
        exported = c.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN).json()
    assert exported["session"]["state"] == "finished"
    trial_ids = [t["id"] for t in exported["trials"] if t["state"] == "done"]
    assert len(trial_ids) == N_TRIALS
    # every rater with any live answer on a trial: its score, or a preference with it as B
    answered: dict[int, set[int]] = {t: set() for t in trial_ids}
    for s in exported["scores"]:
        if s["withdrawn_at"] is None:
            answered[s["trial_id"]].add(s["rater_id"])
    for p in exported["preferences"]:
        if p["withdrawn_at"] is None:
            answered[p["trial_b_id"]].add(p["rater_id"])
    assert {t: len(r) for t, r in answered.items()} == {t: k for t in trial_ids}, answered
