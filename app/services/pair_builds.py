"""A|B replays built in the trial pool, one build per output file: concurrent asks for the
same file share it. The server reads the two trajectories from its storage, a worker (a
local process or a Ray task) turns their bytes into the replay's
(`simulation.pair_replay`), and the server stores the file (`app.services.storage`): no
worker needs the server's disk."""

from __future__ import annotations

import asyncio

from app.services import trial_files
from app.services.process_pools import WorkerPool
from app.services.simulation import pair_replay
from app.services.storage import Storage


class PairBuilds:
    def __init__(self, pool: WorkerPool, store: Storage) -> None:
        self._pool = pool
        self._store = store
        self._pending: dict[str, asyncio.Future[str]] = {}

    async def build(self, trajectory_a: str, trajectory_b: str, out: str) -> str:
        """Build the A|B replay of two stored trajectories (keys) as the key `out` in the
        trial pool, unless it is there; concurrent asks for one key share a build. OSError
        when a file cannot be read or written, InfrastructureError when the pool could not
        build it."""
        pending = self._pending.get(out)
        if pending is None:
            pending = asyncio.ensure_future(self._build(trajectory_a, trajectory_b, out))
            self._pending[out] = pending
            pending.add_done_callback(lambda _: self._pending.pop(out, None))
        return await asyncio.shield(pending)

    async def _build(self, trajectory_a: str, trajectory_b: str, out: str) -> str:
        store = self._store
        if await asyncio.to_thread(store.is_file, out):
            return out
        a, b = await asyncio.to_thread(
            lambda: (
                trial_files.read_trajectory(store, trajectory_a),
                trial_files.read_trajectory(store, trajectory_b),
            )
        )
        executor = self._pool.executor
        assert executor is not None
        data = await asyncio.get_running_loop().run_in_executor(executor, pair_replay, a, b)
        await asyncio.to_thread(store.write, out, data)
        return out
