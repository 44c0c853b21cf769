"""The databases the tests run on: a real SQLite file always, and a real PostgreSQL server
when `HANDOVER_TEST_POSTGRESQL_URL` names a database on it whose role may create
databases (`.ci/run` starts one on loopback and sets it). Each use gets a fresh database
of its own, dropped afterwards, so tests running in parallel never share one."""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import sqlalchemy as sa
from sqlalchemy.engine import make_url

POSTGRESQL_URL_ENV = "HANDOVER_TEST_POSTGRESQL_URL"
# fixture params: `-m "not postgresql"` leaves the PostgreSQL half out
BACKENDS = ("sqlite", pytest.param("postgresql", marks=pytest.mark.postgresql))


def postgresql_base_url() -> str | None:
    return os.environ.get(POSTGRESQL_URL_ENV) or None


@contextmanager
def fresh_postgresql_database(base_url: str) -> Iterator[str]:
    """A new, empty database on the server of `base_url`; its URL. Dropped at the end."""
    name = f"handover_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base_url, isolation_level="AUTOCOMMIT")
    try:
        _execute_retried(admin, f'CREATE DATABASE "{name}"')
        try:
            yield make_url(base_url).set(database=name).render_as_string(hide_password=False)
        finally:
            _execute_retried(admin, f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
    finally:
        admin.dispose()


# Refusals that pass within moments: another CREATE DATABASE copying the same template, or
# a server process (autovacuum) still in the database that DROP ... WITH (FORCE) may not
# end without pg_signal_backend.
PASSING_REFUSALS = ("being accessed by other users", "pg_signal_backend")


def _execute_retried(admin: sa.Engine, statement: str, attempts: int = 10) -> None:
    """Run `statement` (autocommit), again while the server gives a passing refusal."""
    for attempt in range(attempts):
        try:
            with admin.connect() as connection:
                connection.execute(sa.text(statement))
            return
        except sa.exc.DBAPIError as exc:
            passing = any(refusal in str(exc) for refusal in PASSING_REFUSALS)
            if not passing or attempt == attempts - 1:
                raise
            time.sleep(0.2 * (attempt + 1))


@contextmanager
def database_url(backend: str, directory: Path) -> Iterator[str]:
    """A fresh database of `backend`: a SQLite file in `directory`, or a PostgreSQL
    database (the test is skipped when no server is configured)."""
    if backend == "sqlite":
        yield f"sqlite:///{directory / 'handover.db'}"
        return
    base = postgresql_base_url()
    if base is None:
        pytest.skip(f"no PostgreSQL server: set {POSTGRESQL_URL_ENV} (.ci/run does)")
    with fresh_postgresql_database(base) as url:
        yield url
