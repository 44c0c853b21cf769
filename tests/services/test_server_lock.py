"""One server per database (app.services.server_lock): a second server is refused at once,
naming the first, before it changes anything; the lock dies with the process holding it.

The holder runs in another process, as a second server would: on Linux a flock belongs to
an open file description, so a second acquire in the same process (a new descriptor) is
refused as well, and a PostgreSQL advisory lock belongs to a connection's session.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services import server_lock
from app.services.errors import ConflictError
from app.services.server_lock import ServerAlreadyRunningError
from app.settings import Settings
from bench.live_server import ADMIN, LiveServer, free_port
from tests.databases import BACKENDS, database_url, fresh_postgresql_database, postgresql_base_url

HOLDER = "handover serve pid 4242 on http://127.0.0.1:8765"
# Holds the lock until its standard input closes, then releases it.
HOLD = """
import sys
from pathlib import Path
from app.services import server_lock
data_dir = Path(sys.argv[3]) if len(sys.argv) > 3 else None
lock = server_lock.acquire(sys.argv[1], sys.argv[2], data_dir)
print("locked", flush=True)
sys.stdin.read()
lock.release()
print("released", flush=True)
"""
# Tries once: prints the refusal's message, or takes the lock and lets it go.
TRY = """
import sys
from pathlib import Path
from app.services import server_lock
data_dir = Path(sys.argv[2]) if len(sys.argv) > 2 else None
try:
    server_lock.acquire(sys.argv[1], "the one trying", data_dir).release()
except server_lock.ServerAlreadyRunningError as exc:
    print(exc.message)
else:
    print("acquired")
"""


def _try_in_another_process(url: str, *data_dir: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-c", TRY, url, *map(str, data_dir)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return done.stdout.strip()


class Holder:
    """A process holding the server lock of `url`, described by `holder`."""

    def __init__(self, url: str, holder: str = HOLDER, *data_dir: Path) -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-c", HOLD, url, holder, *map(str, data_dir)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        assert line == "locked\n", (line, self.process.wait(timeout=30))

    def release(self) -> None:
        """Let it release the lock and exit."""
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.close()
        assert self.process.stdout.readline() == "released\n"
        assert self.process.wait(timeout=30) == 0

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)

    def stop(self) -> None:
        if self.process.poll() is None:
            self.kill()


@pytest.fixture()
def holders() -> Iterator[list[Holder]]:
    started: list[Holder] = []
    try:
        yield started
    finally:
        for holder in started:
            holder.stop()


@pytest.fixture(params=BACKENDS)
def url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A fresh database: a SQLite file, and a PostgreSQL database when one is configured."""
    with database_url(request.param, tmp_path) as fresh:
        yield fresh


def _acquire_soon(url: str, holder: str, timeout_s: float = 10.0) -> server_lock.ServerLock:
    """The lock, once a killed holder's lock is gone (PostgreSQL ends its session only
    when it notices the closed connection, which may take a moment)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return server_lock.acquire(url, holder)
        except ServerAlreadyRunningError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def test_a_second_process_is_refused_naming_the_holder_until_it_releases(
    url: str, holders: list[Holder]
) -> None:
    holders.append(first := Holder(url))
    with pytest.raises(ServerAlreadyRunningError) as refused:
        server_lock.acquire(url, "the second")
    assert isinstance(refused.value, ConflictError)
    assert refused.value.holder == HOLDER
    assert HOLDER in refused.value.message
    database = (
        str(Path(url.removeprefix("sqlite:///")).resolve())
        if url.startswith("sqlite")
        else url.split("@")[-1]
    )
    assert database in refused.value.message
    assert "handover:handover@" not in refused.value.message  # no password in the message
    first.release()
    second = server_lock.acquire(url, "the second")
    try:
        refusal = _try_in_another_process(url)  # now the second is the one named
        assert refusal.startswith("another server is running on ")
        assert refusal.endswith(": the second")
    finally:
        second.release()
    second.release()  # idempotent
    assert _try_in_another_process(url) == "acquired"


def test_a_sigkilled_holder_leaves_no_stale_lock(url: str, holders: list[Holder]) -> None:
    holders.append(first := Holder(url))
    first.kill()
    lock = _acquire_soon(url, "after the crash")
    try:
        assert _try_in_another_process(url).endswith(": after the crash")
    finally:
        lock.release()


def test_a_second_acquire_in_the_same_process_is_refused_too(url: str) -> None:
    first = server_lock.acquire(url, HOLDER)
    try:
        with pytest.raises(ServerAlreadyRunningError, match=HOLDER):
            server_lock.acquire(url, "the second")
        first.describe("renamed once bound")
        with pytest.raises(ServerAlreadyRunningError, match="renamed once bound"):
            server_lock.acquire(url, "the second")
    finally:
        first.release()
    server_lock.acquire(url, "the second").release()


def test_the_sqlite_lock_file_sits_beside_the_database_and_symlinks_share_it(
    tmp_path: Path,
) -> None:
    real = tmp_path / "real" / "h.db"
    real.parent.mkdir()
    (tmp_path / "link").symlink_to(real.parent)
    lock = server_lock.acquire(f"sqlite:///{real}", HOLDER)
    try:
        assert (real.parent / "h.db.server-lock").read_text() == HOLDER
        assert not real.exists()  # the lock does not open the database
        with pytest.raises(ServerAlreadyRunningError, match=HOLDER):
            server_lock.acquire(f"sqlite:///{tmp_path / 'link' / 'h.db'}", "via the link")
    finally:
        lock.release()
    assert (real.parent / "h.db.server-lock").read_text() == ""  # names no stopped server


def test_two_databases_sharing_one_data_folder_are_refused(
    tmp_path: Path, holders: list[Holder]
) -> None:
    first, second = (f"sqlite:///{tmp_path / name}" for name in ("one.db", "two.db"))
    shared = tmp_path / "trials"
    holders.append(Holder(first, HOLDER, shared))
    refused = _try_in_another_process(second, shared)
    assert refused == f"another server is running on the data folder {shared}: {HOLDER}"
    # Refused in this process, it lets its database's lock go again: a lock it kept would
    # refuse the next acquire here (a flock conflicts between two descriptors of one process).
    with pytest.raises(ServerAlreadyRunningError, match="the data folder"):
        server_lock.acquire(second, "this process", shared)
    server_lock.acquire(second, "this process").release()
    # Another folder is free.
    assert _try_in_another_process(second) == "acquired"
    assert _try_in_another_process(second, tmp_path / "elsewhere") == "acquired"
    holders[0].release()
    assert _try_in_another_process(second, shared) == "acquired"


@pytest.mark.parametrize("memory", ["sqlite://", "sqlite:///:memory:"])
def test_in_memory_sqlite_needs_no_lock(memory: str) -> None:
    first = server_lock.acquire(memory, HOLDER)
    second = server_lock.acquire(memory, "another")
    first.release()
    second.release()
    second.release()


def test_the_app_takes_the_lock_before_it_migrates_and_only_with_its_orchestrator(
    tmp_path: Path, holders: list[Holder], caplog: pytest.LogCaptureFixture
) -> None:
    database = tmp_path / "h.db"
    settings = Settings(
        database_url=f"sqlite:///{database}",
        data_dir=tmp_path / "data",
        admin_token="t",
        worker_processes=1,
    )
    holders.append(Holder(settings.database_url))
    with pytest.raises(ServerAlreadyRunningError, match=HOLDER), TestClient(create_app(settings)):
        pass
    assert not database.exists()  # not migrated
    assert not (tmp_path / "data").exists()
    refusals = [r for r in caplog.records if r.name == "handover.server"]
    assert len(refusals) == 1 and HOLDER in refusals[0].getMessage()
    with TestClient(create_app(settings, run_orchestrator=False)) as client:
        assert client.get("/api/health").status_code == 200  # no orchestrator: no lock


def test_postgresql_keeps_the_description_postgresql_stores_and_locks_per_database(
    tmp_path: Path, holders: list[Holder]
) -> None:
    base = postgresql_base_url()
    with database_url("postgresql", tmp_path) as url:
        assert base is not None
        long = "handover serve pid 4242 on http://a-rather-long-host-name.example.org:8765/é"
        holders.append(Holder(url, long))
        with pytest.raises(ServerAlreadyRunningError) as refused:
            server_lock.acquire(url, "the second")
        stored = long.encode("ascii", errors="replace").decode()[:63]
        assert refused.value.holder == stored
        with fresh_postgresql_database(base) as other:
            server_lock.acquire(other, "another database").release()


def test_a_second_handover_serve_is_refused_at_once_and_changes_nothing(tmp_path: Path) -> None:
    first = LiveServer(tmp_path)
    first.start()
    second: subprocess.Popen[str] | None = None
    database = tmp_path / "h.db"
    try:
        with httpx.Client(timeout=30) as client:
            created = client.post(
                f"{first.url}/api/sessions",
                headers=ADMIN,
                json={
                    "name": "s",
                    "config": {
                        "n_initial_trials": 3,
                        "batch_size": 2,
                        "max_trials": 5,
                        "watch_gate": False,
                    },
                },
            )
            assert created.status_code == 201, created.text
        session_id = created.json()["id"]
        # Trials the first server would be running: the second one's start-up would requeue
        # them. Taken from "queued" by the same conditional update as the orchestrator's
        # claim, so the first server never runs them itself.
        with closing(sqlite3.connect(database, timeout=30)) as db, db:
            parked = db.execute(
                "UPDATE trials SET state = 'running' WHERE session_id = ? "
                "AND state = 'queued' RETURNING id",
                (session_id,),
            ).fetchall()
        assert parked
        env = {k: v for k, v in os.environ.items() if not k.startswith("HANDOVER_")}
        env.update(
            {
                "HANDOVER_DATABASE_URL": f"sqlite:///{database}",
                "HANDOVER_DATA_DIR": str(tmp_path / "data-of-the-second"),
                "HANDOVER_ADMIN_TOKEN": "another-token",
                "HANDOVER_WORKER_PROCESSES": "1",
            }
        )
        started = time.monotonic()
        second = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--port", str(free_port()), "--no-demo"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        out, err = second.communicate(timeout=30)
        took = time.monotonic() - started
        assert second.returncode == 1, (out, err)
        ours = [line for line in err.splitlines() if line.startswith("handover:")]
        assert ours == [
            f"handover: another server is running on {database}: handover serve "
            f"pid {first.process.pid} on {first.url}; not starting"
        ], err
        assert "Traceback" not in err and "startup" not in err and "requeued" not in err
        assert took < 20, took
        assert not (tmp_path / "data-of-the-second").exists()
        with closing(sqlite3.connect(database, timeout=30)) as db, db:
            states = {
                state
                for (state,) in db.execute(
                    f"SELECT state FROM trials WHERE id IN ({','.join('?' * len(parked))})",
                    [trial_id for (trial_id,) in parked],
                )
            }
        assert states == {"running"}  # not requeued
        with httpx.Client(timeout=30) as client:
            assert client.get(f"{first.url}/api/health").status_code == 200
            assert (
                client.get(f"{first.url}/api/sessions/{session_id}", headers=ADMIN).status_code
                == 200
            )
        assert "requeued" not in (tmp_path / "server.log").read_text()
    finally:
        if second is not None and second.poll() is None:
            os.killpg(second.pid, signal.SIGKILL)
            second.wait(timeout=10)
        first.stop()
