"""One writer at a time inside the server process, without SQLite's sleeping busy handler.

SQLite takes one writer at a time. Threads that meet a held write lock wait in SQLite's busy
handler, which sleeps in growing steps (up to 100 ms each): under 8 busy clients a few
answers waited half a second. Instead, every write transaction of the server runs inside
`writing(...)`: a process-wide lock hands the database to one writer at a time and the next
one starts the moment the lock is released. Inside it, the writer engine's transactions
begin IMMEDIATE (app.db.engine), so a read-then-write never meets a stale snapshot. Reads use
their own engine with plain deferred transactions and never wait (WAL).

One server process per database (see the orchestrator); other processes (the CLI's export
and import) still meet SQLite's own busy timeout.

Raters' answers, the server's most frequent write, go through `GroupWriter`: one thread
that commits the answers waiting at that moment in one transaction (one commit, one WAL
write, one pass through the gate per group), and hands each request its result only after
that commit.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import queue
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger("handover.writing")
T = TypeVar("T")
WRITE_GATE = threading.RLock()


@contextmanager
def writing(make_db: sessionmaker[Session]) -> Iterator[Session]:
    """A writer session, used under the process-wide write gate; closed at the end."""
    with WRITE_GATE:
        db = make_db()
        try:
            yield db
        finally:
            db.close()


# Answers the group writer commits together at most (a bound on one transaction's length).
MAX_GROUP = 64
STOP_TIMEOUT_S = 5.0


@dataclass
class _Job:
    fn: Callable[[Session], Any]
    future: asyncio.Future[Any]
    loop: asyncio.AbstractEventLoop


class GroupWriter:
    """One thread that commits the server's answers in groups (group commit).

    `await writer.run(fn)` queues `fn(db)` and returns its result once the transaction
    that holds its writes is COMMITTED, so a 2xx built from it still means "stored". The
    thread takes every job waiting when it becomes free (at most `MAX_GROUP`), runs them one
    after the other in one writer session under the write gate, commits once, then resolves
    their futures. Nothing waits to fill a group: a lone answer is committed at once.

    Each job must do its writes inside its own SAVEPOINT and not commit (the feedback
    service's `commit=False`). A job raising one of `expected` (e.g. a rejected answer) has
    rolled back its own savepoint: it gets its exception and the group goes on. Any other
    failure (a job's unexpected error, or the commit itself) rolls the group back and runs
    each of its jobs again alone, in a transaction of its own, so one bad answer never takes
    the others down. Jobs therefore must be safe to run again after a rollback (they
    read what they need inside the transaction).
    """

    def __init__(
        self,
        make_db: sessionmaker[Session],
        *,
        expected: tuple[type[Exception], ...] = (),
        max_group: int = MAX_GROUP,
    ) -> None:
        self._make_db = make_db
        self._expected = expected
        self._max_group = max_group
        self._queue: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._accepting = False
        self.groups = 0  # groups committed, the jobs in them, the largest (for the log)
        self.jobs = 0
        self.largest_group = 0

    def start(self) -> None:
        self._accepting = True
        self._thread = threading.Thread(target=self._serve, name="group-writer", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Commit what is queued, then end the thread; later jobs fail at once."""
        self._accepting = False
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout_s)
            if not self._thread.is_alive():
                # A job queued between run()'s check and the thread's exit: nobody else
                # will answer it (the thread only drains the queue before it ends).
                self._fail_queued()
            self._thread = None
            log.info(
                "group writer: %d answers committed in %d groups (largest %d)",
                self.jobs,
                self.groups,
                self.largest_group,
            )

    def _fail_queued(self) -> None:
        while True:
            try:
                late = self._queue.get_nowait()
            except queue.Empty:
                return
            if late is not None:
                _resolve([(late, RuntimeError("the group writer stopped"), False)])

    async def run(self, fn: Callable[[Session], T]) -> T:
        """fn(db)'s result (or its exception) once its transaction is committed."""
        if not self._accepting:
            raise RuntimeError("the group writer is not running")
        loop = asyncio.get_running_loop()
        future: asyncio.Future[T] = loop.create_future()
        self._queue.put(_Job(fn, future, loop))
        return await future

    # ---------------------------------------------------------------- the writer thread

    def _serve(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                break
            jobs = [job]
            last = False
            while len(jobs) < self._max_group:
                try:
                    more = self._queue.get_nowait()
                except queue.Empty:
                    break
                if more is None:
                    last = True
                    break
                jobs.append(more)
            self._run_group(jobs)
            if last:
                break
        self._fail_queued()  # jobs queued after stop(): nobody will run them

    def _run_group(self, jobs: list[_Job]) -> None:
        outcomes = self._attempt(jobs)
        if outcomes is None:  # the group failed as a whole: each job alone
            outcomes = []
            for job in jobs:
                alone = self._attempt([job])
                outcomes.extend(alone if alone is not None else [])
        _resolve(outcomes)

    def _attempt(self, jobs: list[_Job]) -> list[tuple[_Job, Any, bool]] | None:
        """Run the jobs in one transaction and commit: (job, result or exception, ok) each.
        None if a group of several failed as a whole (rolled back); a lone job always gets
        its outcome."""
        outcomes: list[tuple[_Job, Any, bool]] = []
        try:
            with writing(self._make_db) as db:
                for job in jobs:
                    try:
                        outcomes.append((job, job.fn(db), True))
                    except self._expected as exc:
                        outcomes.append((job, exc, False))
                db.commit()
        except Exception as exc:
            if len(jobs) > 1:
                log.warning(
                    "a group of %d answers failed (%s: %s); committing them one by one",
                    len(jobs),
                    type(exc).__name__,
                    exc,
                )
                return None
            return [(jobs[0], exc, False)]
        self.groups += 1
        self.jobs += len(jobs)
        self.largest_group = max(self.largest_group, len(jobs))
        return outcomes


def _resolve(outcomes: list[tuple[_Job, Any, bool]]) -> None:
    """Hand each job its outcome on its event loop (one wake-up per loop)."""
    by_loop: dict[asyncio.AbstractEventLoop, list[tuple[_Job, Any, bool]]] = {}
    for outcome in outcomes:
        by_loop.setdefault(outcome[0].loop, []).append(outcome)
    for loop, some in by_loop.items():
        with contextlib.suppress(RuntimeError):  # a closed loop: nobody waits any more
            loop.call_soon_threadsafe(_set_outcomes, some)


def _set_outcomes(outcomes: list[tuple[_Job, Any, bool]]) -> None:
    for job, value, ok in outcomes:
        if job.future.done():  # the request was cancelled meanwhile
            continue
        if ok:
            job.future.set_result(value)
        else:
            job.future.set_exception(value)
