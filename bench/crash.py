"""`handover bench crash`: SIGKILL a real `handover serve` again and again, then count.

One SQLite database and data folder (a temporary directory) are kept across every restart.
`raters` raters answer whatever `/next` offers them (scores and preferences) as fast as the
server lets them, from one asyncio load generator (aiohttp) that runs through the whole
test, server up or down. Each answer carries a client-made `client_id`, the API's
idempotency key (unique per rater: a retry with the same id stores nothing new); an answer
whose request got no response (the server died under it) is sent again with the same id
once a server answers again, as the rating station does. Every 2xx is recorded with the ids
the server returned.

The server is killed `kills` times with SIGKILL to its process group (the uvicorn process
this module started, its trial and refit processes), the moments taken in turn:

- load: 1-4 s (drawn from `seed`) after the server's first acknowledged answer, at a
  moment with an answer in flight;
- startup: while the server starts, never having served: alternately 0.3-2.5 s after the
  spawn (the lock is held, the app is being imported) and right after uvicorn's "Waiting
  for application startup." (its lifespan: migrations, then the recovery of trials left
  running); the server log tells which phase the kill met;
- refit: 0-1.5 s (drawn) into a refit, as the session's status shows it (the batch's last
  answer starts one; a restarted server finds its batch complete and starts one): its
  process starting, the fit, or its storing. A refit over before the drawn moment is let
  be and the next one killed as soon as it is seen.

Then one more clean start, which must recover (the retried answers stored, the loop's next
refit done), a clean stop, and the database file is read directly (sqlite3, plain SQL):
every acknowledged answer must be there once under its key with the id and values it was
acknowledged with (lost: missing or different; duplicates: a key, a submission's answer
row or a rater's answer to one item stored twice). Answers stored that were never
acknowledged are allowed (a kill between the commit and the response) and counted.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

from bench.live_server import ADMIN, ADMIN_TOKEN, LiveServer

MOMENTS = ("load", "startup", "refit")
CHOICES = ("a", "b", "equal")
UP_TIMEOUT_S = 60.0
SERVED_TIMEOUT_S = 60.0
REFIT_TIMEOUT_S = 120.0
RECOVER_TIMEOUT_S = 120.0
# uvicorn's lines at the start of its lifespan and once it is over
LIFESPAN_STARTS = "Waiting for application startup."
LIFESPAN_DONE = "Application startup complete."
# no (whole) response: the server died under the request, or is not listening
NETWORK_ERRORS = (aiohttp.ClientError, asyncio.TimeoutError, ValueError)


@dataclass
class Answer:
    """One answer a rater sends (and sends again with the same client_id until answered)."""

    rater: int
    client_id: str
    kind: str  # "score" or "preference"
    path: str
    body: dict[str, Any]
    sends: int = 0


@dataclass
class Ack:
    """An answer the server acknowledged (2xx): its key, what it returned, which server."""

    rater_id: int
    client_id: str
    kind: str
    id: int
    status: int
    trial_id: int
    other_trial_id: int | None
    score: int | None
    choice: str | None
    epoch: int
    sends: int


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


class CrashServer(LiveServer):
    """LiveServer that can be spawned without waiting for it and killed at any moment."""

    def __init__(self, root: Path, workers: int) -> None:
        super().__init__(root, workers=workers)
        self.log_path = root / "server.log"
        self.log_offset = 0
        self.spawned_at = 0.0

    def spawn(self) -> None:
        env = {
            **os.environ,
            "HANDOVER_DATABASE_URL": f"sqlite:///{self.root / 'h.db'}",
            "HANDOVER_DATA_DIR": str(self.root / "data"),
            "HANDOVER_ADMIN_TOKEN": ADMIN_TOKEN,
            "HANDOVER_WORKER_PROCESSES": str(self.workers),
            "HANDOVER_HOST": "127.0.0.1",
        }
        self.log_offset = self.log_path.stat().st_size if self.log_path.exists() else 0
        with self.log_path.open("ab") as log:
            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "app.cli",
                    "serve",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                    "--no-demo",
                ],
                cwd=self.root,
                env=env,
                stdout=log,
                stderr=log,
                start_new_session=True,  # its own process group: the group is what is killed
            )
        self.spawned_at = time.monotonic()

    def log_since_spawn(self) -> str:
        with self.log_path.open("rb") as log:
            log.seek(self.log_offset)
            return log.read().decode(errors="replace")

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill_group(self) -> tuple[int, bool, bool, int]:
        """SIGKILL the process group of the process this object started; (pid, alive
        before, died of SIGKILL, processes of the group still there after 5 s)."""
        assert self.process is not None
        pid = self.process.pid
        alive = self.process.poll() is None and _pid_alive(pid)
        with contextlib.suppress(ProcessLookupError):  # the group is gone already
            os.killpg(pid, signal.SIGKILL)
        code = self.process.wait(timeout=10)
        deadline = time.monotonic() + 5
        leftover = _group_members(pid)
        while leftover and time.monotonic() < deadline:
            time.sleep(0.05)
            leftover = _group_members(pid)
        return pid, alive, code == -signal.SIGKILL, len(leftover)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _group_members(pgid: int) -> list[int]:
    """Processes of process group `pgid` that are not zombies (from /proc)."""
    members = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            members.append(int(entry.name))
    return members


def _phase(log: str) -> str:
    """How far a server got, from what it printed since its spawn."""
    if LIFESPAN_DONE in log:
        return "serving"
    if LIFESPAN_STARTS in log:
        return "migrations/recovery"
    return "imports"


class Run:
    """The load generator, the kills and the book of what was acknowledged."""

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
        self.url = self.server.url
        self.n_kills = kills
        self.n_raters = raters
        self.batch_size = batch_size
        self.rng = random.Random(seed)
        self.seed = seed
        self.retry = retry
        self.epoch = 0  # which server instance (spawn) is the current one
        self.stop = asyncio.Event()
        self.acks: list[Ack] = []
        self.rejected: list[dict[str, Any]] = []
        self.pending: dict[int, Answer] = {}  # rater -> its answer still without a response
        self.dropped: list[Answer] = []  # answers without a response, not sent again
        self.in_flight = 0
        self.unanswered_sends = 0  # answer requests that got no response
        self.served: Counter[int] = Counter()  # epoch -> 2xx responses of that server
        self.kills: list[Kill] = []
        self.restarts: list[dict[str, Any]] = []
        self.sid = 0
        self.rater_ids: list[int] = []
        self.tokens: list[dict[str, str]] = []
        self.http: aiohttp.ClientSession | None = None
        self.rater_errors: list[str] = []

    # ------------------------------------------------------------------ HTTP

    async def _get(self, path: str, headers: dict[str, str]) -> tuple[int, Any]:
        assert self.http is not None
        async with self.http.get(self.url + path, headers=headers) as response:
            return response.status, await response.json(content_type=None)

    async def _post(
        self, path: str, headers: dict[str, str], body: dict[str, Any]
    ) -> tuple[int, Any]:
        assert self.http is not None
        async with self.http.post(self.url + path, headers=headers, json=body) as response:
            return response.status, await response.json(content_type=None)

    async def _status(self) -> dict[str, Any] | None:
        try:
            code, data = await self._get(f"/api/sessions/{self.sid}", ADMIN)
        except NETWORK_ERRORS:
            return None
        return data if code == 200 else None

    # ------------------------------------------------------------------ raters

    def _answer_for(self, k: int, n: int, task: dict[str, Any], rng: random.Random) -> Answer:
        client_id = f"r{k}-{n}"
        if task["kind"] == "rate":
            trial = int(task["trial"]["id"])
            return Answer(
                k,
                client_id,
                "score",
                f"/api/trials/{trial}/scores",
                {"score": rng.randint(1, 10), "client_id": client_id},
            )
        return Answer(
            k,
            client_id,
            "preference",
            f"/api/sessions/{self.sid}/preferences",
            {
                "trial_a": int(task["trial_a"]["id"]),
                "trial_b": int(task["trial_b"]["id"]),
                "choice": rng.choice(CHOICES),
                "client_id": client_id,
            },
        )

    async def _rater(self, k: int) -> None:
        rng = random.Random(self.seed * 1000 + k)
        headers = self.tokens[k]
        n = 0
        while not self.stop.is_set():
            answer = self.pending.get(k)
            if answer is None:
                try:
                    code, task = await self._get(f"/api/sessions/{self.sid}/next", headers)
                except NETWORK_ERRORS:
                    await asyncio.sleep(0.1)
                    continue
                if code != 200:
                    await asyncio.sleep(0.1)
                    continue
                self.served[self.epoch] += 1
                if task["kind"] == "wait":
                    await asyncio.sleep(0.2)
                    continue
                answer = self._answer_for(k, n, task, rng)
                n += 1
                self.pending[k] = answer
            answer.sends += 1
            self.in_flight += 1
            try:
                code, out = await self._post(answer.path, headers, answer.body)
            except NETWORK_ERRORS:
                self.unanswered_sends += 1
                if not self.retry:
                    self.dropped.append(self.pending.pop(k))
                await asyncio.sleep(0.1)
                continue
            finally:
                self.in_flight -= 1
            if code in (200, 201):
                self.served[self.epoch] += 1
                del self.pending[k]
                self._acknowledged(answer, code, out)
            elif code >= 500:
                await asyncio.sleep(0.1)  # not stored, or rolled back: the same id again
            else:
                del self.pending[k]
                self.rejected.append({"client_id": answer.client_id, "status": code, "body": out})

    def _acknowledged(self, answer: Answer, code: int, out: dict[str, Any]) -> None:
        self.acks.append(
            Ack(
                rater_id=self.rater_ids[answer.rater],
                client_id=answer.client_id,
                kind=str(out["kind"]),
                id=int(out["id"]),
                status=code,
                trial_id=int(out["trial_id"]),
                other_trial_id=out.get("other_trial_id"),
                score=out.get("score"),
                choice=out.get("choice"),
                epoch=self.epoch,
                sends=answer.sends,
            )
        )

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

    async def _seed(self) -> None:
        code, session = await self._post(
            "/api/sessions",
            ADMIN,
            {
                "name": "crash",
                "config": {
                    "n_initial_trials": self.batch_size,
                    "batch_size": self.batch_size,
                    "max_trials": 5000,
                    "overlap": True,
                    "raters_per_trial": self.n_raters,
                    "watch_gate": False,
                    "seed": self.seed,
                },
            },
        )
        if code != 201:
            raise RuntimeError(f"creating the session: {code} {session}")
        self.sid = int(session["id"])
        for k in range(self.n_raters):
            code, rater = await self._post(
                f"/api/sessions/{self.sid}/raters",
                {},
                {"name": f"r{k}", "join_code": session["join_code"]},
            )
            if code != 201:
                raise RuntimeError(f"joining rater {k}: {code} {rater}")
            self.rater_ids.append(int(rater["id"]))
            self.tokens.append({"Authorization": f"Bearer {rater['token']}"})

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


def _stored(db_path: Path, session_id: int, rater_ids: list[int]) -> dict[str, Any]:
    """Every answer of the raters in the database (submissions and their answer rows),
    the session's policy versions and trials, SQLite's integrity check.

    Read with the standard library's sqlite3 and plain SQL on the tables the migrations
    make, as an outside auditor of the database file would: a benchmark drives the server
    from outside and does not import its internals (tests/architecture/test_layers.py)."""
    raters = ",".join("?" * len(rater_ids))
    with contextlib.closing(sqlite3.connect(db_path)) as raw:

        def rows(sql: str, *params: Any) -> list[tuple[Any, ...]]:
            return raw.execute(sql, params).fetchall()

        submissions = rows(
            f"SELECT id, rater_id, client_id, kind FROM submissions WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        scores = rows(
            "SELECT id, submission_id, rater_id, trial_id, score FROM scores "
            f"WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        preferences = rows(
            "SELECT id, submission_id, rater_id, trial_a_id, trial_b_id, choice "
            f"FROM preferences WHERE rater_id IN ({raters})",
            *rater_ids,
        )
        versions = [
            v
            for (v,) in rows("SELECT version FROM policy_versions WHERE session_id = ?", session_id)
        ]
        trials = rows("SELECT index_in_session, state FROM trials WHERE session_id = ?", session_id)
        integrity = raw.execute("PRAGMA integrity_check").fetchone()[0]
    return {
        "submissions": submissions,
        "scores": scores,
        "preferences": preferences,
        "integrity": integrity,
        "versions": sorted(versions),
        "trials": trials,
    }


def compare(acks: list[Ack], stored: dict[str, Any]) -> dict[str, Any]:
    """Acknowledged answers against the database: lost, duplicates, never acknowledged."""
    by_key: dict[tuple[int, str], list[int]] = {}
    kind_of: dict[int, str] = {}
    for sub_id, rater_id, client_id, kind in stored["submissions"]:
        by_key.setdefault((rater_id, client_id), []).append(sub_id)
        kind_of[sub_id] = kind
    rows: dict[int, list[tuple[str, int, int, int | None, int | None, str | None]]] = {}
    items: Counter[tuple[int, str, int, int | None]] = Counter()
    for row_id, sub_id, rater_id, trial_id, score in stored["scores"]:
        rows.setdefault(sub_id, []).append(("score", row_id, trial_id, None, score, None))
        items[(rater_id, "score", trial_id, None)] += 1
    for row_id, sub_id, rater_id, trial_a, trial_b, choice in stored["preferences"]:
        rows.setdefault(sub_id, []).append(("preference", row_id, trial_a, trial_b, None, choice))
        items[(rater_id, "preference", trial_a, trial_b)] += 1
    answered = {key for key, subs in by_key.items() if any(s in rows for s in subs)}
    acked: dict[tuple[int, str], Ack] = {}
    twice_acked = 0
    for ack in acks:
        key = (ack.rater_id, ack.client_id)
        twice_acked += key in acked
        acked[key] = ack
    lost: list[dict[str, Any]] = []
    for key, ack in acked.items():
        subs = by_key.get(key, [])
        found = [r for s in subs for r in rows.get(s, [])]
        expected = (ack.kind, ack.id, ack.trial_id, ack.other_trial_id, ack.score, ack.choice)
        if expected not in found:
            lost.append({**asdict(ack), "stored_as": [list(r) for r in found]})
    duplicate_keys = sum(len(subs) - 1 for subs in by_key.values() if len(subs) > 1)
    duplicate_rows = sum(len(r) - 1 for r in rows.values() if len(r) > 1)
    duplicate_items = sum(n - 1 for n in items.values() if n > 1)
    answerless = [s for subs in by_key.values() for s in subs if s not in rows]
    return {
        "acknowledged": len(acked),
        "acknowledged_twice": twice_acked,
        "stored": len(answered),
        "stored_scores": len(stored["scores"]),
        "stored_preferences": len(stored["preferences"]),
        "lost": len(lost),
        "lost_answers": lost[:50],
        "duplicates": duplicate_keys + duplicate_rows + duplicate_items,
        "duplicate_keys": duplicate_keys,
        "duplicate_rows": duplicate_rows,
        "duplicate_items": duplicate_items,
        "stored_unacknowledged": len(answered - set(acked)),
        "submissions_without_answer_row": len(answerless),
        "integrity_check": stored["integrity"],
        **_session_check(stored),
    }


def _session_check(stored: dict[str, Any]) -> dict[str, Any]:
    """The session's policy versions 0..k and trial indices 0..n-1, each once (a refit or
    a batch made twice, or skipped, by a restart would break it)."""
    versions: list[int] = stored["versions"]
    indices = sorted(index for index, _ in stored["trials"])
    return {
        "policy_versions": len(versions),
        "policy_versions_in_order": versions == list(range(len(versions))),
        "trials": len(indices),
        "trials_in_order": indices == list(range(len(indices))),
        "trial_states": dict(Counter(state for _, state in stored["trials"])),
    }


def run_crash(
    kills: int = 6,
    raters: int = 32,
    workers: int = 2,
    batch_size: int = 4,
    seed: int = 0,
    retry: bool = True,
    verbose: bool = True,
) -> dict[str, Any]:
    """Kill a real server `kills` times (the moments in turn), restart it once more, and
    compare what it acknowledged with what its database holds (module docstring)."""
    if kills < 1 or raters < 1 or raters > 50:
        raise ValueError("kills must be at least 1 and raters 1 to 50")
    start, load_before = time.monotonic(), os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="handover-crash-") as tmp:
        root = Path(tmp)
        run = Run(
            root,
            kills=kills,
            raters=raters,
            workers=workers,
            batch_size=batch_size,
            seed=seed,
            retry=retry,
            verbose=verbose,
        )
        try:
            recovery = asyncio.run(run.run())
        finally:
            run.server.stop()
        result = compare(run.acks, _stored(root / "h.db", run.sid, run.rater_ids))
    acks = run.acks
    return {
        "kills": kills,
        "raters": raters,
        "workers": workers,
        "batch_size": batch_size,
        "seed": seed,
        "retry": retry,
        "wall_s": time.monotonic() - start,
        "load_average_1min": [load_before, os.getloadavg()[0]],
        "kill_log": [asdict(k) for k in run.kills],
        "kills_by_moment": dict(Counter(k.moment for k in run.kills)),
        "startup_phases": dict(Counter(k.phase for k in run.kills if k.moment == "startup")),
        "kills_of_live_servers": sum(k.alive_before and k.killed_by_signal for k in run.kills),
        "leftover_processes": sum(k.leftover_processes for k in run.kills),
        "restarts": run.restarts,
        "restarts_failed": sum(not r["served"] for r in run.restarts),
        "recovery": recovery,
        "acknowledged_scores": sum(a.kind == "score" for a in acks),
        "acknowledged_preferences": sum(a.kind == "preference" for a in acks),
        "acknowledged_on_a_resend": sum(a.sends > 1 for a in acks),
        "resent_already_stored": sum(a.sends > 1 and a.status == 200 for a in acks),
        "resent_stored_then": sum(a.sends > 1 and a.status == 201 for a in acks),
        "unanswered_sends": run.unanswered_sends,
        "dropped_unanswered": len(run.dropped),
        "rejected": len(run.rejected),
        "rejected_answers": run.rejected[:20],
        "rater_errors": run.rater_errors,
        **result,
    }


def failed(figures: dict[str, Any]) -> bool:
    """Whether the run found a loss, a duplicate, a failed restart or a kill of no server."""
    return bool(
        figures["lost"]
        or figures["duplicates"]
        or figures["restarts_failed"]
        or figures["rater_errors"]
        or figures["kills_of_live_servers"] != figures["kills"]
        or figures["integrity_check"] != "ok"
        or not figures["policy_versions_in_order"]
        or not figures["trials_in_order"]
    )


def _yes(flag: bool) -> str:
    return "yes" if flag else "NO"


def format_table(figures: dict[str, Any]) -> str:
    by_moment = figures["kills_by_moment"]
    phases = ", ".join(f"{phase} {n}" for phase, n in sorted(figures["startup_phases"].items()))
    refits = sum(
        1
        for k in figures["kill_log"]
        if k["moment"] == "refit" and k["detail"].startswith("refit of")
    )
    recovery = figures["recovery"]
    lines = [
        f"crash test: {figures['kills']} SIGKILLs of a real `handover serve` (SQLite, "
        f"{figures['workers']} trial processes, loopback), {figures['raters']} raters "
        "answering /next throughout, one database across the restarts",
        "kill  moment   when                                   server up  acked by it  in flight",
    ]
    for k in figures["kill_log"]:
        lines.append(
            f"{k['number']:>4}  {k['moment']:<7}  {k['detail'][:37]:<37}  "
            f"{k['seconds_since_spawn']:>7.1f} s  {k['answers_acked_by_this_server']:>11}"
            + (
                f"  {k['answers_in_flight']:>9}"
                if k["moment"] != "startup"
                else f"  {'-':>9}  ({k['phase']})"
            )
        )
    restarts = figures["restarts"]
    lines += [
        f"kills by moment           load {by_moment.get('load', 0)}, start-up "
        f"{by_moment.get('startup', 0)} ({phases or '-'}), refit {by_moment.get('refit', 0)} "
        f"({refits} during a refit)",
        f"killed a live server      {figures['kills_of_live_servers']} of {figures['kills']} "
        f"(alive before, died of SIGKILL; {figures['leftover_processes']} processes left over)",
        f"acknowledged answers      {figures['acknowledged']} (scores "
        f"{figures['acknowledged_scores']}, preferences {figures['acknowledged_preferences']})",
        f"stored answers            {figures['stored']}",
        f"lost                      {figures['lost']}",
        f"duplicates                {figures['duplicates']}",
        f"stored, never acknowledged {figures['stored_unacknowledged']}",
        (
            f"no response, sent again   {figures['acknowledged_on_a_resend']} answers, same "
            f"client_id, acknowledged: {figures['resent_already_stored']} had been stored "
            f"(200), {figures['resent_stored_then']} stored then (201)"
            if figures["retry"]
            else f"no response, dropped     {figures['dropped_unanswered']} answers "
            "(--no-retry: not sent again)"
        ),
        f"rejected (4xx)            {figures['rejected']}"
        + (f"; raters that failed: {figures['rater_errors']}" if figures["rater_errors"] else ""),
        f"restarts                  {len(restarts)}, failed {figures['restarts_failed']}; "
        f"up in {min((r['up_s'] for r in restarts), default=0):.1f}-"
        f"{max((r['up_s'] for r in restarts), default=0):.1f} s",
        "after the last restart    "
        + ("every answer resent and a refit done: " if figures["retry"] else "a refit done: ")
        + f"{_yes(recovery['recovered'])} (policy version {recovery['policy_version_at_start']} "
        f"-> {recovery['policy_version_at_end']}); trials {recovery['trial_counts']}",
        f"database                  integrity {figures['integrity_check']}; "
        f"policy versions 0-{figures['policy_versions'] - 1} each once: "
        f"{_yes(figures['policy_versions_in_order'])}; trials 0-{figures['trials'] - 1} each "
        f"once: {_yes(figures['trials_in_order'])}",
        f"wall time                 {figures['wall_s']:.0f} s (machine load average "
        f"{figures['load_average_1min'][0]:.1f} at the start, "
        f"{figures['load_average_1min'][1]:.1f} at the end, on {os.cpu_count()} cores)",
    ]
    for lost in figures["lost_answers"][:10]:
        lines.append(f"LOST {lost}")
    return "\n".join(lines)
