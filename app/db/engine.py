"""Engine, sessions and migrations at start-up.

SQLite is the embedded default and is tuned here for a web server with a worker pool beside
it: WAL journal (readers never block the writer), a busy timeout (a writer waits for the
lock instead of failing), foreign keys enforced, and ``synchronous`` FULL by default: every
commit is fsynced before it returns, so an acknowledged rating survives a power cut too,
not only a crash of the server process (the server commits its raters' answers in groups,
one fsync per group: app/services/writing.py). An engine for writes that may be lost in a
power cut (the server's trial states and fits: trials are re-run, fits redone) may
choose NORMAL, durable across a process crash, which is what WAL needs. Any other URL,
e.g. PostgreSQL, is used unchanged.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import StaticPool

from app.resources import resource_root

# Longer than the driver's own 5 s default: under load a writer had better wait than fail.
SQLITE_BUSY_TIMEOUT_MS = 10_000

# alembic.ini and migrations/: beside app/ in a checkout, in the wheel's data files otherwise.
ALEMBIC_INI = resource_root() / "alembic.ini"
MIGRATIONS_DIR = resource_root() / "migrations"


SQLITE_SYNCHRONOUS = ("FULL", "NORMAL")


def make_engine(
    url: str,
    *,
    sqlite_foreign_keys: bool = True,
    echo: bool = False,
    sqlite_immediate: bool = True,
    pool_size: int | None = None,
    sqlite_synchronous: str = "FULL",
) -> Engine:
    """An engine for ``url``; for SQLite, every new connection gets the pragmas above.

    ``sqlite_immediate``: every SQLite transaction starts with ``BEGIN IMMEDIATE``, taking
    the write lock at its start. A deferred transaction that reads and then writes cannot
    wait for the lock when another connection committed in between (WAL answers "database
    is locked" at once, the busy timeout does not apply); an immediate one waits up to the
    busy timeout. The price: every transaction, reads included, holds the write lock, so
    transactions of this engine run one at a time (each takes a few milliseconds here).

    ``pool_size``: connections kept by the pool (SQLAlchemy's default, 5, when None), with
    as many again allowed beyond it.

    ``sqlite_synchronous``: "FULL" (each commit fsynced: survives a power cut) or "NORMAL"
    (survives a crash of the process; a power cut may lose the last commits).

    ``sqlite_foreign_keys=False`` is for migrations only: Alembic's batch mode on SQLite
    copies and drops tables, which enforced foreign keys would refuse or cascade.
    An in-memory SQLite database is shared by all threads (one connection, StaticPool),
    so that a test server in another thread sees the same tables.
    """
    if sqlite_synchronous not in SQLITE_SYNCHRONOUS:
        raise ValueError(
            f"sqlite_synchronous must be one of {SQLITE_SYNCHRONOUS}, got {sqlite_synchronous!r}"
        )
    parsed = make_url(url)
    sizing: dict[str, Any] = (
        {} if pool_size is None else {"pool_size": pool_size, "max_overflow": pool_size}
    )
    if parsed.get_backend_name() != "sqlite":
        return create_engine(url, echo=echo, pool_pre_ping=True, **sizing)

    in_memory = parsed.database in (None, "", ":memory:")
    options: dict[str, Any] = {"connect_args": {"check_same_thread": False}}
    if in_memory:
        options["poolclass"] = StaticPool
    else:
        options.update(sizing)
    engine = create_engine(url, echo=echo, **options)

    @event.listens_for(engine, "connect")
    def _set_sqlite_pragmas(dbapi_connection: Any, _connection_record: Any) -> None:
        cursor = dbapi_connection.cursor()
        try:
            cursor.execute(f"PRAGMA busy_timeout = {SQLITE_BUSY_TIMEOUT_MS}")
            if not in_memory:
                cursor.execute("PRAGMA journal_mode = WAL")
            cursor.execute(f"PRAGMA synchronous = {sqlite_synchronous}")
            cursor.execute(f"PRAGMA foreign_keys = {'ON' if sqlite_foreign_keys else 'OFF'}")
        finally:
            cursor.close()
        if sqlite_immediate:
            dbapi_connection.isolation_level = None  # the driver's own BEGIN is off

    if sqlite_immediate:

        @event.listens_for(engine, "begin")
        def _begin_immediate(connection: Any) -> None:
            connection.exec_driver_sql("BEGIN IMMEDIATE")

    return engine


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions on ``engine``; objects stay readable after commit (``expire_on_commit=False``)."""
    return sessionmaker(bind=engine, expire_on_commit=False)


@contextmanager
def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    """A session that commits when the block ends normally and rolls back when it raises.

    For FastAPI, wrap it in a dependency of the API layer::

        def get_db(request: Request) -> Iterator[Session]:
            with session_scope(request.app.state.sessionmaker) as db:
                yield db

    Code whose response promises durability (a 2xx for a rating) should still call
    ``db.commit()`` itself before it returns, so the commit happens before the response.
    """
    session = factory()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def alembic_config(url: str) -> Config:
    """Alembic's configuration for ``url``, independent of the working directory.

    It reads ``alembic.ini`` and points ``script_location`` at ``migrations/``, both found by
    ``app.resources.resource_root`` (a source checkout or an installed wheel). The URL goes
    to ``migrations/env.py`` through ``Config.attributes``, not the ini file, so a ``%`` in a
    password needs no escaping.
    """
    if not (MIGRATIONS_DIR / "env.py").is_file():
        raise FileNotFoundError(f"{MIGRATIONS_DIR} holds no env.py: the installation is damaged")
    config = Config(str(ALEMBIC_INI))
    config.set_main_option("script_location", str(MIGRATIONS_DIR))
    config.attributes["database_url"] = url
    config.attributes["configure_logging"] = False  # keep the server's own logging
    return config


def upgrade_to_head(url: str) -> None:
    """Apply every migration not yet applied to the database at ``url`` (idempotent)."""
    command.upgrade(alembic_config(url), "head")
