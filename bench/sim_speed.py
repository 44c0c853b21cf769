"""Simulator speed: real-time factor on one core and throughput with 1 and 2 processes.

The batch is the initial policy's mean at contexts spread over the paper's range (static and
dynamic), one seed each. Figures are medians over the batch; the process-pool figures time
the whole batch, so their ratio is the parallel speed-up measured in the same run.
"""

from __future__ import annotations

import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from sim.params import INITIAL_MEAN
from sim.trial import TrialConfig, run_trial

CONTEXTS_M_PER_S = (0.2, 0.4, 0.7, 1.0, 1.3, 1.6)


def _one(job: tuple[float, int]) -> tuple[float, float]:
    """(wall seconds, simulated seconds) of one trial, recording included."""
    context, seed = job
    start = time.perf_counter()
    result = run_trial(context, INITIAL_MEAN, seed, config=TrialConfig())
    wall = time.perf_counter() - start
    return wall, result.metrics.duration_s


def _jobs(trials: int) -> list[tuple[float, int]]:
    return [(CONTEXTS_M_PER_S[i % len(CONTEXTS_M_PER_S)], i) for i in range(trials)]


def _pool_rate(trials: int, workers: int) -> float:
    jobs = _jobs(trials)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        list(pool.map(_one, jobs[:workers]))  # warm the workers (imports, first world)
        start = time.perf_counter()
        list(pool.map(_one, jobs))
        return trials / (time.perf_counter() - start)


def run_benchmark(trials: int) -> dict[str, Any]:
    if trials < 2:
        raise ValueError(f"need at least 2 trials per measurement, got {trials}")
    runs = [_one(job) for job in _jobs(trials)]
    per_sim_s = [wall / sim for wall, sim in runs]
    rate_1 = _pool_rate(trials, 1)
    rate_2 = _pool_rate(trials, 2)
    return {
        "trials": trials,
        "median_wall_s_per_sim_s": statistics.median(per_sim_s),
        "median_realtime_factor": statistics.median(1.0 / x for x in per_sim_s),
        "median_trial_wall_s": statistics.median(w for w, _ in runs),
        "median_trial_sim_s": statistics.median(s for _, s in runs),
        "trials_per_s_1_process": rate_1,
        "trials_per_s_2_processes": rate_2,
        "speedup_2_over_1": rate_2 / rate_1,
    }


def format_table(figures: dict[str, Any]) -> str:
    rows = [
        ("trials per measurement", f"{figures['trials']}"),
        ("wall s per simulated s (1 core, median)", f"{figures['median_wall_s_per_sim_s']:.3f}"),
        ("real-time factor (median)", f"{figures['median_realtime_factor']:.1f}x"),
        (
            "trial: wall s / simulated s (median)",
            f"{figures['median_trial_wall_s']:.2f} / {figures['median_trial_sim_s']:.2f}",
        ),
        ("trials/s, 1 process", f"{figures['trials_per_s_1_process']:.2f}"),
        ("trials/s, 2 processes", f"{figures['trials_per_s_2_processes']:.2f}"),
        ("speed-up 2 vs 1 process", f"{figures['speedup_2_over_1']:.2f}x"),
    ]
    width = max(len(name) for name, _ in rows)
    return "\n".join(f"{name:<{width}}  {value}" for name, value in rows)
