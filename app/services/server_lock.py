"""One server per database: a lock that `handover serve` takes before it touches anything.

Why: the server assumes it is alone on its database. Held items, the next-item lock, the
refit guard and the write gate live in its process (app.services.holds, .orchestrator,
.writing), and it requeues the trials left "running" whose leases lapsed: a live server
renews its own, but a second server would claim the first one's queued trials as its own.
A second server on the same database would corrupt the first one's state at its start-up,
before it even tried to bind its port. Taking this lock is the first thing a server does;
a second one is refused at once, naming the server that holds it, and changes nothing.

The lock dies with its process, so a crashed or SIGKILLed server never leaves a stale lock:

- SQLite file: `flock` on `<database file>.server-lock` beside the database (symlinks
  resolved, so two paths to one file share one lock). The holder writes its description
  into the file; a refused server reads it for its message. The file stays when the server
  stops (removing it would let two servers lock two different files); it is emptied then,
  but a killed server's description stays in it: only the OS lock counts.
- PostgreSQL: a session-level advisory lock on one dedicated connection kept open for the
  process's lifetime; the holder's description is that connection's `application_name`,
  which a refused server reads from `pg_stat_activity`. Advisory locks are per database,
  so servers on different databases of one PostgreSQL server do not meet.
- In-memory SQLite: nothing to share with another process; the lock does nothing.

The data folder is locked too (`flock` on `<data folder>/.server-lock`, as for a SQLite
file): two servers on two databases but one data folder would write their trials' files
into the same `trials/<id>/` folders, each overwriting the other's (trial ids restart in
every database).
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
from pathlib import Path

import sqlalchemy as sa
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from app.services.errors import ConflictError

log = logging.getLogger("handover.server_lock")

LOCK_SUFFIX = ".server-lock"
# One key for every handover server: the advisory lock is per database already.
ADVISORY_KEY = int.from_bytes(
    hashlib.sha256(b"handover-lab serve").digest()[:8], "big", signed=True
)
# PostgreSQL keeps NAMEDATALEN - 1 bytes of an application_name (and turns non-ASCII into ?).
APPLICATION_NAME_MAX = 63
HOLDER_MAX_BYTES = 4096


class ServerAlreadyRunningError(ConflictError):
    """Another server holds the database's lock; `holder` is its own description."""

    def __init__(self, holder: str, database: str) -> None:
        super().__init__(f"another server is running on {database}: {holder}")
        self.holder = holder
        self.database = database


class ServerLock:
    """A held lock. This base class holds nothing (in-memory SQLite, unknown backends)."""

    def describe(self, holder: str) -> None:
        """Replace the holder's description (once the server knows the address it bound)."""

    def release(self) -> None:
        """Let another server start on the database; calling it again does nothing."""


class _FileLock(ServerLock):
    """flock on the lock file; the open descriptor is the lock (not inherited: O_CLOEXEC)."""

    def __init__(self, fd: int) -> None:
        self._fd: int | None = fd

    def describe(self, holder: str) -> None:
        if self._fd is None:
            return
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, holder.encode(), 0)

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)  # while still held: no server is named once it stops
        finally:
            os.close(fd)  # closing the only descriptor drops the flock


class _AdvisoryLock(ServerLock):
    """The advisory lock, held by the session of `connection` (autocommit: the connection
    never sits idle inside a transaction for the server's lifetime)."""

    def __init__(self, engine: sa.Engine, connection: sa.Connection) -> None:
        self._engine = engine
        self._connection: sa.Connection | None = connection

    def describe(self, holder: str) -> None:
        if self._connection is not None:
            _set_application_name(self._connection, holder)

    def release(self) -> None:
        connection, self._connection = self._connection, None
        if connection is None:
            return
        try:
            connection.execute(sa.text("SELECT pg_advisory_unlock(:key)"), {"key": ADVISORY_KEY})
        except sa.exc.DBAPIError:
            log.warning(
                "the server lock could not be released explicitly; closing its "
                "connection releases it",
                exc_info=True,
            )
        finally:
            connection.close()
            self._engine.dispose()


def holder_description(program: str, base_url: str) -> str:
    """How a server names itself in the lock, e.g. "handover serve pid 1234 on
    http://127.0.0.1:8000": what a refused server prints, so that one can find and stop it."""
    return f"{program} pid {os.getpid()} on {base_url}"


class _Locks(ServerLock):
    """Several locks held together (the database's and the data folder's)."""

    def __init__(self, locks: list[ServerLock]) -> None:
        self._locks = locks

    def describe(self, holder: str) -> None:
        for lock in self._locks:
            lock.describe(holder)

    def release(self) -> None:
        for lock in reversed(self._locks):
            lock.release()


def acquire(database_url: str, holder: str, data_dir: Path | None = None) -> ServerLock:
    """The database's server lock and, given `data_dir`, the data folder's, described by
    `holder` (e.g. "handover serve pid 1234 on http://127.0.0.1:8000");
    ServerAlreadyRunningError naming the holder when another process has either. Keep the
    returned lock for as long as the server runs."""
    database = _acquire_database(database_url, holder)
    if data_dir is None:
        return database
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
        folder = _acquire_file(
            data_dir.resolve() / LOCK_SUFFIX, holder, f"the data folder {data_dir.resolve()}"
        )
    except BaseException:
        database.release()
        raise
    return _Locks([database, folder])


def _acquire_database(database_url: str, holder: str) -> ServerLock:
    url = make_url(database_url)
    backend = url.get_backend_name()
    if backend == "sqlite":
        if url.database in (None, "", ":memory:"):
            return ServerLock()
        database = Path(url.database).resolve()
        return _acquire_file(lock_path(database), holder, str(database))
    if backend == "postgresql":
        return _acquire_advisory(database_url, holder)
    log.warning(
        "no server lock for %s databases: nothing stops a second server on this database", backend
    )
    return ServerLock()


def lock_path(database: Path) -> Path:
    """The lock file of a SQLite database file."""
    return database.with_name(database.name + LOCK_SUFFIX)


def _acquire_file(path: Path, holder: str, what: str) -> ServerLock:
    """flock on the file `path`, guarding `what` (named in a refusal)."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            running = os.pread(fd, HOLDER_MAX_BYTES, 0).decode(errors="replace").strip()
        finally:
            os.close(fd)
        raise ServerAlreadyRunningError(
            running or "a server that has not written its description yet", what
        ) from None
    except BaseException:
        os.close(fd)
        raise
    lock = _FileLock(fd)
    try:
        lock.describe(holder)
    except BaseException:
        lock.release()
        raise
    return lock


def _acquire_advisory(database_url: str, holder: str) -> ServerLock:
    url = make_url(database_url)
    engine = sa.create_engine(url, poolclass=NullPool, isolation_level="AUTOCOMMIT")
    try:
        connection = engine.connect()
    except BaseException:
        engine.dispose()
        raise
    try:
        _set_application_name(connection, holder)
        locked = connection.scalar(
            sa.text("SELECT pg_try_advisory_lock(:key)"), {"key": ADVISORY_KEY}
        )
        if not locked:
            running = _advisory_holder(connection)
            raise ServerAlreadyRunningError(running, _describe_database(url))
    except BaseException:
        connection.close()
        engine.dispose()
        raise
    return _AdvisoryLock(engine, connection)


def _set_application_name(connection: sa.Connection, holder: str) -> None:
    """The holder's description as the connection's application_name, cut to what
    PostgreSQL keeps (set_config takes a bound parameter; SET does not)."""
    name = holder.encode("ascii", errors="replace").decode()[:APPLICATION_NAME_MAX]
    connection.execute(
        sa.text("SELECT set_config('application_name', :name, false)"), {"name": name}
    )


def _advisory_holder(connection: sa.Connection) -> str:
    """The application_name of the session holding the lock in this database. A bigint
    advisory key shows in pg_locks as classid (high 32 bits), objid (low) and objsubid 1."""
    row = connection.execute(
        sa.text(
            "SELECT a.application_name, a.pid FROM pg_locks l "
            "JOIN pg_stat_activity a ON a.pid = l.pid "
            "WHERE l.locktype = 'advisory' AND l.granted AND l.objsubid = 1 "
            "AND l.classid::bigint = :classid AND l.objid::bigint = :objid "
            "AND l.database = (SELECT oid FROM pg_database WHERE datname = current_database())"
        ),
        {"classid": (ADVISORY_KEY >> 32) & 0xFFFF_FFFF, "objid": ADVISORY_KEY & 0xFFFF_FFFF},
    ).first()
    if row is None:
        return "a server that has just stopped (try again)"
    name, pid = row
    return name or f"an unnamed connection (PostgreSQL backend pid {pid})"


def _describe_database(url: sa.URL) -> str:
    return url.render_as_string(hide_password=True)
