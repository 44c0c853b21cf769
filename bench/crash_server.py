"""The crash bench's server (bench/crash.py): a `handover serve` spawned without waiting
for it, what it printed since that spawn, and a SIGKILL of its process group (the uvicorn
process this module started, its trial and refit processes) at any moment.

How far a killed server got (imports, migrations/recovery, serving) is read from its log:
uvicorn's lines at the start of its lifespan and once it is over.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.live_server import LiveServer

# uvicorn's lines at the start of its lifespan and once it is over
LIFESPAN_STARTS = "Waiting for application startup."
LIFESPAN_DONE = "Application startup complete."


class CrashServer(LiveServer):
    """LiveServer that can be spawned without waiting for it and killed at any moment."""

    def __init__(self, root: Path, workers: int) -> None:
        super().__init__(root, workers=workers)
        self.log_path = root / "server.log"
        self.log_offset = 0
        self.spawned_at = 0.0

    def spawn(self) -> None:
        env = {**self.environment(), "HANDOVER_HOST": "127.0.0.1"}
        self.log_offset = self.log_path.stat().st_size if self.log_path.exists() else 0
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "app.cli",
                    "serve",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                    "--no-demo",
                ],
                cwd=self.root,
                env=env,
                stdout=log,
                stderr=log,
                start_new_session=True,  # its own process group: the group is what is killed
            )
        self.spawned_at = time.monotonic()

    def log_since_spawn(self) -> str:
        with self.log_path.open("rb") as log:
            log.seek(self.log_offset)
            return log.read().decode(errors="replace")

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill_group(self) -> tuple[int, bool, bool, int]:
        """SIGKILL the process group of the process this object started; (pid, alive
        before, died of SIGKILL, processes of the group still there after 5 s)."""
        assert self.process is not None
        pid = self.process.pid
        alive = self.process.poll() is None and _pid_alive(pid)
        with contextlib.suppress(ProcessLookupError):  # the group is gone already
            os.killpg(pid, signal.SIGKILL)
        code = self.process.wait(timeout=10)
        deadline = time.monotonic() + 5
        leftover = _group_members(pid)
        while leftover and time.monotonic() < deadline:
            time.sleep(0.05)
            leftover = _group_members(pid)
        return pid, alive, code == -signal.SIGKILL, len(leftover)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _group_members(pgid: int) -> list[int]:
    """Processes of process group `pgid` that are not zombies (from /proc)."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(entry.name))
    return members


def _phase(log: str) -> str:
    """How far a server got, from what it printed since its spawn."""
    if LIFESPAN_DONE in log:
        return "serving"
    if LIFESPAN_STARTS in log:
        return "migrations/recovery"
    return "imports"
