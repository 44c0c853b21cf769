"""Which trials go to the trial pool, and what becomes of them: queued trials first, else
a done trial's files to restore; the ids running or not to be restored again; their
results stored (done, requeued, failed, restored)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from sqlalchemy.orm import Session

from app.services import queue, restoring
from app.services.db_work import RETRY_DELAY_S, DbWork
from app.services.loop_tasks import LoopTasks
from app.services.process_pools import WorkerPool
from app.services.simulation import InfrastructureError, SimulationJob, TrialOutput, run_job

log = logging.getLogger("handover.orchestrator")
STOP_TIMEOUT_S = 5.0


class TrialDispatcher:
    """The dispatch task of one server process; `on_finished(session_id)` is called after
    each new trial (not a restore) ends."""

    def __init__(
        self,
        db: DbWork,
        pool: WorkerPool,
        loop_tasks: LoopTasks,
        *,
        data_dir: Path,
        max_attempts: int,
        on_finished: Callable[[int], None],
    ) -> None:
        self._db = db
        self._pool = pool
        self._loop_tasks = loop_tasks
        self._data_dir = data_dir
        self._max_attempts = max_attempts
        self._on_finished = on_finished
        self._wake = asyncio.Event()
        self._running: set[int] = set()
        self._not_restored: set[int] = set()  # their restore met a pool or disk error
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._dispatch_forever())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            done, _ = await asyncio.wait({self._task}, timeout=STOP_TIMEOUT_S)
            if not done:
                log.warning("the trial dispatcher did not stop within %.0f s", STOP_TIMEOUT_S)

    def wake(self) -> None:
        """Tell the dispatcher that trials may have been queued (from any thread)."""
        self._loop_tasks.call_soon(self._wake.set)

    async def _dispatch_forever(self) -> None:
        """Claim and start trials while the pool has room; never dies of one error."""
        while True:
            try:
                while len(self._running) < self._pool.workers:
                    # read on the loop, where the sets change: the claim runs in a thread
                    skip = frozenset(self._running | self._not_restored)
                    claimed = await asyncio.to_thread(
                        self._db.with_writer, lambda db, skip=skip: self._claim(db, skip)
                    )
                    if claimed is None:
                        break
                    trial_id, session_id, job, restore = claimed
                    self._running.add(trial_id)
                    self._loop_tasks.spawn(
                        self._run_trial(trial_id, session_id, job, restore=restore)
                    )
            except Exception:  # e.g. the database locked by another process: try again soon
                log.exception("dispatching trials failed; retrying in %.0f s", RETRY_DELAY_S)
                await asyncio.sleep(RETRY_DELAY_S)
            self._wake.clear()
            await self._wait_for_wake(timeout_s=1.0)

    async def _wait_for_wake(self, *, timeout_s: float) -> None:
        """Until wake() or the timeout. Not asyncio.wait_for: on Python 3.11 it can swallow
        the task's cancellation when the event is set at the same moment (a wake() from a
        refit ending during stop()), and stop() then waited for the dispatcher forever."""
        waiter = asyncio.ensure_future(self._wake.wait())
        try:
            await asyncio.wait({waiter}, timeout=timeout_s)
        finally:
            waiter.cancel()

    def _claim(
        self, db: Session, skip: frozenset[int]
    ) -> tuple[int, int, SimulationJob, bool] | None:
        """A queued trial to run, else a done one whose files to restore (not in `skip`:
        running, or not to be restored again in this process), else None; with its job and
        whether it is a restore."""
        trial = queue.claim_next(db)
        restore = trial is None
        if trial is None:
            trial = restoring.next_to_restore(db, skip)
            if trial is None:
                return None
        try:
            return (trial.id, trial.session_id, queue.job_for(db, trial, self._data_dir), restore)
        except Exception as exc:  # the row cannot make a job (a bad policy row): fail it
            error = f"cannot build the job: {type(exc).__name__}: {exc}"
            if restore:
                restoring.mark_unrestorable(db, trial.id, error)
            else:
                queue.mark_error(db, trial.id, error, retry=False, max_attempts=self._max_attempts)
            log.exception("trial %d failed before it ran", trial.id)
            return None

    async def _run_trial(
        self, trial_id: int, session_id: int, job: SimulationJob, *, restore: bool = False
    ) -> None:
        pool = self._pool.executor
        assert pool is not None
        loop = asyncio.get_running_loop()
        try:
            try:
                output: TrialOutput = await loop.run_in_executor(pool, run_job, job)
            except (InfrastructureError, BrokenProcessPool, OSError) as exc:
                if isinstance(exc, BrokenProcessPool):
                    self._pool.replace(pool)
                if restore:  # not again in this process; the next start tries it again
                    self._not_restored.add(trial_id)
                    log.warning("trial %d: its files were not restored: %s", trial_id, exc)
                else:
                    await self._record_error(trial_id, f"{type(exc).__name__}: {exc}", retry=True)
            except Exception as exc:  # the simulation raised: the trial fails, the session goes on
                error = f"{type(exc).__name__}: {exc}"
                if restore:
                    self._not_restored.add(trial_id)  # even if noting why fails below
                    await self._db.store(
                        lambda db: restoring.mark_unrestorable(db, trial_id, error)
                    )
                else:
                    await self._record_error(trial_id, error, retry=False)
            else:
                if restore:
                    await self._store_restored(trial_id, output)
                else:
                    await self._db.store(lambda db: queue.mark_done(db, output, self._data_dir))
        finally:
            self._running.discard(trial_id)
            self.wake()
        if not restore:
            self._on_finished(session_id)

    async def _store_restored(self, trial_id: int, output: TrialOutput) -> None:
        """Store a restore's files, or note why not; a restore whose outcome cannot be
        stored at all is not tried again in this process (no endless re-simulation)."""
        try:
            if not await self._db.store(
                lambda db: restoring.mark_restored(db, output, self._data_dir)
            ):
                log.warning("trial %d: its re-simulation did not reproduce it", trial_id)
        except Exception:
            self._not_restored.add(trial_id)
            log.exception("trial %d: its restored files could not be stored", trial_id)

    async def _record_error(self, trial_id: int, error: str, *, retry: bool) -> None:
        state = await self._db.store(
            lambda db: queue.mark_error(
                db, trial_id, error, retry=retry, max_attempts=self._max_attempts
            )
        )
        log.warning("trial %d: %s (now %s)", trial_id, error, state)
