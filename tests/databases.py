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
BACKENDS = ("sqlite", "postgresql")


def postgresql_base_url() -> str | None:
    return os.environ.get(POSTGRESQL_URL_ENV) or None


@contextmanager
def fresh_postgresql_database(base_url: str) -> Iterator[str]:
    """A new, empty database on the server of `base_url`; its URL. Dropped at the end."""
    name = f"handover_test_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(base_url, isolation_level="AUTOCOMMIT")
    try:
        _create_database(admin, name)
        try:
            yield make_url(base_url).set(database=name).render_as_string(hide_password=False)
        finally:
            with admin.connect() as connection:
                connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


def _create_database(admin: sa.Engine, name: str, attempts: int = 10) -> None:
    """CREATE DATABASE, tried again while another one is being created from the same
    template (PostgreSQL refuses a template "being accessed by other users", and tests in
    parallel workers create theirs at the same moment)."""
    for attempt in range(attempts):
        try:
            with admin.connect() as connection:
                connection.execute(sa.text(f'CREATE DATABASE "{name}"'))
            return
        except sa.exc.OperationalError as exc:
            if "being accessed by other users" not in str(exc) or attempt == attempts - 1:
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
