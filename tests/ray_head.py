"""A local Ray cluster for tests: `ray start --head --block` in its own process group, on
loopback only (app.ray_cluster.LOOPBACK_ENV), with 2 CPUs, stopped by its process group's
id; and what the tests read off its processes (/proc): which addresses they listen on,
and which of them run a given task."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from app.ray_cluster import LOOPBACK_ENV
from bench.live_server import free_port

START_TIMEOUT_S = 60.0


class RayHead:
    """A head node with `cpus` CPUs; `address` is its GCS address (host:port)."""

    def __init__(self, log: Path, cpus: int = 2) -> None:
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.cpus = cpus
        self.log = log
        # Ray's socket paths must stay under the 107 bytes of a Unix socket name
        self.temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        ray = Path(sys.executable).with_name("ray")
        with self.log.open("ab") as out:
            self.process = subprocess.Popen(
                [
                    str(ray),
                    "start",
                    "--head",
                    "--block",
                    f"--port={self.port}",
                    f"--num-cpus={self.cpus}",
                    "--include-dashboard=false",
                    "--disable-usage-stats",
                    f"--temp-dir={self.temp_dir}",
                ],
                env={**os.environ, **LOOPBACK_ENV},
                stdout=out,
                stderr=out,
                start_new_session=True,
            )
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(self.log.read_text()[-3000:])
            if "Ray runtime started" in self.log.read_text():
                return
            time.sleep(0.2)
        raise RuntimeError(f"ray start did not come up: {self.log.read_text()[-3000:]}")

    def pids(self) -> list[int]:
        """The cluster's processes: `ray start` and its descendants (Ray's workers run in
        sessions of their own, children of the raylet)."""
        assert self.process is not None
        return process_tree(self.process.pid)

    def stop(self) -> None:
        """SIGTERM to `ray start` (it stops the cluster's processes), then SIGKILL to any of
        them still there after 20 s."""
        if self.process is None:
            return
        tree = self.pids()  # before: once `ray start` is gone, its orphans are not its own
        self.process.terminate()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and any(_alive(p) for p in tree[1:]):
            time.sleep(0.2)
        for pid in tree[1:]:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def process_tree(root: int) -> list[int]:
    """`root` and its descendants, `root` first (from each process's parent in /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parent = int(stat.rsplit(")", 1)[1].split()[1])  # after "(comm)": state, ppid
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [root]
    while todo:
        pid = todo.pop(0)
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def _alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie, ended but not yet reaped, does not)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def process_titles(pids: list[int]) -> dict[int, str]:
    """Each live process's command line as `ps` shows it (Ray's workers set it to
    `ray::<task name>` while they run a task)."""
    titles = {}
    for pid in pids:
        try:
            raw = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        titles[pid] = raw.replace(b"\0", b" ").decode(errors="replace").strip()
    return titles


def _hex_address(field: str) -> str:
    """'0100007F:1F90' (from /proc/net/tcp) as '127.0.0.1'; IPv6 as its hex words."""
    host = field.split(":")[0]
    if len(host) == 8:
        return socket.inet_ntop(socket.AF_INET, bytes.fromhex(host)[::-1])
    words = bytes.fromhex(host)
    native = b"".join(words[i : i + 4][::-1] for i in range(0, 16, 4))
    return socket.inet_ntop(socket.AF_INET6, native)


def listening_addresses(pids: list[int]) -> dict[str, set[str]]:
    """The addresses the processes `pids` listen on (TCP), each with the command lines of
    the processes that hold them."""
    inodes: dict[str, str] = {}
    titles = process_titles(pids)
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes[target[8:-1]] = titles.get(pid, str(pid))
        except OSError:
            continue
    found: dict[str, set[str]] = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.setdefault(_hex_address(fields[1]), set()).add(inodes[fields[9]])
    return found


LOOPBACK = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}  # IPv4, IPv6, IPv4 on an IPv6 socket
