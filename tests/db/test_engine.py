"""The engine's SQLite settings are in force on real connections, and the session helpers
commit, roll back and keep timestamps in UTC."""

from __future__ import annotations

import datetime as dt
import threading
import time

import pytest
import sqlalchemy as sa
from sqlalchemy import Engine

from app.db import models
from app.db.engine import SQLITE_BUSY_TIMEOUT_MS, make_engine, make_sessionmaker, session_scope


def pragma(engine: Engine, name: str) -> object:
    with engine.connect() as connection:
        return connection.exec_driver_sql(f"PRAGMA {name}").scalar()


def test_sqlite_file_connections_have_wal_busy_timeout_foreign_keys_and_full_sync(
    engine: Engine,
) -> None:
    assert pragma(engine, "journal_mode") == "wal"
    assert pragma(engine, "busy_timeout") == SQLITE_BUSY_TIMEOUT_MS
    assert pragma(engine, "foreign_keys") == 1
    assert pragma(engine, "synchronous") == 2  # FULL: fsynced before the commit returns


def test_an_engine_may_trade_power_cut_durability_for_speed(db_url: str) -> None:
    engine = make_engine(db_url, sqlite_synchronous="NORMAL")
    assert pragma(engine, "synchronous") == 1  # NORMAL: survives a crash of the process
    engine.dispose()
    with pytest.raises(ValueError, match="sqlite_synchronous must be one of"):
        make_engine(db_url, sqlite_synchronous="OFF")


def test_migration_connections_may_leave_foreign_keys_off(db_url: str) -> None:
    engine = make_engine(db_url, sqlite_foreign_keys=False)
    assert pragma(engine, "foreign_keys") == 0
    assert pragma(engine, "journal_mode") == "wal"
    engine.dispose()


def test_a_writer_waits_for_the_lock_instead_of_failing(db_url: str) -> None:
    first, second = make_engine(db_url), make_engine(db_url)
    insert_session = sa.text(
        "INSERT INTO sessions (name, config, join_code) VALUES (:name, '{}', :name)"
    )
    second_finished = threading.Event()
    errors: list[BaseException] = []

    def write_while_locked() -> None:
        try:
            with second.begin() as connection:
                connection.execute(insert_session, {"name": "second"})
        except BaseException as error:  # reported to the test below
            errors.append(error)
        second_finished.set()

    with first.begin() as connection:
        connection.execute(insert_session, {"name": "first"})  # holds the write lock
        writer = threading.Thread(target=write_while_locked)
        writer.start()
        time.sleep(0.3)
        assert not second_finished.is_set()  # waiting, not failed with "database is locked"
    writer.join(timeout=10)
    assert errors == []
    with first.connect() as connection:
        assert connection.execute(sa.text("SELECT count(*) FROM sessions")).scalar() == 2
    first.dispose()
    second.dispose()


def test_an_in_memory_database_is_shared_between_threads() -> None:
    engine = make_engine("sqlite://")
    models.Base.metadata.create_all(engine)
    factory = make_sessionmaker(engine)
    with session_scope(factory) as db:
        db.add(models.AdminCredential(token_hash="abc"))

    counted: list[int] = []

    def count_in_another_thread() -> None:
        with session_scope(factory) as db:
            counted.append(db.scalar(sa.select(sa.func.count(models.AdminCredential.id))) or 0)

    thread = threading.Thread(target=count_in_another_thread)
    thread.start()
    thread.join(timeout=10)
    assert counted == [1]
    engine.dispose()


def test_session_scope_commits_on_success_and_rolls_back_on_error(engine: Engine) -> None:
    factory = make_sessionmaker(engine)
    with session_scope(factory) as db:
        db.add(models.AdminCredential(token_hash="kept"))
    with pytest.raises(RuntimeError), session_scope(factory) as db:
        db.add(models.AdminCredential(token_hash="dropped"))
        db.flush()
        raise RuntimeError("the request failed")
    with session_scope(factory) as db:
        assert db.scalars(sa.select(models.AdminCredential.token_hash)).all() == ["kept"]


def test_timestamps_come_back_timezone_aware_in_utc(engine: Engine) -> None:
    factory = make_sessionmaker(engine)
    in_singapore = dt.datetime(2026, 12, 12, 18, 30, tzinfo=dt.timezone(dt.timedelta(hours=8)))
    with session_scope(factory) as db:
        credential = models.AdminCredential(token_hash="t", created_at=in_singapore)
        db.add(credential)
        default_stamped = models.AdminCredential(token_hash="u")
        db.add(default_stamped)
    with session_scope(factory) as db:
        stored = db.get(models.AdminCredential, credential.id)
        assert stored is not None
        assert stored.created_at == dt.datetime(2026, 12, 12, 10, 30, tzinfo=dt.UTC)
        assert stored.created_at.utcoffset() == dt.timedelta(0)
        later = db.get(models.AdminCredential, default_stamped.id)
        assert later is not None
        assert abs(later.created_at - dt.datetime.now(dt.UTC)) < dt.timedelta(minutes=1)


def test_server_default_timestamps_read_back_in_utc(engine: Engine) -> None:
    with engine.begin() as connection:
        connection.exec_driver_sql("INSERT INTO admin_credentials (token_hash) VALUES ('raw')")
    with session_scope(make_sessionmaker(engine)) as db:
        created_at = db.scalars(sa.select(models.AdminCredential.created_at)).one()
    assert created_at.tzinfo == dt.UTC
    assert abs(created_at - dt.datetime.now(dt.UTC)) < dt.timedelta(minutes=1)


def test_naive_timestamps_are_refused(engine: Engine) -> None:
    factory = make_sessionmaker(engine)
    with pytest.raises(sa.exc.StatementError, match="naive datetime"), session_scope(factory) as db:
        db.add(models.AdminCredential(token_hash="n", created_at=dt.datetime(2026, 12, 12)))
        db.flush()
