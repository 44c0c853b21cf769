"""`handover bench scale` (issue 17): how the headless study scales on Ray, and what Ray
costs per task, measured in one run on local Rays of 1 and of 2 CPUs (loopback only).

- The study: `bench.experiment.run_benchmark` on Ray (`trials`, `seeds`, the evaluation's
  `eval_seeds`), its wall time on each Ray and its simulations per second; the speed-up is
  the ratio of the 1-CPU wall time to the 2-CPU one.
- Ray's cost per task, on the 1-CPU Ray: `tasks` simulations of the initial policy as Ray
  tasks, each timing its own simulation inside the task; (wall time − the tasks' own
  seconds) / tasks is what Ray adds per task (scheduling, argument and result transfer),
  beside the median simulation; and `tasks` empty tasks, submitted at once, give the cost
  per task of a task that does nothing.

Each Ray is pinned to its number of cores (`ray_session(cpus=...)`) and warmed up with one
simulation before the clock starts (its workers started, the simulator imported). The count
of simulations covers the study's trials and evaluations (no oracle: `scale` runs none).

- The server: a real `handover serve` (`bench.live_server`) runs one session's
  `server_trials` initial trials, with its trial pool as a local process pool and as a
  local Ray (`HANDOVER_RAY_ADDRESS=local`), each of 1 and 2 workers; trials per second
  from the session's creation to its last stored trial, after a warm-up session that
  starts the workers. The four servers run in turn, `server_rounds` times (this machine's
  speed drifts by tens of per cent from one minute to the next), and each figure is the
  median of its rounds.
- The pool's cost per trial in the server: each trial times itself inside its worker
  (`TrialOutput.worker_s`: simulation, replay, bytes) and the server times it from submit
  to result; both are in the server's log (`app.services.dispatcher.STORED_LOG`). Their
  difference is what the pool added: a process pool's pipes, or Ray's scheduling and
  transfer, with the event loop's latency in either (and, in a server with raters, the
  wait behind a pair replay's build, which shares the pool: `bench scale`'s sessions have
  no raters). Figures are medians over every measured trial of every round; Ray's cost per
  trial is the 1-worker Ray's, as a share of its median trial.
"""

from __future__ import annotations

import math
import re
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import policy_callable
from app.learning.protocol import ProtocolConfig
from bench.experiment import parameter_space, run_benchmark, simulate_trial
from bench.live_server import ADMIN, LiveServer
from bench.ray_engine import LOCAL, RayMap, ray_session

CPU_COUNTS = (1, 2)
# The server's log line of a trial it stored (app.services.dispatcher.STORED_LOG, which a
# benchmark may not import: it reads the server's log as any reader of it would)
STORED_PATTERN = re.compile(
    r"trial (\d+) stored \(attempt (\d+)\): ([\d.]+) s in its worker, ([\d.]+) s from "
    r"submit to result"
)
CONTEXTS_M_PER_S = (0.2, 0.5)  # a static and a dynamic approach, in turn


def timed_simulation(context_m_per_s: float, seed: int) -> float:
    """Seconds one simulation of the initial policy mean takes, measured where it runs."""
    space = parameter_space()
    policy = policy_callable(space.initial_policy(), space)
    start = time.perf_counter()
    simulate_trial(context_m_per_s, policy, seed)
    return time.perf_counter() - start


def nothing(_: int) -> int:
    """A task that does nothing: its round trip is Ray's alone."""
    return 0


def _simulations(trials: int, seeds: int, config: ProtocolConfig, ev: EvaluationConfig) -> int:
    """The simulations a study of `trials` trials runs per seed, times the seeds: its
    trials (the initial ones, then whole batches until `trials` have run), and the
    evaluation set (twice with the exploring policy) at every record."""
    updates = math.ceil((trials - config.n_initial_trials) / config.batch_size)
    run = config.n_initial_trials + updates * config.batch_size
    per_record = len(ev.jobs()) * (2 if ev.explore else 1)
    return seeds * (run + (1 + updates) * per_record)


def run_scale(
    trials: int = 60,
    seeds: int = 4,
    *,
    eval_seeds: int = 1,
    tasks: int = 40,
    server_trials: int = 16,
    server_rounds: int = 3,
    config: ProtocolConfig | None = None,
    evaluation: EvaluationConfig | None = None,
) -> dict[str, Any]:
    """The figures of the module docstring, JSON-able: "study" {cpus: {"wall_s",
    "simulations_per_s"}}, "speedup" (1-CPU wall / 2-CPU wall), "tasks" {"n",
    "median_simulation_s", "overhead_per_task_s", "overhead_share", "empty_task_s"}.
    `evaluation`, when given, replaces the evaluation set of `eval_seeds` seeds."""
    if min(trials, seeds, tasks, eval_seeds, server_rounds) < 1 or server_trials < 2:
        raise ValueError(
            f"trials, seeds, eval_seeds, tasks and server_rounds must be at least 1 and "
            f"server_trials at least 2 (a session's fewest), got {trials}, {seeds}, "
            f"{eval_seeds}, {tasks}, {server_rounds}, {server_trials}"
        )
    cfg = (config or ProtocolConfig()).validate()
    ev = evaluation or EvaluationConfig(seeds=tuple(910_001 + i for i in range(eval_seeds)))
    n_simulations = _simulations(trials, seeds, cfg, ev)
    study: dict[int, dict[str, float]] = {}
    per_task: dict[str, float] = {}
    for cpus in CPU_COUNTS:
        with ray_session(LOCAL, cpus=cpus) as got:
            if got != cpus:
                raise RuntimeError(f"asked Ray for {cpus} CPUs, got {got}")
            RayMap()(timed_simulation, [CONTEXTS_M_PER_S[0]], [0])  # warm-up, not timed
            start = time.perf_counter()
            run_benchmark(
                trials, seeds, config=cfg, evaluation=ev, progress=False, ray_address=LOCAL
            )
            wall = time.perf_counter() - start
            study[cpus] = {"wall_s": wall, "simulations_per_s": n_simulations / wall}
            if cpus == 1:
                per_task = _task_costs(tasks)
    pools = [(engine, workers) for engine in ("local", "ray") for workers in CPU_COUNTS]
    walls: dict[str, list[float]] = {f"{e}-{w}": [] for e, w in pools}
    timings: dict[str, list[TrialTiming]] = {key: [] for key in walls}
    for _ in range(server_rounds):
        for engine, workers in pools:
            wall, timed = server_session(server_trials, workers, ray=engine == "ray")
            walls[f"{engine}-{workers}"].append(wall)
            timings[f"{engine}-{workers}"] += timed
    server: dict[str, dict[str, Any]] = {
        key: {
            "workers": float(key.split("-")[1]),
            "trials": float(server_trials),
            "rounds": float(server_rounds),
            "wall_s": statistics.median(v),
            "wall_s_rounds": v,
            "trials_per_s": server_trials / statistics.median(v),
            **pool_costs(timings[key]),
        }
        for key, v in walls.items()
    }
    per_trial = {k: statistics.median(v) / server_trials for k, v in walls.items()}
    return {
        "trials": trials,
        "seeds": seeds,
        "eval_seeds": eval_seeds,
        "simulations": n_simulations,
        "study": study,
        "speedup": study[1]["wall_s"] / study[2]["wall_s"],
        "tasks": per_task,
        "server": server,
        "server_speedup": per_trial["ray-1"] / per_trial["ray-2"],
        "server_ray_cost_per_trial_s": server["ray-1"]["pool_cost_s"],
        "server_ray_cost_share": server["ray-1"]["pool_cost_share"],
    }


# (seconds in the worker, seconds from submit to result) of one trial in the server
TrialTiming = tuple[float, float]


def stored_timings(log_text: str, trial_ids: set[int]) -> list[TrialTiming]:
    """The timings the server logged for these trials as it stored them (the last
    attempt of each)."""
    found: dict[int, TrialTiming] = {}
    for match in STORED_PATTERN.finditer(log_text):
        trial_id = int(match.group(1))
        if trial_id in trial_ids:
            found[trial_id] = (float(match.group(3)), float(match.group(4)))
    if set(found) != trial_ids:
        raise RuntimeError(f"the server logged no timing for trials {trial_ids - set(found)}")
    return [found[t] for t in sorted(found)]


def pool_costs(timings: list[TrialTiming]) -> dict[str, float]:
    """Median seconds in the worker, median seconds the pool added (submit to result less
    the worker's), and the second as a share of the first."""
    worker = statistics.median(w for w, _ in timings)
    cost = statistics.median(r - w for w, r in timings)
    return {"worker_s": worker, "pool_cost_s": cost, "pool_cost_share": cost / worker}


def _session_seconds(client: httpx.Client, url: str, trials: int) -> tuple[float, set[int]]:
    """Seconds from creating a session of `trials` initial trials to its last one stored,
    and the ids of its trials."""
    config = {"n_initial_trials": trials, "batch_size": 1, "max_trials": trials}
    start = time.perf_counter()
    created = client.post(
        f"{url}/api/sessions", headers=ADMIN, json={"name": "scale", "config": config}
    )
    created.raise_for_status()
    sid = created.json()["id"]
    while True:
        counts = client.get(f"{url}/api/sessions/{sid}", headers=ADMIN).json()["trial_counts"]
        if counts["failed"]:
            raise RuntimeError(f"a trial failed in the server: {counts}")
        if counts["done"] == trials:
            wall = time.perf_counter() - start
            exported = client.get(f"{url}/api/sessions/{sid}/export", headers=ADMIN).json()
            return wall, {int(t["id"]) for t in exported["trials"]}
        time.sleep(0.2)  # asking often costs the server CPU the trials need


def server_session(trials: int, workers: int, *, ray: bool) -> tuple[float, list[TrialTiming]]:
    """A real server's seconds for a session of `trials` trials with `workers` trial
    workers (a local process pool, or, `ray`, a local Ray of that many CPUs) after a
    warm-up session of 2 trials per worker; and the timings of that session's trials."""
    settings = {"RAY_ADDRESS": LOCAL} if ray else {}
    with tempfile.TemporaryDirectory(prefix="scale") as root:
        server = LiveServer(Path(root), workers=workers, settings=settings)
        server.start()
        try:
            with httpx.Client(timeout=60) as client:
                _session_seconds(client, server.url, 2 * workers)  # starts the workers
                wall, trial_ids = _session_seconds(client, server.url, trials)
        finally:
            server.stop()
        timed = stored_timings((Path(root) / "server.log").read_text(), trial_ids)
    return wall, timed


def _task_costs(tasks: int) -> dict[str, float]:
    """Ray's cost per task on the Ray connected to (module docstring)."""
    ray_map = RayMap()
    ray_map(nothing, [0])  # the first task starts a worker: not a task's cost
    start = time.perf_counter()
    ray_map(nothing, range(tasks))
    empty = (time.perf_counter() - start) / tasks
    contexts = [CONTEXTS_M_PER_S[k % len(CONTEXTS_M_PER_S)] for k in range(tasks)]
    start = time.perf_counter()
    inside = ray_map(timed_simulation, contexts, range(tasks))
    wall = time.perf_counter() - start
    overhead = (wall - sum(inside)) / tasks
    median = statistics.median(inside)
    return {
        "n": float(tasks),
        "median_simulation_s": median,
        "overhead_per_task_s": overhead,
        "overhead_share": overhead / median,
        "empty_task_s": empty,
    }


def format_scale(figures: dict[str, Any]) -> str:
    study, costs = figures["study"], figures["tasks"]
    lines = [
        f"headless study on a local Ray: {figures['trials']} trials x {figures['seeds']} "
        f"seeds, {figures['eval_seeds']} evaluation seed(s): {figures['simulations']} "
        "simulations",
        "CPUs  wall (s)  simulations/s",
    ]
    for cpus in CPU_COUNTS:
        row = study[cpus]
        lines.append(f"{cpus:>4}  {row['wall_s']:>8.1f}  {row['simulations_per_s']:>13.2f}")
    lines += [
        f"speed-up on 2 CPUs: {figures['speedup']:.2f}x (goal 1.8x)",
        "",
        f"Ray's cost per task (1 CPU, {int(costs['n'])} tasks): "
        f"{1000 * costs['overhead_per_task_s']:.1f} ms beside a median simulation of "
        f"{costs['median_simulation_s']:.3f} s = {100 * costs['overhead_share']:.1f} % "
        f"(goal < 5 %); an empty task {1000 * costs['empty_task_s']:.1f} ms",
        "",
        f"the server: one session of {int(figures['server']['ray-1']['trials'])} trials, "
        f"median of {int(figures['server']['ray-1']['rounds'])} rounds",
        "pool         workers  wall (s)  trials/s  in worker (s)  pool's cost (ms, %)  rounds (s)",
    ]
    for key, row in figures["server"].items():
        engine = "Ray" if key.startswith("ray") else "processes"
        lines.append(
            f"{engine:<11}  {int(row['workers']):>7}  {row['wall_s']:>8.1f}  "
            f"{row['trials_per_s']:>8.2f}  {row['worker_s']:>13.3f}  "
            f"{1000 * row['pool_cost_s']:>9.1f} {100 * row['pool_cost_share']:>8.1f} %  "
            + " ".join(f"{w:.1f}" for w in row["wall_s_rounds"])
        )
    lines += [
        f"speed-up on 2 Ray CPUs: {figures['server_speedup']:.2f}x (goal 1.8x)",
        f"Ray's cost per trial (1 Ray CPU, median of every trial's submit-to-result less "
        f"its seconds in the worker): {1000 * figures['server_ray_cost_per_trial_s']:.1f} "
        f"ms = {100 * figures['server_ray_cost_share']:.1f} % of a trial (goal < 5 %)",
    ]
    return "\n".join(lines)
