"""The loop's engine inside the server: trials in a process pool, refits off the event loop.

- Dispatch: a task on the event loop claims queued trials (one conditional UPDATE each, see
  `queue.claim_next`) while the pool has room, and runs `simulation.run_job` in a
  `ProcessPoolExecutor` (PyBullet holds the GIL; the web process never simulates). Database
  work runs in threads, each with its own SQLAlchemy session.
- Results: done → the row gets metrics and paths; `InfrastructureError` or a broken pool →
  requeued until `max_trial_attempts`; any other exception → failed with its text.
- Refit: after every answer and every finished trial the session's newest batch is checked
  (`batches.batch_progress`); once complete, one refit (reward model + C-REPS,
  `refits.compute_refit`) runs in a separate one-process pool, its results are stored
  (`refits.store_refit`) and the next batch is queued at once. One refit per session at a
  time; an admin may force one.
- Start-up: rows left "running" by a crash are requeued (`queue.requeue_running`), stored
  absolute paths become relative to the data root (`files.relativize_paths`), and any
  batch that completed while the server was down is refitted.
- Restores: when no trial is queued, a done trial without files (an imported one) is
  re-simulated from its seed by the same worker job (`restoring`), keeping its state.

One server process per database: the next-item lock and the refit guard are in-process.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
from collections.abc import Callable, Coroutine
from concurrent.futures import Executor, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any, TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import models
from app.learning.blas import single_threaded_blas
from app.services import files, queue, refits, replays, restoring
from app.services.batches import batch_progress, next_batch_exists
from app.services.simulation import InfrastructureError, TrialJob, TrialOutput, run_job
from app.services.writing import writing

log = logging.getLogger("handover.orchestrator")
RETRY_DELAY_S = 2.0
STORE_ATTEMPTS = 5
REFIT_RETRY_DELAY_S = 10.0
STOP_TIMEOUT_S = 5.0
# A batch check waits this long before it reads, so answers arriving meanwhile share it.
BATCH_CHECK_DELAY_S = 0.02
# A forced refit waits at most this long for a batch check in flight to end.
CHECK_WAIT_S = 2.0
T = TypeVar("T")


def _pool(workers: int) -> ProcessPoolExecutor:
    # spawn: a fresh interpreter per worker, nothing inherited from uvicorn's threads.
    return ProcessPoolExecutor(
        max_workers=workers,
        initializer=single_threaded_blas,
        mp_context=multiprocessing.get_context("spawn"),
    )


class Orchestrator:
    """Owns the trial pool, the refit pool and the dispatch task of one server process."""

    def __init__(
        self,
        make_db: sessionmaker[Session],
        *,
        data_dir: Path,
        workers: int,
        max_attempts: int,
        pool_factory: Callable[[int], Executor] = _pool,
        make_read_db: sessionmaker[Session] | None = None,
    ) -> None:
        self._make_db = make_db
        self._make_read_db = make_read_db or make_db
        self._data_dir = data_dir
        self._workers = workers
        self._max_attempts = max_attempts
        self._pool_factory = pool_factory
        self._trial_pool: Executor | None = None
        self._refit_pool: Executor | None = None
        self._wake = asyncio.Event()
        self._running: set[int] = set()
        self._refitting: set[int] = set()
        self._checks_pending: set[int] = set()
        self._busy: set[int] = set()  # a check or refit of the session is running
        self._recheck: set[int] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._dispatcher: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pair_builds: dict[str, asyncio.Future[str]] = {}
        self._not_restored: set[int] = set()  # their restore met a pool or disk error
        self.last_refit_error: dict[int, str] = {}

    # ------------------------------------------------------------------ life cycle

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._trial_pool = self._pool_factory(self._workers)
        self._refit_pool = self._pool_factory(1)
        requeued = await asyncio.to_thread(self._with_db, queue.requeue_running)
        if requeued:
            log.warning("requeued %d trial(s) left running by an earlier crash", requeued)
        moved, outside = await asyncio.to_thread(
            self._with_db, lambda db: files.relativize_paths(db, self._data_dir)
        )
        if moved:
            log.info("stored %d trial file path(s) relative to the data root", moved)
        if outside:
            log.warning(
                "%d trial file path(s) lie outside the data root %s and are not "
                "served (is HANDOVER_DATA_DIR the one they were written under?)",
                outside,
                self._data_dir,
            )
        self._dispatcher = asyncio.create_task(self._dispatch_forever())
        for session_id in await asyncio.to_thread(self._with_db, _active_session_ids):
            self.check_session(session_id)

    async def stop(self) -> None:
        if self._dispatcher is not None:
            self._dispatcher.cancel()
            done, _ = await asyncio.wait({self._dispatcher}, timeout=STOP_TIMEOUT_S)
            if not done:
                log.warning("the trial dispatcher did not stop within %.0f s", STOP_TIMEOUT_S)
        for task in list(self._tasks):
            task.cancel()
        for pool in (self._trial_pool, self._refit_pool):
            if pool is not None:
                _shut_down(pool)

    def wake(self) -> None:
        """Tell the dispatcher that trials may have been queued (from any thread)."""
        self._call_soon(self._wake.set)

    def _call_soon(self, fn: Callable[[], object]) -> None:
        """Run fn on the orchestrator's event loop, whichever thread asks."""
        if self._loop is None:
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._loop:
            fn()
        else:
            self._loop.call_soon_threadsafe(fn)

    def is_refitting(self, session_id: int) -> bool:
        return session_id in self._refitting

    def _with_db(self, fn: Callable[[Session], T]) -> T:
        """Run fn with a writer session under the process-wide write gate."""
        with writing(self._make_db) as db:
            return fn(db)

    def _reading(self, fn: Callable[[Session], T]) -> T:
        """Run fn with a read session (no gate: reads never wait for writers in WAL)."""
        with self._make_read_db() as db:
            return fn(db)

    def _spawn(self, coro: Coroutine[Any, Any, None]) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ------------------------------------------------------------------ trials

    async def _dispatch_forever(self) -> None:
        """Claim and start trials while the pool has room; never dies of one error."""
        while True:
            try:
                while len(self._running) < self._workers:
                    # read on the loop, where the sets change: the claim runs in a thread
                    skip = frozenset(self._running | self._not_restored)
                    claimed = await asyncio.to_thread(
                        self._with_db, lambda db, skip=skip: self._claim(db, skip)
                    )
                    if claimed is None:
                        break
                    trial_id, session_id, job, restore = claimed
                    self._running.add(trial_id)
                    self._spawn(self._run_trial(trial_id, session_id, job, restore=restore))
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

    def _claim(self, db: Session, skip: frozenset[int]) -> tuple[int, int, TrialJob, bool] | None:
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
        self, trial_id: int, session_id: int, job: TrialJob, *, restore: bool = False
    ) -> None:
        pool = self._trial_pool
        assert pool is not None
        loop = asyncio.get_running_loop()
        try:
            try:
                output: TrialOutput = await loop.run_in_executor(pool, run_job, job)
            except (InfrastructureError, BrokenProcessPool, OSError) as exc:
                if isinstance(exc, BrokenProcessPool):
                    self._trial_pool = self._replace_pool(pool, self._trial_pool, self._workers)
                if restore:  # not again in this process; the next start tries it again
                    self._not_restored.add(trial_id)
                    log.warning("trial %d: its files were not restored: %s", trial_id, exc)
                else:
                    await self._record_error(trial_id, f"{type(exc).__name__}: {exc}", retry=True)
            except Exception as exc:  # the simulation raised: the trial fails, the session goes on
                error = f"{type(exc).__name__}: {exc}"
                if restore:
                    self._not_restored.add(trial_id)  # even if noting why fails below
                    await self._store(lambda db: restoring.mark_unrestorable(db, trial_id, error))
                else:
                    await self._record_error(trial_id, error, retry=False)
            else:
                if restore:
                    await self._store_restored(trial_id, output)
                else:
                    await self._store(lambda db: queue.mark_done(db, output, self._data_dir))
        finally:
            self._running.discard(trial_id)
            self.wake()
        if not restore:
            self.check_session(session_id)

    async def _store(self, fn: Callable[[Session], T]) -> T:
        """Run a write in a thread, retrying a few times (the database may be locked by
        another process for a while); the last error propagates, and the row left running
        is requeued at the next start."""
        for attempt in range(STORE_ATTEMPTS):
            try:
                return await asyncio.to_thread(self._with_db, fn)
            except Exception:
                if attempt == STORE_ATTEMPTS - 1:
                    raise
                log.exception("storing failed (attempt %d); retrying", attempt + 1)
                await asyncio.sleep(RETRY_DELAY_S)
        raise AssertionError("unreachable")

    async def _store_restored(self, trial_id: int, output: TrialOutput) -> None:
        """Store a restore's files, or note why not; a restore whose outcome cannot be
        stored at all is not tried again in this process (no endless re-simulation)."""
        try:
            if not await self._store(
                lambda db: restoring.mark_restored(db, output, self._data_dir)
            ):
                log.warning("trial %d: its re-simulation did not reproduce it", trial_id)
        except Exception:
            self._not_restored.add(trial_id)
            log.exception("trial %d: its restored files could not be stored", trial_id)

    def _replace_pool(self, broken: Executor, current: Executor | None, workers: int) -> Executor:
        """A new pool for a broken one, once: later reports of the same break reuse it."""
        if current is not broken and current is not None:
            return current
        _shut_down(broken)
        return self._pool_factory(workers)

    async def _record_error(self, trial_id: int, error: str, *, retry: bool) -> None:
        state = await self._store(
            lambda db: queue.mark_error(
                db, trial_id, error, retry=retry, max_attempts=self._max_attempts
            )
        )
        log.warning("trial %d: %s (now %s)", trial_id, error, state)

    # ------------------------------------------------------------------ replays

    async def build_pair(self, trajectory_a: str, trajectory_b: str, out: str) -> str:
        """Build an A|B replay in the trial pool; concurrent asks for one file share a build."""
        pending = self._pair_builds.get(out)
        if pending is None:
            assert self._trial_pool is not None
            loop = asyncio.get_running_loop()
            pending = asyncio.ensure_future(
                loop.run_in_executor(
                    self._trial_pool, replays.build_pair, trajectory_a, trajectory_b, out
                )
            )
            self._pair_builds[out] = pending
            pending.add_done_callback(lambda _: self._pair_builds.pop(out, None))
        return await asyncio.shield(pending)

    # ------------------------------------------------------------------ refits

    def check_session(self, session_id: int) -> None:
        """Refit the session if its newest batch is complete.

        Callable from any thread (the sync routes run in a thread pool). Checks are
        coalesced: answers arriving while a check is queued (it waits
        `BATCH_CHECK_DELAY_S` before reading) share it, and a check asked for while another
        one runs is run again after it, so no completing answer is missed.
        """

        def check() -> None:
            if session_id in self._busy:
                self._recheck.add(session_id)
            elif session_id not in self._checks_pending:
                self._checks_pending.add(session_id)
                self._spawn(self._maybe_refit(session_id))

        self._call_soon(check)

    async def force_refit(self, session_id: int) -> tuple[bool, str]:
        """Admin: refit now on the feedback there is. Returns (started, why not).

        A batch check in flight (milliseconds: every answer asks for one) is waited for,
        at most `CHECK_WAIT_S`; a running refit is not."""
        waited_s = 0.0
        while (
            session_id in self._busy
            and session_id not in self._refitting
            and waited_s < CHECK_WAIT_S
        ):
            await asyncio.sleep(0.01)
            waited_s += 0.01
        if session_id in self._busy:
            return False, "a refit or batch check of this session is running; try again"
        self._busy.add(session_id)
        try:
            inputs = await asyncio.to_thread(
                self._reading, lambda db: self._refit_inputs(db, session_id, True)
            )
        except Exception as exc:
            self._busy.discard(session_id)
            return False, f"could not read the session: {exc}"
        if inputs is None:
            self._busy.discard(session_id)
            return False, "nothing to refit: the session is not active or has no feedback yet"
        self._spawn(self._refit(session_id, inputs))
        return True, "refit started"

    async def _maybe_refit(self, session_id: int) -> None:
        """The batch check: refit when the newest batch is complete. It starts
        `BATCH_CHECK_DELAY_S` after the first answer that asked for it, so that the answers
        of that moment share one check (under load, one check per delay, not per answer)."""
        await asyncio.sleep(BATCH_CHECK_DELAY_S)
        self._checks_pending.discard(session_id)
        if session_id in self._busy:
            self._recheck.add(session_id)
            return
        self._busy.add(session_id)
        try:
            inputs = await asyncio.to_thread(
                self._reading, lambda db: self._refit_inputs(db, session_id, False)
            )
        except Exception:
            log.exception("batch check of session %d failed; retrying", session_id)
            self._busy.discard(session_id)
            self._retry_later(session_id)
            return
        if inputs is None:
            self._release(session_id, queued=False)
            return
        await self._refit(session_id, inputs)

    async def _refit(self, session_id: int, inputs: refits.RefitInputs) -> None:
        """Compute in the refit process, store, queue the next batch; `_busy` is held."""
        self._refitting.add(session_id)
        pool = self._refit_pool
        assert pool is not None
        try:
            loop = asyncio.get_running_loop()
            result = await loop.run_in_executor(pool, refits.compute_refit, inputs)
            await self._store(
                lambda db: refits.store_refit(db, inputs, result, queue_next=inputs.batch_complete)
            )
            self.last_refit_error.pop(session_id, None)
        except Exception as exc:
            if isinstance(exc, BrokenProcessPool):
                self._refit_pool = self._replace_pool(pool, self._refit_pool, 1)
            self.last_refit_error[session_id] = f"{type(exc).__name__}: {exc}"
            log.exception(
                "refit of session %d failed; the session keeps its policy and "
                "the refit is tried again in %.0f s",
                session_id,
                REFIT_RETRY_DELAY_S,
            )
            self._retry_later(session_id)
        finally:
            self._refitting.discard(session_id)
            self._release(session_id, queued=True)

    def _release(self, session_id: int, *, queued: bool) -> None:
        """The session's check or refit ended; `queued`: trials may have been queued (the
        dispatcher is woken only then: a check that found nothing to do queued nothing)."""
        self._busy.discard(session_id)
        if queued:
            self.wake()
        if session_id in self._recheck:
            self._recheck.discard(session_id)
            self.check_session(session_id)

    def _retry_later(self, session_id: int) -> None:
        if self._loop is not None:
            self._loop.call_later(REFIT_RETRY_DELAY_S, self.check_session, session_id)

    def _refit_inputs(
        self, db: Session, session_id: int, forced: bool
    ) -> refits.RefitInputs | None:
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


def _shut_down(pool: Executor) -> None:
    """Stop a pool without waiting for the trial it runs: its row stays "running" and is
    requeued at the next start. A process pool's workers are terminated (through the
    executor's private process table; Python 3.11 has no public call for it), so that
    stopping the server never waits for a simulation."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown clears it
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()


def _active_session_ids(db: Session) -> list[int]:
    return list(
        db.scalars(
            select(models.LearningSession.id).where(models.LearningSession.state == "active")
        )
    )
