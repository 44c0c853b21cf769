"""A real `handover serve` (uvicorn) in its own process group on loopback, for benchmarks
and tests that need the server as users run it (crash tests, load)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ADMIN_TOKEN = "live-server-admin"
ADMIN = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LiveServer:
    """`handover serve --no-demo` (or with its demo session: `demo=True`) with its database
    and files under `root`; what it prints goes to `root/server.log`."""

    def __init__(
        self,
        root: Path,
        workers: int = 1,
        demo: bool = False,
        settings: dict[str, str] | None = None,
    ) -> None:
        self.root = root
        self.workers = workers
        self.demo = demo
        self.settings = settings or {}  # more HANDOVER_ settings, e.g. {"HOLD_SECONDS": "60"}
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.process: subprocess.Popen[bytes] | None = None

    def environment(self) -> dict[str, str]:
        """The server's environment: this one's, with its database, files, admin token,
        trial processes and the extra settings under `root`."""
        return {
            **os.environ,
            "HANDOVER_DATABASE_URL": f"sqlite:///{self.root / 'h.db'}",
            "HANDOVER_DATA_DIR": str(self.root / "data"),
            "HANDOVER_ADMIN_TOKEN": ADMIN_TOKEN,
            "HANDOVER_WORKER_PROCESSES": str(self.workers),
            **{f"HANDOVER_{k}": v for k, v in self.settings.items()},
        }

    def start(self) -> None:
        env = self.environment()
        log = (self.root / "server.log").open("ab")
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli",
                "serve",
                "--port",
                str(self.port),
                "--demo" if self.demo else "--no-demo",
            ],
            cwd=self.root,
            env=env,
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if self.process.poll() is not None:
                raise RuntimeError((self.root / "server.log").read_text()[-3000:])
            time.sleep(0.2)
        raise RuntimeError("server did not come up")

    def kill(self) -> None:
        """SIGKILL the server and its pool workers (its own process group)."""
        assert self.process is not None
        os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait(timeout=10)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.process.pid, signal.SIGKILL)
