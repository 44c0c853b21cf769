"""The orchestrator's process pools: spawned fresh, replaced once when broken, stopped
without waiting for the work they run.

The trial pool (simulations, pair replays) and the one-process refit pool are both a
`WorkerPool`; `app.services.orchestrator` starts and stops them. The trial pool's executor
is a local process pool, or Ray tasks when the server is given a Ray address
(`app.services.ray_pool.RayExecutor`, whose `max_workers` is the cluster's CPUs).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor

from app.learning.blas import single_threaded_blas


def spawn_pool(workers: int) -> ProcessPoolExecutor:
    """The default pool factory."""
    # spawn: a fresh interpreter per worker, nothing inherited from uvicorn's threads.
    return ProcessPoolExecutor(
        max_workers=workers,
        initializer=single_threaded_blas,
        mp_context=multiprocessing.get_context("spawn"),
    )


class WorkerPool:
    """One executor of `workers` processes, made by `factory` at `start()`; `executor` is
    None until then. An executor that says how many calls it runs at once (`max_workers`,
    a Ray cluster's CPUs) sets `workers` when it starts."""

    def __init__(self, factory: Callable[[int], Executor], workers: int) -> None:
        self._factory = factory
        self.workers = workers
        self.executor: Executor | None = None

    def start(self) -> None:
        self.executor = self._factory(self.workers)
        self.workers = int(getattr(self.executor, "max_workers", self.workers))

    def replace(self, broken: Executor) -> None:
        """A new pool for a broken one, once: later reports of the same break reuse it."""
        current = self.executor
        if current is not broken and current is not None:
            return
        shut_down(broken)
        self.executor = self._factory(self.workers)

    def stop(self) -> None:
        if self.executor is not None:
            shut_down(self.executor)


def shut_down(pool: Executor) -> None:
    """Stop a pool without waiting for the trial it runs: its row stays "running" until the
    dispatcher releases its lease (a clean stop) or the lease lapses (a crash), and it is
    requeued (app.services.leases). A process pool's workers are terminated (through the
    executor's private process table; Python 3.11 has no public call for it), so that
    stopping the server never waits for a simulation."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown clears it
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
