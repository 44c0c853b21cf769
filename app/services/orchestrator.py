"""The loop's engine inside the server: trials in a process pool, refits off the event loop.

- Dispatch: a task on the event loop claims queued trials (one conditional UPDATE each, see
  `queue.claim_next`, under this process's lease: `leases`) while the pool has room, and
  runs `simulation.run_job` in a `ProcessPoolExecutor`, or as Ray tasks with a Ray address
  (`ray_pool`); PyBullet holds the GIL, so the web process never simulates. Database work
  runs in threads, each with its own SQLAlchemy session.
- Results: done → the files the worker sent back are written to the server's storage
  (`trial_files`, `storage`) and the row gets metrics and their keys;
  `InfrastructureError` or a broken pool → requeued until `max_trial_attempts`; any other
  exception → failed with its text.
- Refit: after every answer and every finished trial the session's newest batch is checked
  (`batches.batch_progress`); once complete, one refit (reward model + C-REPS,
  `refits.compute_refit`) runs in a separate one-process pool, its results are stored
  (`refits.store_refit`) and the next batch is queued at once. One refit per session at a
  time; an admin may force one.
- Start-up: rows left "running" by a crash are requeued once their leases lapse
  (`leases.requeue_expired`, then again at every lease renewal), stored absolute paths
  become keys relative to a local storage root (`files.relativize_paths`), and any batch that
  completed while the server was down is refitted. A clean stop releases the leases of the
  trials still running, so the next start runs them at once.
- Restores: when no trial is queued, a done trial without files (an imported one) is
  re-simulated from its seed by the same worker job (`restoring`), keeping its state.

One server process per database: the next-item lock and the refit guard are in-process.

`Orchestrator` composes the parts: `process_pools` (the two pools), `dispatcher` (trials and
restores), `refit_scheduler` (checks and refits), `pair_builds` (A|B replays), `db_work`
(database sessions in threads) and `loop_tasks` (the event loop and background tasks).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from concurrent.futures import Executor

from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import models
from app.services import files, leases
from app.services.db_work import DbWork
from app.services.dispatcher import TrialDispatcher
from app.services.loop_tasks import LoopTasks
from app.services.pair_builds import PairBuilds
from app.services.process_pools import WorkerPool, spawn_pool
from app.services.refit_scheduler import BATCH_CHECK_DELAY_S, RefitScheduler
from app.services.storage import Storage

__all__ = ["BATCH_CHECK_DELAY_S", "CHECK_WAIT_S", "Orchestrator"]

log = logging.getLogger("handover.orchestrator")
# A forced refit waits at most this long for a batch check in flight to end (read at each
# call: tests patch it here).
CHECK_WAIT_S = 2.0


class Orchestrator:
    """Owns the trial pool, the refit pool and the dispatch task of one server process."""

    def __init__(
        self,
        make_db: sessionmaker[Session],
        *,
        store: Storage,
        workers: int,
        max_attempts: int,
        pool_factory: Callable[[int], Executor] = spawn_pool,
        trial_pool_factory: Callable[[int], Executor] | None = None,
        make_read_db: sessionmaker[Session] | None = None,
        lease_s: float = leases.DEFAULT_LEASE_S,
    ) -> None:
        """`pool_factory` makes the refit pool, and the trial pool unless
        `trial_pool_factory` is given (a Ray executor). `store` keeps the trials' files."""
        self._store = store
        self._db = DbWork(make_db, make_read_db or make_db)
        self._loop_tasks = LoopTasks()
        self._trial_pool = WorkerPool(trial_pool_factory or pool_factory, workers)
        self._refit_pool = WorkerPool(pool_factory, 1)
        self._dispatcher = TrialDispatcher(
            self._db,
            self._trial_pool,
            self._loop_tasks,
            store=store,
            max_attempts=max_attempts,
            on_finished=self.check_session,
            lease_s=lease_s,
        )
        self._refits = RefitScheduler(self._db, self._refit_pool, self._loop_tasks, wake=self.wake)
        self._pair_builds = PairBuilds(self._trial_pool, store)
        self.last_refit_error: dict[int, str] = self._refits.last_refit_error

    # ------------------------------------------------------------------ life cycle

    async def start(self) -> None:
        self._loop_tasks.loop = asyncio.get_running_loop()
        self._trial_pool.start()
        self._refit_pool.start()
        requeued = await asyncio.to_thread(self._db.with_writer, leases.requeue_expired)
        if requeued:
            log.warning("requeued %d trial(s) left running by an earlier crash", len(requeued))
        root = self._store.local_root
        if root is not None:
            moved, outside = await asyncio.to_thread(
                self._db.with_writer, lambda db: files.relativize_paths(db, root)
            )
            if moved:
                log.info("stored %d trial file path(s) relative to the storage root", moved)
            if outside:
                log.warning(
                    "%d trial file path(s) lie outside the storage root %s and are not "
                    "served (are HANDOVER_DATA_DIR and HANDOVER_STORAGE_URL the ones they "
                    "were written under?)",
                    outside,
                    root,
                )
        self._dispatcher.start()
        for session_id in await asyncio.to_thread(self._db.with_writer, _active_session_ids):
            self.check_session(session_id)

    async def stop(self) -> None:
        """Stop claiming, cancel the runs, stop the pools, then queue the trials that were
        running again (nothing can store them any more, so none is stored twice)."""
        await self._dispatcher.stop()
        self._loop_tasks.cancel_all()
        self._trial_pool.stop()
        self._refit_pool.stop()
        await self._dispatcher.release_leases()

    # ------------------------------------------------------------------ the public calls

    def wake(self) -> None:
        """Tell the dispatcher that trials may have been queued (from any thread)."""
        self._dispatcher.wake()

    def check_session(self, session_id: int) -> None:
        """Refit the session if its newest batch is complete (from any thread; coalesced,
        see `RefitScheduler.check_session`)."""
        self._refits.check_session(session_id)

    async def force_refit(self, session_id: int) -> tuple[bool, str]:
        """Admin: refit now on the feedback there is. Returns (started, why not).

        A batch check in flight is waited for, at most `CHECK_WAIT_S`; a running refit is
        not."""
        return await self._refits.force_refit(session_id, check_wait_s=CHECK_WAIT_S)

    def is_refitting(self, session_id: int) -> bool:
        return session_id in self._refits.refitting

    async def build_pair(self, trajectory_a: str, trajectory_b: str, out: str) -> str:
        """Build the A|B replay of two stored trajectories (keys) as the key `out` in the
        trial pool; concurrent asks for one key share a build."""
        return await self._pair_builds.build(trajectory_a, trajectory_b, out)


def _active_session_ids(db: Session) -> list[int]:
    return list(
        db.scalars(
            select(models.LearningSession.id).where(models.LearningSession.state == "active")
        )
    )
