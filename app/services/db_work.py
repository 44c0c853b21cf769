"""The orchestrator's database work: writer sessions under the process-wide write gate,
read sessions without it, and writes retried while the database is locked."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import TypeVar

from sqlalchemy.orm import Session, sessionmaker

from app.services.writing import writing

log = logging.getLogger("handover.orchestrator")
RETRY_DELAY_S = 2.0
STORE_ATTEMPTS = 5
T = TypeVar("T")


class DbWork:
    """Sessions for the orchestrator's parts: `make_db` writes, `make_read_db` reads."""

    def __init__(self, make_db: sessionmaker[Session], make_read_db: sessionmaker[Session]) -> None:
        self._make_db = make_db
        self._make_read_db = make_read_db

    def with_writer(self, fn: Callable[[Session], T]) -> T:
        """Run fn with a writer session under the process-wide write gate."""
        with writing(self._make_db) as db:
            return fn(db)

    def with_reader(self, fn: Callable[[Session], T]) -> T:
        """Run fn with a read session (no gate: reads never wait for writers in WAL)."""
        with self._make_read_db() as db:
            return fn(db)

    async def store(self, fn: Callable[[Session], T]) -> T:
        """Run a write in a thread, retrying a few times (the database may be locked by
        another process for a while); the last error propagates, and the row left running
        is requeued at the next start."""
        for attempt in range(STORE_ATTEMPTS):
            try:
                return await asyncio.to_thread(self.with_writer, fn)
            except Exception:
                if attempt == STORE_ATTEMPTS - 1:
                    raise
                log.exception("storing failed (attempt %d); retrying", attempt + 1)
                await asyncio.sleep(RETRY_DELAY_S)
        raise AssertionError("unreachable")
