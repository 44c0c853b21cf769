"""CI: one score answered through the API of a server running from the image's own filesystem.

Started by .ci/image once `handover serve` runs inside the image's root (chroot, loopback);
Python's standard library only, so it runs on the CI host without the project installed.

    python3 .ci/image_smoke.py BASE_URL ADMIN_TOKEN

It waits for /api/health, checks that the fresh database has no session (the image's
demo session is opt-in), creates a two-trial session as the admin (the watch gate off: no
browser plays the replay here), joins a rater, waits until /next offers a trial to score
(the trial simulated by PyBullet inside the image), answers 7, and checks that the admin's
trial table now holds that one score. Exit status 0 on success; otherwise a message naming
the step that failed.
"""

from __future__ import annotations

import json
import sys
import time
import urllib.error
import urllib.request
from typing import Any

DEADLINE_S = 300.0  # start-up and one trial's simulation on a loaded 2-core CI machine


def call(base: str, method: str, path: str, token: str | None = None, body: Any = None) -> Any:
    headers = {"content-type": "application/json"}
    if token is not None:
        headers["authorization"] = f"Bearer {token}"
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(base + path, data=data, method=method, headers=headers)
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read() or b"null")


def wait_for(what: str, probe: Any, deadline: float) -> Any:
    while time.monotonic() < deadline:
        try:
            found = probe()
        except (urllib.error.URLError, ConnectionError):
            found = None
        if found:
            return found
        time.sleep(1.0)
    raise SystemExit(f"image smoke test: timed out waiting for {what}")


def main(base: str, admin: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    wait_for("/api/health", lambda: call(base, "GET", "/api/health"), deadline)
    listed = [s["name"] for s in call(base, "GET", "/api/sessions", admin)]
    if listed:  # HANDOVER_DEMO=false in the image: no demo session unless asked for
        raise SystemExit(f"image smoke test: a fresh database already lists sessions {listed}")
    config = {"n_initial_trials": 2, "batch_size": 2, "max_trials": 2, "watch_gate": False}
    session = call(base, "POST", "/api/sessions", admin, {"name": "image", "config": config})
    joined = call(
        base,
        "POST",
        f"/api/sessions/{session['id']}/raters",
        None,
        {"name": "ci", "join_code": session["join_code"]},
    )
    rater = joined["token"]

    def score_item() -> Any:
        item = call(base, "GET", f"/api/sessions/{session['id']}/next", rater)
        return item if item.get("kind") == "rate" else None

    item = wait_for("a trial to score", score_item, deadline)
    trial_id = item["trial"]["id"]
    ack = call(
        base, "POST", f"/api/trials/{trial_id}/scores", rater, {"score": 7, "client_id": "ci-1"}
    )
    if ack.get("created") is not True:
        raise SystemExit(f"image smoke test: the score was not stored as new: {ack}")
    trials = call(base, "GET", f"/api/sessions/{session['id']}/trials", admin)
    row = next(t for t in trials if t["id"] == trial_id)
    if (row["n_scores"], row["mean_score"]) != (1, 7.0):
        raise SystemExit(f"image smoke test: the trial's stored scores read {row}")
    print(f"image smoke test: trial {trial_id} simulated in the image and scored 7, stored once")


if __name__ == "__main__":
    main(sys.argv[1].rstrip("/"), sys.argv[2])
