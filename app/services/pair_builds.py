"""A|B replays built in the trial pool, one build per output file: concurrent asks for the
same file share it."""

from __future__ import annotations

import asyncio

from app.services import replays
from app.services.process_pools import WorkerPool


class PairBuilds:
    def __init__(self, pool: WorkerPool) -> None:
        self._pool = pool
        self._pending: dict[str, asyncio.Future[str]] = {}

    async def build(self, trajectory_a: str, trajectory_b: str, out: str) -> str:
        """Build an A|B replay in the trial pool; concurrent asks for one file share a build."""
        pending = self._pending.get(out)
        if pending is None:
            executor = self._pool.executor
            assert executor is not None
            loop = asyncio.get_running_loop()
            pending = asyncio.ensure_future(
                loop.run_in_executor(executor, replays.build_pair, trajectory_a, trajectory_b, out)
            )
            self._pending[out] = pending
            pending.add_done_callback(lambda _: self._pending.pop(out, None))
        return await asyncio.shield(pending)
