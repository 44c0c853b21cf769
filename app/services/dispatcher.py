"""Which trials go to the trial pool, and what becomes of them: queued trials first, else
a done trial's files to restore; the ids running or not to be restored again; their
results stored (done, requeued, failed, restored) under this process's leases
(app.services.leases), which a task of its own renews while they run; the files the
workers send back written to the server's storage (app.services.trial_files)."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

from sqlalchemy.orm import Session

from app.services import leases, queue, restoring, trial_files
from app.services.db_work import RETRY_DELAY_S, DbWork
from app.services.loop_tasks import LoopTasks
from app.services.process_pools import WorkerPool
from app.services.simulation import InfrastructureError, SimulationJob, TrialOutput, run_job
from app.services.storage import Storage

log = logging.getLogger("handover.orchestrator")
STOP_TIMEOUT_S = 5.0
MAX_PAUSE_S = 30.0
# a new trial's outcome stored, with its seconds in the worker and from submit to result
# (which includes any wait behind a pair replay's build in the same pool); `handover bench
# scale` reads them back from the server's log (bench.scale.STORED_PATTERN, tested against
# this format in tests/bench/test_scale.py)
STORED_LOG = "trial %d stored (attempt %d): %.4f s in its worker, %.4f s from submit to result"


@dataclass(frozen=True)
class Claimed:
    """A trial to run: its job, its session, the key folder its files go to, and its claim
    (`leases.Claim`), or None for a restore (a done trial's files made again, which takes
    no lease) rather than a new trial."""

    trial_id: int
    session_id: int
    job: SimulationJob
    folder: str
    claim: leases.Claim | None

    @property
    def restore(self) -> bool:
        return self.claim is None


class TrialDispatcher:
    """The dispatch task of one server process; `on_finished(session_id)` is called after
    each new trial (not a restore) ends. Its trials run under `owner`'s leases of
    `lease_s` seconds."""

    def __init__(
        self,
        db: DbWork,
        pool: WorkerPool,
        loop_tasks: LoopTasks,
        *,
        store: Storage,
        max_attempts: int,
        on_finished: Callable[[int], None],
        lease_s: float = leases.DEFAULT_LEASE_S,
    ) -> None:
        self.owner = leases.owner_id()
        self.lease_s = lease_s
        self._db = db
        self._pool = pool
        self._loop_tasks = loop_tasks
        self._store = store
        self._max_attempts = max_attempts
        self._on_finished = on_finished
        self._wake = asyncio.Event()
        self._running: set[int] = set()
        self._leased: set[int] = set()  # the running new trials, whose leases are renewed
        self._not_restored: set[int] = set()  # their restore met a pool or disk error
        self._tasks: list[asyncio.Task[None]] = []
        self._stopping = False
        # after infrastructure errors in a row (a lost cluster), claims wait: a trial's
        # attempts are not all used up in a second
        self._infrastructure_errors = 0
        self._paused_until = 0.0

    def start(self) -> None:
        self._tasks = [
            asyncio.create_task(self._dispatch_forever()),
            asyncio.create_task(self._keep_leases_forever()),
        ]

    async def stop(self) -> None:
        """Stop claiming and renewing (`release_leases` then queues the trials still
        running again, once nothing can store them any more)."""
        self._stopping = True
        for task in self._tasks:
            task.cancel()
        if self._tasks:
            done, _ = await asyncio.wait(set(self._tasks), timeout=STOP_TIMEOUT_S)
            if len(done) < len(self._tasks):
                log.warning("the trial dispatcher did not stop within %.0f s", STOP_TIMEOUT_S)

    async def release_leases(self) -> None:
        """Queue this process's running trials again, so the next start runs them at once
        (after `stop`, and after the runs are cancelled and the pool stopped)."""
        try:
            released = await asyncio.to_thread(
                self._db.with_writer, lambda db: leases.release(db, self.owner)
            )
        except Exception:  # the leases lapse by themselves
            log.exception("releasing the running trials' leases failed")
        else:
            if released:
                log.info("queued %d running trial(s) again for the next start", released)

    async def _keep_leases_forever(self) -> None:
        """Every lease_s / 3: renew this process's leases, and queue again the trials
        whose leases lapsed (a server that died), waking the dispatch if there were any."""
        while True:
            try:
                leased = frozenset(self._leased)  # read on the loop, where it changes
                requeued = await asyncio.to_thread(
                    self._db.with_writer, lambda db, leased=leased: self._keep_leases(db, leased)
                )
            except Exception:
                log.exception("renewing the trials' leases failed; retrying")
            else:
                if requeued:
                    log.warning(
                        "queued again %d trial(s) whose leases lapsed: %s",
                        len(requeued),
                        ", ".join(str(t) for t in requeued),
                    )
                    self.wake()
            await asyncio.sleep(self.lease_s / 3)

    def _keep_leases(self, db: Session, leased: frozenset[int]) -> list[int]:
        leases.renew(db, self.owner, self.lease_s, leased)
        return leases.requeue_expired(db)

    def wake(self) -> None:
        """Tell the dispatcher that trials may have been queued (from any thread)."""
        self._loop_tasks.call_soon(self._wake.set)

    async def _dispatch_forever(self) -> None:
        """Claim and start trials while the pool has room; never dies of one error."""
        while True:
            try:
                while (
                    len(self._running) < self._pool.workers
                    and time.monotonic() >= self._paused_until
                ):
                    # read on the loop, where the sets change: the claim runs in a thread
                    skip = frozenset(self._running | self._not_restored)
                    claimed = await asyncio.to_thread(
                        self._db.with_writer, lambda db, skip=skip: self._claim(db, skip)
                    )
                    if claimed is None:
                        break
                    self._running.add(claimed.trial_id)
                    if not claimed.restore:
                        self._leased.add(claimed.trial_id)
                    self._loop_tasks.spawn(self._run_trial(claimed))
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

    def _claim(self, db: Session, skip: frozenset[int]) -> Claimed | None:
        """A queued trial to run (claimed under this process's lease), else a done one
        whose files to restore (not in `skip`: running, or not to be restored again in this
        process), else None."""
        if self._stopping:  # a claim now would be left to lapse
            return None
        trial = queue.claim_next(db, self.owner, self.lease_s, skip)
        restore = trial is None
        if trial is None:
            trial = restoring.next_to_restore(db, skip)
            if trial is None:
                return None
        folder = trial_files.trial_dir(trial.session_id, trial.index_in_session)
        claim = None if restore else leases.Claim(self.owner, trial.attempts)
        try:
            return Claimed(trial.id, trial.session_id, queue.job_for(db, trial), folder, claim)
        except Exception as exc:  # the row cannot make a job (a bad policy row): fail it
            error = f"cannot build the job: {type(exc).__name__}: {exc}"
            if restore:
                restoring.mark_unrestorable(db, trial.id, error)
            else:
                assert claim is not None
                queue.mark_error(
                    db, trial.id, error, retry=False, max_attempts=self._max_attempts, claim=claim
                )
            log.exception("trial %d failed before it ran", trial.id)
            return None

    async def _run_trial(self, claimed: Claimed) -> None:
        trial_id, claim = claimed.trial_id, claimed.claim
        pool = self._pool.executor
        assert pool is not None
        loop = asyncio.get_running_loop()
        try:
            try:
                submitted = time.perf_counter()
                output: TrialOutput = await loop.run_in_executor(pool, run_job, claimed.job)
                round_trip_s = time.perf_counter() - submitted
                if claim is not None:
                    keys = await asyncio.to_thread(
                        trial_files.write_trial_files, self._store, claimed.folder, output.files
                    )
            except (InfrastructureError, BrokenProcessPool, OSError) as exc:
                if isinstance(exc, BrokenProcessPool):
                    self._pool.replace(pool)
                if claim is None:  # not again in this process; the next start tries it again
                    self._not_restored.add(trial_id)
                    log.warning("trial %d: its files were not restored: %s", trial_id, exc)
                else:
                    self._pause_after_infrastructure_error()
                    error = f"{type(exc).__name__}: {exc}"
                    await self._record_error(trial_id, claim, error, retry=True)
            except Exception as exc:  # the simulation raised: the trial fails, the session goes on
                error = f"{type(exc).__name__}: {exc}"
                if claim is None:
                    self._not_restored.add(trial_id)  # even if noting why fails below
                    await self._db.store(
                        lambda db: restoring.mark_unrestorable(db, trial_id, error)
                    )
                else:
                    await self._record_error(trial_id, claim, error, retry=False)
            else:
                self._infrastructure_errors = 0
                if claim is None:
                    await self._store_restored(claimed, output)
                else:
                    await self._store_done(output, claim, round_trip_s, *keys)
        finally:
            self._running.discard(trial_id)
            self._leased.discard(trial_id)  # a lease left on its row lapses
            self.wake()
        if claim is not None:
            self._on_finished(claimed.session_id)

    def _pause_after_infrastructure_error(self) -> None:
        """Claims wait RETRY_DELAY_S, doubling with each infrastructure error in a row, up
        to MAX_PAUSE_S: a lost cluster or disk does not use up the trials' attempts."""
        self._infrastructure_errors += 1
        pause = min(MAX_PAUSE_S, RETRY_DELAY_S * 2 ** (self._infrastructure_errors - 1))
        self._paused_until = max(self._paused_until, time.monotonic() + pause)

    async def _store_done(
        self,
        output: TrialOutput,
        claim: leases.Claim,
        round_trip_s: float,
        trajectory: str,
        replay: str,
    ) -> None:
        """Store a new trial's outcome under its claim; log it with its seconds in the
        worker and from submit to result (their difference is the pool's cost)."""
        stored = await self._db.store(
            lambda db: queue.mark_done(db, output, claim, trajectory, replay)
        )
        if stored:
            log.info(
                STORED_LOG,
                output.trial_id,
                claim.attempt,
                output.worker_s,
                round_trip_s,
            )
        else:  # its lease lapsed, or the server is stopping: the next claim stores it
            log.warning("trial %d: its lease was lost; its outcome is not stored", output.trial_id)

    async def _store_restored(self, claimed: Claimed, output: TrialOutput) -> None:
        """Store a restore's files if the re-simulation reproduces the trial (checked first,
        the files written outside the database's write gate), or note why not; a restore
        whose outcome cannot be stored at all is not tried again in this process (no
        endless re-simulation)."""
        trial_id = claimed.trial_id
        try:
            differ = await asyncio.to_thread(
                self._db.with_reader, lambda db: restoring.reproduces(db, output)
            )
            if differ:
                await self._db.store(lambda db: restoring.mark_unreproduced(db, trial_id, differ))
                log.warning("trial %d: its re-simulation did not reproduce it", trial_id)
                return
            keys = await asyncio.to_thread(
                trial_files.write_trial_files, self._store, claimed.folder, output.files
            )
            await self._db.store(lambda db: restoring.mark_restored(db, trial_id, *keys))
        except Exception:
            self._not_restored.add(trial_id)
            log.exception("trial %d: its restored files could not be stored", trial_id)

    async def _record_error(
        self, trial_id: int, claim: leases.Claim, error: str, *, retry: bool
    ) -> None:
        state = await self._db.store(
            lambda db: queue.mark_error(
                db, trial_id, error, retry=retry, max_attempts=self._max_attempts, claim=claim
            )
        )
        if state is None:
            log.warning("trial %d: %s (its lease was lost: not stored)", trial_id, error)
        else:
            log.warning("trial %d: %s (now %s)", trial_id, error, state)
