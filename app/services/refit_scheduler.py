"""When a session's refit starts, and running it: coalesced batch checks (after answers
and finished trials), an admin's forced refit, the refit in the refit pool, its results
stored and the next batch queued, its errors noted and retried.

One check or refit per session at a time (`busy`); in-process, so one server process per
database.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool

from sqlalchemy.orm import Session

from app.db import models
from app.services import refits
from app.services.batches import batch_progress, next_batch_exists
from app.services.db_work import DbWork
from app.services.loop_tasks import LoopTasks
from app.services.process_pools import WorkerPool

log = logging.getLogger("handover.orchestrator")
REFIT_RETRY_DELAY_S = 10.0
# A batch check waits this long before it reads, so answers arriving meanwhile share it.
BATCH_CHECK_DELAY_S = 0.02


class RefitScheduler:
    """The refit guard of one server process; `wake()` is called when a refit (or a check
    that found nothing to do: not then) may have queued trials."""

    def __init__(
        self, db: DbWork, pool: WorkerPool, loop_tasks: LoopTasks, *, wake: Callable[[], None]
    ) -> None:
        self._db = db
        self._pool = pool
        self._loop_tasks = loop_tasks
        self._wake = wake
        self.refitting: set[int] = set()
        self.checks_pending: set[int] = set()
        self.busy: set[int] = set()  # a check or refit of the session is running
        self._recheck: set[int] = set()
        self.last_refit_error: dict[int, str] = {}

    def check_session(self, session_id: int) -> None:
        """Refit the session if its newest batch is complete.

        Callable from any thread (the sync routes run in a thread pool). Checks are
        coalesced: answers arriving while a check is queued (it waits
        `BATCH_CHECK_DELAY_S` before reading) share it, and a check asked for while another
        one runs is run again after it, so no completing answer is missed.
        """

        def check() -> None:
            if session_id in self.busy:
                self._recheck.add(session_id)
            elif session_id not in self.checks_pending:
                self.checks_pending.add(session_id)
                self._loop_tasks.spawn(self._maybe_refit(session_id))

        self._loop_tasks.call_soon(check)

    async def force_refit(self, session_id: int, *, check_wait_s: float) -> tuple[bool, str]:
        """Admin: refit now on the feedback there is. Returns (started, why not).

        A batch check in flight (milliseconds: every answer asks for one) is waited for,
        at most `check_wait_s`; a running refit is not."""
        waited_s = 0.0
        while (
            session_id in self.busy and session_id not in self.refitting and waited_s < check_wait_s
        ):
            await asyncio.sleep(0.01)
            waited_s += 0.01
        if session_id in self.busy:
            return False, "a refit or batch check of this session is running; try again"
        self.busy.add(session_id)
        try:
            inputs = await asyncio.to_thread(
                self._db.with_reader, lambda db: self.refit_inputs(db, session_id, True)
            )
        except Exception as exc:
            self.busy.discard(session_id)
            return False, f"could not read the session: {exc}"
        if inputs is None:
            self.busy.discard(session_id)
            return False, "nothing to refit: the session is not active or has no feedback yet"
        self._loop_tasks.spawn(self._refit(session_id, inputs))
        return True, "refit started"

    async def _maybe_refit(self, session_id: int) -> None:
        """The batch check: refit when the newest batch is complete. It starts
        `BATCH_CHECK_DELAY_S` after the first answer that asked for it, so that the answers
        of that moment share one check (under load, one check per delay, not per answer)."""
        await asyncio.sleep(BATCH_CHECK_DELAY_S)
        self.checks_pending.discard(session_id)
        if session_id in self.busy:
            self._recheck.add(session_id)
            return
        self.busy.add(session_id)
        try:
            inputs = await asyncio.to_thread(
                self._db.with_reader, lambda db: self.refit_inputs(db, session_id, False)
            )
        except Exception:
            log.exception("batch check of session %d failed; retrying", session_id)
            self.busy.discard(session_id)
            self._retry_later(session_id)
            return
        if inputs is None:
            self._release(session_id, queued=False)
            return
        await self._refit(session_id, inputs)

    async def _refit(self, session_id: int, inputs: refits.RefitInputs) -> None:
        """Compute in the refit process, store, queue the next batch; `busy` is held."""
        self.refitting.add(session_id)
        pool = self._pool.executor
        assert pool is not None
        try:
            loop = asyncio.get_running_loop()
            result = await loop.run_in_executor(pool, refits.compute_refit, inputs)
            await self._db.store(
                lambda db: refits.store_refit(db, inputs, result, queue_next=inputs.batch_complete)
            )
            self.last_refit_error.pop(session_id, None)
        except Exception as exc:
            if isinstance(exc, BrokenProcessPool):
                self._pool.replace(pool)
            self.last_refit_error[session_id] = f"{type(exc).__name__}: {exc}"
            log.exception(
                "refit of session %d failed; the session keeps its policy and "
                "the refit is tried again in %.0f s",
                session_id,
                REFIT_RETRY_DELAY_S,
            )
            self._retry_later(session_id)
        finally:
            self.refitting.discard(session_id)
            self._release(session_id, queued=True)

    def _release(self, session_id: int, *, queued: bool) -> None:
        """The session's check or refit ended; `queued`: trials may have been queued (the
        dispatcher is woken only then: a check that found nothing to do queued nothing)."""
        self.busy.discard(session_id)
        if queued:
            self._wake()
        if session_id in self._recheck:
            self._recheck.discard(session_id)
            self.check_session(session_id)

    def _retry_later(self, session_id: int) -> None:
        loop = self._loop_tasks.loop
        if loop is not None:
            loop.call_later(REFIT_RETRY_DELAY_S, self.check_session, session_id)

    def refit_inputs(self, db: Session, session_id: int, forced: bool) -> refits.RefitInputs | None:
        """The refit's inputs, or None when there is nothing to refit (for a batch check:
        the newest batch is not complete, or a newer one exists)."""
        session = db.get(models.LearningSession, session_id)
        if session is None or session.state != "active":
            return None
        progress = batch_progress(db, session)
        if progress.batch_index is None:
            return None
        newer = next_batch_exists(db, session_id, progress.batch_index)
        if not forced and (not progress.complete or newer):
            return None
        # A forced refit moves a stuck batch on (e.g. its last trial got only "can't tell"
        # and skips) once all of its trials are finished.
        all_finished = (
            progress.n_created == progress.n_trials and progress.n_finished == progress.n_trials
        )
        queue_next = not newer and (progress.complete or (forced and all_finished))
        return refits.gather_inputs(
            db, session, trigger="admin" if forced else "batch", batch_complete=queue_next
        )
