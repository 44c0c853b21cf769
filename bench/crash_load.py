"""The crash bench's load (bench/crash.py) and its book of acknowledged answers.

The session and its raters are seeded over HTTP; then `raters` raters answer whatever
`/next` offers them (scores and preferences) from one asyncio load generator (aiohttp) that
runs through the whole test, server up or down. An answer whose request got no response is
sent again with the same `client_id` (unless `retry` is off); every 2xx is recorded as an
:class:`Ack` with the ids the server returned and the server instance (`epoch`) that
returned it. bench/crash_kills.py's :class:`Run` kills and restarts the server under it.
"""

from __future__ import annotations

import asyncio
import random
from collections import Counter
from dataclasses import dataclass
from typing import Any

import aiohttp

from bench.live_server import ADMIN

CHOICES = ("a", "b", "equal")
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


class Load:
    """The raters' load generator and the book of what the servers acknowledged."""

    def __init__(self, url: str, *, raters: int, batch_size: int, seed: int, retry: bool) -> None:
        self.url = url
        self.n_raters = raters
        self.batch_size = batch_size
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

    # ------------------------------------------------------------------ the session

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
