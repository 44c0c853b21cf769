"""The crash bench's kills (bench/crash.py): the moments a server is SIGKILLed at (under
load, in its start-up, in a refit: bench/crash.py's docstring), its restarts, and the last
start that must recover. :class:`Run` drives them under the raters' load
(bench/crash_load.py) on a server bench/crash_server.py spawns and kills, and logs every
kill as a :class:`Kill`.
"""

from __future__ import annotations

import asyncio
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

from bench.crash_load import NETWORK_ERRORS, Load
from bench.crash_server import LIFESPAN_STARTS, CrashServer, _phase

MOMENTS = ("load", "startup", "refit")
UP_TIMEOUT_S = 60.0
SERVED_TIMEOUT_S = 60.0
REFIT_TIMEOUT_S = 120.0
RECOVER_TIMEOUT_S = 120.0


@dataclass
class Kill:
    """One SIGKILL: the moment aimed at, what the server had done, whether it was alive."""

    number: int
    moment: str
    epoch: int
    pid: int
    alive_before: bool
    killed_by_signal: bool
    leftover_processes: int
    seconds_since_spawn: float
    phase: str  # imports, migrations/recovery, serving
    answers_acked_by_this_server: int
    answers_in_flight: int
    detail: str
    log_tail: list[str] = field(default_factory=list)


class Run(Load):
    """The kills and restarts of one server under the raters' load (Load), and the log of
    the kills."""

    def __init__(
        self,
        root: Path,
        *,
        kills: int,
        raters: int,
        workers: int,
        batch_size: int,
        seed: int,
        retry: bool,
        verbose: bool,
    ) -> None:
        self.verbose = verbose
        self.t0 = time.monotonic()
        self.server = CrashServer(root, workers)
        super().__init__(
            self.server.url, raters=raters, batch_size=batch_size, seed=seed, retry=retry
        )
        self.n_kills = kills
        self.rng = random.Random(seed)
        self.kills: list[Kill] = []
        self.restarts: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ the server

    def _spawn(self) -> None:
        self.epoch += 1
        self.server.spawn()

    async def _up(self) -> bool:
        """Wait for the spawned server's health check; False if it died or took too long."""
        deadline = time.monotonic() + UP_TIMEOUT_S
        while time.monotonic() < deadline:
            if not self.server.alive():
                return False
            try:
                code, _ = await self._get("/api/health", {})
                if code == 200:
                    return True
            except NETWORK_ERRORS:
                pass
            await asyncio.sleep(0.1)
        return False

    async def _restart(self) -> None:
        """Spawn a server that must come up and serve the raters (up to 3 tries)."""
        for _attempt in range(3):
            self._spawn()
            assert self.server.process is not None
            record: dict[str, Any] = {"epoch": self.epoch, "pid": self.server.process.pid}
            up = await self._up()
            record["up_s"] = time.monotonic() - self.server.spawned_at
            served = up and await self._served_now()
            record.update(up=up, served=served)
            self.restarts.append(record)
            self._say(
                f"restart {len(self.restarts)}: up {up} in {record['up_s']:.1f} s, served {served}"
            )
            if served:
                return
            record["log_tail"] = self.server.log_since_spawn().splitlines()[-30:]
            if self.server.alive():
                self.server.kill_group()
        raise RuntimeError(f"the server did not come up 3 times: {self.restarts[-1]}")

    async def _served_now(self) -> bool:
        """True once the current server answered a rater (a /next or an answer, 2xx)."""
        deadline = time.monotonic() + SERVED_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.served[self.epoch] > 0:
                return True
            await asyncio.sleep(0.05)
        return False

    async def _acked_now(self) -> None:
        """Wait until the current server acknowledged an answer (at most a minute)."""
        deadline = time.monotonic() + SERVED_TIMEOUT_S
        while time.monotonic() < deadline:
            if any(a.epoch == self.epoch for a in reversed(self.acks[-200:])):
                return
            await asyncio.sleep(0.05)

    def _say(self, text: str) -> None:
        if self.verbose:
            elapsed = time.monotonic() - self.t0
            print(f"[crash {elapsed:6.1f} s] {text}", file=sys.stderr, flush=True)

    def _kill(self, moment: str, detail: str) -> Kill:
        in_flight = self.in_flight
        acked = sum(1 for a in self.acks if a.epoch == self.epoch)
        since = time.monotonic() - self.server.spawned_at
        pid, alive, by_signal, leftover = self.server.kill_group()
        log = self.server.log_since_spawn()
        kill = Kill(
            number=len(self.kills) + 1,
            moment=moment,
            epoch=self.epoch,
            pid=pid,
            alive_before=alive,
            killed_by_signal=by_signal,
            leftover_processes=leftover,
            seconds_since_spawn=since,
            phase=_phase(log),
            answers_acked_by_this_server=acked,
            answers_in_flight=in_flight,
            detail=detail,
            log_tail=log.splitlines()[-8:],
        )
        self.kills.append(kill)
        self._say(
            f"kill {kill.number} ({moment}, {detail}): pid {pid} alive {alive}, "
            f"{acked} answers acknowledged by it, phase {kill.phase}"
        )
        return kill

    async def _kill_under_load(self) -> None:
        if not self.server.alive():
            await self._restart()
        await self._acked_now()
        wait_s = self.rng.uniform(1.0, 4.0)
        await asyncio.sleep(wait_s)
        # at a moment with answers in flight (between batches the raters wait for trials)
        deadline = time.monotonic() + REFIT_TIMEOUT_S
        while self.in_flight == 0 and time.monotonic() < deadline:
            await asyncio.sleep(0.001)
        self._kill("load", f"{wait_s:.1f} s into the load")

    async def _kill_in_startup(self, k: int) -> None:
        self._spawn()
        if k % 2 == 0:
            wait_s = self.rng.uniform(0.3, 2.5)
            await asyncio.sleep(wait_s)
            detail = f"{wait_s:.2f} s after the spawn"
        else:
            wait_s = self.rng.uniform(0.0, 0.015)  # the lifespan takes some 30-70 ms
            deadline = time.monotonic() + UP_TIMEOUT_S
            while LIFESPAN_STARTS not in self.server.log_since_spawn():
                if time.monotonic() > deadline or not self.server.alive():
                    break
                await asyncio.sleep(0.002)
            await asyncio.sleep(wait_s)
            detail = f"{1e3 * wait_s:.0f} ms after the lifespan began"
        self._kill("startup", detail)

    async def _kill_in_refit(self) -> None:
        if not self.server.alive():
            await self._restart()
        # Killed a drawn 0-1.5 s into the refit (its process starting, the fit, or storing
        # it), if the status still says it runs then; a refit over by then is let be, and
        # the next one is killed as soon as it is seen.
        delay_s = self.rng.uniform(0.0, 1.5)
        deadline = time.monotonic() + REFIT_TIMEOUT_S
        seen_at: float | None = None
        while time.monotonic() < deadline:
            status = await self._status()
            refitting = status is not None and status["progress"]["refitting"]
            now = time.monotonic()
            if refitting and seen_at is None:
                seen_at = now
            elif not refitting and seen_at is not None:
                seen_at, delay_s = None, 0.0  # it ended before the drawn moment
            if refitting and seen_at is not None and now - seen_at >= delay_s:
                assert status is not None
                version = status["progress"]["policy_version"]
                self._kill("refit", f"refit of v{version + 1}, {now - seen_at:.2f} s in")
                return
            await asyncio.sleep(0.02)
        self._kill("refit", f"no refit seen in {REFIT_TIMEOUT_S:.0f} s")

    async def _recover(self) -> dict[str, Any]:
        """The last start: it must come up, take the retried answers and turn the loop
        once more (a refit after the restart); then a clean stop."""
        await self._restart()
        first = await self._status()
        version = first["progress"]["policy_version"] if first else -1
        deadline = time.monotonic() + RECOVER_TIMEOUT_S
        status = first
        while time.monotonic() < deadline:
            status = await self._status()
            if (
                status is not None
                and not self.pending
                and status["progress"]["policy_version"] > version
            ):
                break
            await asyncio.sleep(0.2)
        self.stop.set()
        end = status["progress"]["policy_version"] if status else -1
        return {
            "recovered": not self.pending and end > version,
            "policy_version_at_start": version,
            "policy_version_at_end": status["progress"]["policy_version"] if status else None,
            "trial_counts": status["trial_counts"] if status else None,
            "pending_at_end": len(self.pending),
            "answers_acked_by_this_server": sum(1 for a in self.acks if a.epoch == self.epoch),
        }

    async def run(self) -> dict[str, Any]:
        connector = aiohttp.TCPConnector(limit=self.n_raters + 4)
        timeout = aiohttp.ClientTimeout(total=15)
        async with aiohttp.ClientSession(connector=connector, timeout=timeout) as self.http:
            self._spawn()
            if not await self._up():
                raise RuntimeError(self.server.log_since_spawn()[-3000:])
            await self._seed()
            raters = [asyncio.create_task(self._rater(k)) for k in range(self.n_raters)]
            try:
                startup_kills = 0
                for i in range(self.n_kills):
                    moment = MOMENTS[i % len(MOMENTS)]
                    if moment == "load":
                        await self._kill_under_load()
                    elif moment == "startup":
                        await self._kill_in_startup(startup_kills)
                        startup_kills += 1
                    else:
                        await self._kill_in_refit()
                recovery = await self._recover()
            finally:
                self.stop.set()
                ends = await asyncio.gather(*raters, return_exceptions=True)
                self.rater_errors = [repr(e) for e in ends if isinstance(e, BaseException)]
        self.server.stop()
        return recovery
