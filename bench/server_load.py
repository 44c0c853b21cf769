"""`handover bench server`: the rating server under load, uvicorn + SQLite on loopback.

The load generator runs on the same 2-core machine as the server (asyncio, one process),
so the figures include the client's own cost. The capacity clients post with aiohttp
(`client="aiohttp"`, the default), whose CPU per request is a fraction of httpx's; httpx,
the earlier figures' client, is still selectable, and does the set-up and the other parts.

1. capacity: 8 closed-loop raters post scores as fast as they can (each score after the
   first on a trial is an edit: the old row is withdrawn, a new one inserted) for
   `capacity_s` seconds: submissions/s, p50/p99 latency, and the CPU time per answer of
   the server process and of the load generator. `repeats` runs, each on a fresh server,
   give the median run and the range; the study load and turnaround then run on one more
   fresh server.
2. study load: 32 raters, each fetching "next" and answering every 2 s, for `study_s`
   seconds, on a session of 40 simulated trials with overlap on and every rater wanted on
   every trial, so every rater has an item every time: p50/p95/p99 of "next" and of the answers.
3. batch turnaround: from the last answer of a batch to the next batch's first trial being
   done (refit + simulation + replay), measured on a small session.

The table of these figures: bench/server_load_table.py.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import aiohttp
import httpx
import numpy as np

from app.api.timing import server_timing_ms
from bench.live_server import ADMIN, LiveServer


def _percentiles(values_s: list[float]) -> dict[str, float]:
    if not values_s:
        return {"n": 0}
    ms = np.asarray(values_s) * 1e3
    return {
        "n": len(values_s),
        "p50_ms": float(np.percentile(ms, 50)),
        "p95_ms": float(np.percentile(ms, 95)),
        "p99_ms": float(np.percentile(ms, 99)),
    }


async def _session(
    client: httpx.AsyncClient, url: str, config: dict[str, Any], raters: int
) -> tuple[int, list[dict[str, str]]]:
    # Scripted raters answer at once: the watch gate (app.services.watching) is off.
    r = await client.post(
        f"{url}/api/sessions",
        headers=ADMIN,
        json={"name": "bench", "config": {"watch_gate": False, **config}},
    )
    r.raise_for_status()
    session = r.json()
    tokens = []
    for k in range(raters):
        j = await client.post(
            f"{url}/api/sessions/{session['id']}/raters",
            json={"name": f"r{k}", "join_code": session["join_code"]},
        )
        tokens.append({"Authorization": f"Bearer {j.json()['token']}"})
    return int(session["id"]), tokens


async def _done_trials(
    client: httpx.AsyncClient, url: str, sid: int, n: int, timeout_s: float = 300
) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        data = (await client.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN)).json()
        done = [t["id"] for t in data["trials"] if t["state"] == "done"]
        if len(done) >= n:
            return done
        await asyncio.sleep(0.5)
    raise RuntimeError(f"fewer than {n} trials finished in {timeout_s} s")


def _cpu_s(pid: int | None) -> float | None:
    """CPU seconds (user + system) the process has used, from /proc (None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


CLIENTS = ("aiohttp", "httpx")


async def capacity(
    url: str,
    seconds: float,
    clients: int = 8,
    server_pid: int | None = None,
    client_library: str = "aiohttp",
) -> dict[str, Any]:
    """Closed-loop score edits; with `server_pid`, also the server's and this load
    generator's CPU time per answer (figures that depend less on what else the machine
    runs than the rate does). `client_library` ("aiohttp" or "httpx") posts the scores."""
    if client_library not in CLIENTS:
        raise ValueError(f"client_library must be one of {CLIENTS}, got {client_library!r}")
    async with (
        httpx.AsyncClient(timeout=30) as client,
        aiohttp.ClientSession(
            connector=aiohttp.TCPConnector(limit=clients), timeout=aiohttp.ClientTimeout(total=30)
        ) as light,
    ):
        sid, raters = await _session(client, url, {"n_initial_trials": 4, "max_trials": 4}, clients)
        trials = await _done_trials(client, url, sid, 4)
        latencies: list[float] = []
        errors = 0
        stop_at = time.monotonic() + seconds

        async def post(path: str, headers: dict[str, str], body: dict[str, Any]) -> int:
            if client_library == "httpx":
                return (await client.post(url + path, headers=headers, json=body)).status_code
            async with light.post(url + path, headers=headers, json=body) as response:
                await response.read()
                return response.status

        async def loop(k: int) -> None:
            nonlocal errors
            n = 0
            while time.monotonic() < stop_at:
                trial = trials[n % len(trials)]
                t0 = time.perf_counter()
                status = await post(
                    f"/api/trials/{trial}/scores",
                    raters[k],
                    {"score": 1 + n % 10, "client_id": f"c{k}-{n}"},
                )
                latencies.append(time.perf_counter() - t0)
                errors += status not in (200, 201)
                n += 1

        start = time.monotonic()
        server_cpu, client_cpu = _cpu_s(server_pid), time.process_time()
        await asyncio.gather(*(loop(k) for k in range(clients)))
        elapsed = time.monotonic() - start
        server_cpu_end, client_cpu_end = _cpu_s(server_pid), time.process_time()
    n = max(len(latencies), 1)
    cpu: dict[str, float] = {"client_cpu_ms_per_answer": 1e3 * (client_cpu_end - client_cpu) / n}
    if server_cpu is not None and server_cpu_end is not None:
        cpu["server_cpu_ms_per_answer"] = 1e3 * (server_cpu_end - server_cpu) / n
    return {
        "clients": clients,
        "client_library": client_library,
        "seconds": elapsed,
        "submissions": len(latencies),
        "submissions_per_s": len(latencies) / elapsed,
        "errors": errors,
        **_percentiles(latencies),
        **cpu,
    }


async def study_load(
    url: str, seconds: float, raters_n: int = 32, period_s: float = 2.0
) -> dict[str, Any]:
    async with httpx.AsyncClient(
        timeout=30, limits=httpx.Limits(max_connections=raters_n + 4)
    ) as client:
        # 40 trials (80 items a rater) with overlap: every rater has work for the whole run.
        sid, raters = await _session(
            client,
            url,
            {
                "n_initial_trials": 40,
                "max_trials": 40,
                "overlap": True,
                "raters_per_trial": raters_n,
            },
            raters_n,
        )
        await _done_trials(client, url, sid, 40)
        # Per kind of request: the latency the rater saw, and the server's own share of it
        # (its Server-Timing header).
        seen_s: dict[str, list[float]] = {"next": [], "answer": []}
        server_s: dict[str, list[float]] = {"next": [], "answer": []}
        stop_at = time.monotonic() + seconds

        def record(kind: str, t0: float, response: httpx.Response) -> None:
            seen_s[kind].append(time.perf_counter() - t0)
            server_ms = server_timing_ms(response.headers)
            if server_ms is not None:
                server_s[kind].append(server_ms / 1e3)

        async def rater(k: int) -> None:
            await asyncio.sleep(period_s * k / raters_n)  # spread the raters over the period
            n = 0
            while time.monotonic() < stop_at:
                tick = time.monotonic()
                t0 = time.perf_counter()
                response = await client.get(f"{url}/api/sessions/{sid}/next", headers=raters[k])
                record("next", t0, response)
                task = response.json()
                if task["kind"] == "rate":
                    t0 = time.perf_counter()
                    response = await client.post(
                        f"{url}/api/trials/{task['trial']['id']}/scores",
                        headers=raters[k],
                        json={"score": 5, "client_id": f"s{k}-{n}"},
                    )
                    record("answer", t0, response)
                elif task["kind"] == "compare":
                    t0 = time.perf_counter()
                    response = await client.post(
                        f"{url}/api/sessions/{sid}/preferences",
                        headers=raters[k],
                        json={
                            "trial_a": task["trial_a"]["id"],
                            "trial_b": task["trial_b"]["id"],
                            "choice": "a",
                            "client_id": f"s{k}-{n}",
                        },
                    )
                    record("answer", t0, response)
                n += 1
                await asyncio.sleep(max(0.0, period_s - (time.monotonic() - tick)))

        await asyncio.gather(*(rater(k) for k in range(raters_n)))
    return {
        "raters": raters_n,
        "period_s": period_s,
        "seconds": seconds,
        **{kind: _percentiles(seen_s[kind]) for kind in seen_s},
        **{f"{kind}_server": _percentiles(server_s[kind]) for kind in server_s},
    }


async def turnaround(url: str, repeats: int = 2) -> dict[str, Any]:
    """Seconds from a batch's last answer to the first trial of the next batch being done."""
    async with httpx.AsyncClient(timeout=30) as client:
        sid, (rater,) = await _session(
            client, url, {"n_initial_trials": 3, "batch_size": 2, "max_trials": 3 + 2 * repeats}, 1
        )
        waits: list[float] = []
        last_answer = None
        version = 0
        while len(waits) < repeats:
            status = (await client.get(f"{url}/api/sessions/{sid}", headers=ADMIN)).json()
            if status["progress"]["policy_version"] > version and last_answer is not None:
                first_done = await _first_done_of_batch(
                    client, url, sid, status["progress"]["batch_index"]
                )
                waits.append(first_done - last_answer)
                version = status["progress"]["policy_version"]
                last_answer = None
                continue
            task = (await client.get(f"{url}/api/sessions/{sid}/next", headers=rater)).json()
            if task["kind"] == "wait":
                await asyncio.sleep(0.05)
                continue
            if task["kind"] == "rate":
                await client.post(
                    f"{url}/api/trials/{task['trial']['id']}/scores",
                    headers=rater,
                    json={"score": 6, "client_id": f"t{time.time_ns()}"},
                )
            else:
                await client.post(
                    f"{url}/api/sessions/{sid}/preferences",
                    headers=rater,
                    json={
                        "trial_a": task["trial_a"]["id"],
                        "trial_b": task["trial_b"]["id"],
                        "choice": "b",
                        "client_id": f"t{time.time_ns()}",
                    },
                )
            last_answer = time.monotonic()
    return {"repeats": repeats, "seconds": waits, "median_s": statistics.median(waits)}


async def _first_done_of_batch(client: httpx.AsyncClient, url: str, sid: int, batch: int) -> float:
    while True:
        data = (await client.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN)).json()
        if any(t["batch_index"] == batch and t["state"] == "done" for t in data["trials"]):
            return time.monotonic()
        await asyncio.sleep(0.05)


def _middle(runs: list[dict[str, Any]], key: Callable[[dict[str, Any]], float]) -> dict[str, Any]:
    """The run in the middle when sorted by `key` (the lower middle of an even number)."""
    return sorted(runs, key=key)[(len(runs) - 1) // 2]


def run_benchmark(
    capacity_s: float = 10.0,
    study_s: float = 60.0,
    workers: int = 2,
    *,
    capacity_only: bool = False,
    repeats: int = 1,
    study_repeats: int = 1,
    client_library: str = "aiohttp",
) -> dict[str, Any]:
    """Capacity `repeats` times (a fresh server each: the figures of the median run, and
    every run's rate), then unless `capacity_only` the study load `study_repeats` times
    (a fresh server each: the run whose "next" p99 is the median, and every run's p99s)
    and the batch turnaround on the last of those servers."""
    with tempfile.TemporaryDirectory(prefix="handover-bench-") as root:
        runs = []
        for k in range(repeats):
            server = LiveServer(Path(root) / f"capacity-{k}", workers=workers)
            server.root.mkdir()
            server.start()
            try:
                pid = server.process.pid if server.process is not None else None
                runs.append(
                    asyncio.run(
                        capacity(
                            server.url, capacity_s, server_pid=pid, client_library=client_library
                        )
                    )
                )
            finally:
                server.stop()
        figures: dict[str, Any] = {
            "capacity": {
                **_middle(runs, lambda run: run["submissions_per_s"]),
                "runs_submissions_per_s": sorted(run["submissions_per_s"] for run in runs),
            }
        }
        if capacity_only:
            return figures
        studies = []
        for k in range(study_repeats):
            server = LiveServer(Path(root) / f"study-{k}", workers=workers)
            server.root.mkdir()
            server.start()
            try:
                studies.append(asyncio.run(study_load(server.url, study_s)))
                if k == study_repeats - 1:
                    figures["turnaround"] = asyncio.run(turnaround(server.url))
            finally:
                server.stop()
        figures["study_load"] = {
            **_middle(studies, lambda run: run["next"].get("p99_ms", 0.0)),
            "runs_next_p99_ms": [run["next"].get("p99_ms") for run in studies],
            "runs_answer_p99_ms": [run["answer"].get("p99_ms") for run in studies],
        }
        return figures
