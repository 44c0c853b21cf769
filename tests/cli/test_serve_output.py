"""What a real `handover serve` prints: links to the address it bound (or to
HANDOVER_PUBLIC_URL), one line per slow request, and no per-trial noise (PyBullet's
`argv[0]=` connect banner, viser's banner per recording)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from app.cli_server import announcement, bound_url
from bench.live_server import ADMIN, free_port

JOIN = "handover: raters join the demo session at "
STATION = "handover: rating station at "
# viser's banner: a box titled "viser" around its URLs, and "(viser) Server stopped"
VISER_BANNER = re.compile(r"─ viser ─|Server stopped|╭|╰")


class Serve:
    """`handover serve` in its own process group, stdout and stderr into one file."""

    def __init__(self, root: Path, *args: str, **env: str) -> None:
        root.mkdir(parents=True, exist_ok=True)
        self.log = root / "serve.log"
        self.port = free_port()
        environment = {k: v for k, v in os.environ.items() if not k.startswith("HANDOVER_")}
        environment.update(
            {
                "HANDOVER_DATABASE_URL": f"sqlite:///{root / 'h.db'}",
                "HANDOVER_DATA_DIR": str(root / "data"),
                "HANDOVER_ADMIN_TOKEN": ADMIN["Authorization"].split()[1],
                "HANDOVER_WORKER_PROCESSES": "1",
                **env,
            }
        )
        with self.log.open("wb") as out:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port), *args],
                cwd=root,
                env=environment,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def line_starting(self, prefix: str, timeout_s: float = 90.0) -> str:
        """The first printed line that starts with prefix (waiting for it)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.output().splitlines():
                if line.startswith(prefix):
                    return line
            if self.process.poll() is not None:
                raise RuntimeError(self.output()[-3000:])
            time.sleep(0.1)
        raise RuntimeError(f"no line starting {prefix!r}:\n{self.output()[-3000:]}")

    def stop(self) -> None:
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=10)


@pytest.fixture()
def servers() -> Iterator[list[Serve]]:
    started: list[Serve] = []
    try:
        yield started
    finally:
        for server in started:
            server.stop()


def test_the_join_link_names_the_bound_port_and_the_terminal_stays_quiet(
    tmp_path: Path, servers: list[Serve]
) -> None:
    server = Serve(tmp_path)
    servers.append(server)
    join_url = server.line_starting(JOIN).removeprefix(JOIN)
    assert join_url.startswith(f"http://127.0.0.1:{server.port}/ui/join.html?session=")
    assert server.line_starting(STATION) == f"{STATION}http://127.0.0.1:{server.port}/ui/"
    with httpx.Client(timeout=60) as client:
        assert client.get(join_url).status_code == 200
        sid, code = re.findall(r"session=(\d+)&code=(\S+)", join_url)[0]
        base = f"http://127.0.0.1:{server.port}"
        token = client.post(
            f"{base}/api/sessions/{sid}/raters", json={"name": "ann", "join_code": code}
        ).json()["token"]
        rater = {"Authorization": f"Bearer {token}"}
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the demo's trials are simulated meanwhile
            item = client.get(f"{base}/api/sessions/{sid}/next", headers=rater).json()
            upcoming = item.get("upcoming") or {}
            if upcoming.get("kind") == "compare":
                break
            time.sleep(0.5)
        assert upcoming.get("kind") == "compare", item
        pair = client.get(f"{base}{upcoming['replay_url']}")  # built by the pool now
        assert pair.status_code == 200 and len(pair.content) > 1000
        done = client.get(f"{base}/api/sessions/{sid}", headers=ADMIN).json()
        assert done["trial_counts"]["done"] >= 2
    server.stop()
    printed = server.output()
    assert "argv[0]" not in printed  # PyBullet's banner, once per trial before
    # viser's banner per recording (a box and "Server stopped" for every replay written):
    # removed in sim/replay.py by a separate change; this line fails without it
    assert not VISER_BANNER.search(printed), printed[-3000:]


def test_with_a_public_url_every_printed_link_starts_with_it_and_slow_requests_log_once(
    tmp_path: Path, servers: list[Serve]
) -> None:
    public = "https://rating.example.org/lab"
    server = Serve(
        tmp_path, HANDOVER_PUBLIC_URL=public + "/", HANDOVER_SLOW_REQUEST_S="0.000001"
    )  # every request is "slow"
    servers.append(server)
    join_line = server.line_starting(JOIN)
    assert join_line.removeprefix(JOIN).startswith(f"{public}/ui/join.html?session=")
    assert server.line_starting(STATION) == f"{STATION}{public}/ui/"
    ours = [line for line in server.output().splitlines() if line.startswith("handover:")]
    links = [word for line in ours for word in line.split() if "://" in word]
    assert len(links) == 2 and all(link.startswith(f"{public}/") for link in links), ours
    base = f"http://127.0.0.1:{server.port}"
    with httpx.Client(timeout=30) as client:
        for _ in range(5):
            assert client.get(f"{base}/api/health").status_code == 200
        assert client.get(f"{base}/api/sessions").status_code == 200
    server.stop()
    slow = [line for line in server.output().splitlines() if "slow request:" in line]
    assert sum("GET /api/health took" in line for line in slow) == 5, slow
    assert sum("GET /api/sessions took" in line for line in slow) == 1, slow
    assert len(slow) == 6, slow


@pytest.mark.parametrize(
    ("addresses", "url"),
    [
        ([("127.0.0.1", 38249)], "http://127.0.0.1:38249"),
        ([("::1", 8001, 0, 0)], "http://[::1]:8001"),
    ],
)
def test_bound_url(addresses: list[tuple[object, ...]], url: str) -> None:
    assert bound_url(addresses) == url


def test_a_wildcard_address_is_named_by_the_host_name() -> None:
    import socket

    assert bound_url([("0.0.0.0", 9000)]) == f"http://{socket.gethostname()}:9000"


def test_announcement_lists_the_station_and_the_new_demo_session() -> None:
    assert announcement("http://h:1", None) == ["handover: rating station at http://h:1/ui/"]
    assert announcement("http://h:1", "/ui/join.html?session=1&code=x")[1] == (
        f"{JOIN}http://h:1/ui/join.html?session=1&code=x"
    )
