"""`handover bench sweep`: what one controller parameter does to the rater's true utility.

Every other parameter stays at the initial policy mean; the named one takes each of the
given values, at each context, for seeds 0..n-1 of the simulated person. Per (context,
value): the mean true utility (the synthetic rater's ground truth, or `--utility`), the
success rate, and the mean peak force, handover time and peak jerk of the successful
trials. It tells how much room a parameter leaves, and which way a perfect learner would
move it in static and dynamic handovers.
"""

from __future__ import annotations

import math
import statistics
from typing import Any

from app.learning.raters import Utility, handover_utility, load_utility
from bench.ray_engine import engine_map
from sim.params import INITIAL_MEAN, PARAM_NAMES, PARAMS, validate
from sim.trial import run_trial

OUTCOMES = ("peak_human_force_n", "handover_duration_s", "peak_bottle_jerk_m_per_s3")


def _metrics(job: tuple[int, float, float, int]) -> dict[str, Any]:
    index, value, context, seed = job
    omega = INITIAL_MEAN.copy()
    omega[index] = value
    return run_trial(context, omega, seed).metrics.as_dict()


def run_sweep(
    param: str,
    values: list[float],
    contexts_m_per_s: list[float],
    seeds: int,
    *,
    utility: str | None = None,
    workers: int = 2,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """The sweep's figures (module docstring); ValueError names a bad argument. Its trials
    run in `workers` processes, or as Ray tasks on the Ray `ray_address` names
    (bench/ray_engine.py)."""
    if param not in PARAM_NAMES:
        raise ValueError(f"param must be one of {', '.join(PARAM_NAMES)}, got {param!r}")
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    if not values or not contexts_m_per_s:
        raise ValueError("give at least one value and one context")
    index = PARAM_NAMES.index(param)
    for value in values:  # the box's bounds, with the parameter's name in the message
        omega = INITIAL_MEAN.copy()
        omega[index] = value
        validate(omega)
    for context in contexts_m_per_s:
        if not math.isfinite(context) or context <= 0:
            raise ValueError(f"contexts must be positive speeds in m/s, got {context}")
    score: Utility = handover_utility if utility is None else load_utility(utility)
    jobs = [
        (index, value, context, seed)
        for context in contexts_m_per_s
        for value in values
        for seed in range(seeds)
    ]
    with engine_map(workers, ray_address) as (mapper, _):
        results = mapper(_metrics, jobs)
    rows = []
    for k in range(0, len(jobs), seeds):
        _, value, context, _ = jobs[k]
        trials = results[k : k + seeds]
        done = [t for t in trials if t["success"]]
        rows.append(
            {
                "context_m_per_s": context,
                "value": value,
                "true_utility": statistics.fmean(score(t) for t in trials),
                "success_rate": len(done) / len(trials),
                **{
                    key: (statistics.fmean(t[key] for t in done) if done else None)
                    for key in OUTCOMES
                },
            }
        )
    return {
        "param": param,
        "unit": PARAMS[index].unit,
        "seeds": seeds,
        "initial_mean": float(INITIAL_MEAN[index]),
        "utility": utility or "default",
        "rows": rows,
    }


def format_sweep(figures: dict[str, Any]) -> str:
    lines = [
        f"{figures['param']} ({figures['unit']}; initial mean "
        f"{figures['initial_mean']:g}), others at the initial mean, seeds "
        f"0-{figures['seeds'] - 1}, utility {figures['utility']}",
        f"{'context':>8}  {'value':>8}  {'utility':>7}  {'success':>7}  {'force N':>7}  "
        f"{'time s':>6}  {'jerk':>5}",
    ]

    def cell(value: float | None, width: int, digits: int) -> str:
        return f"{'-':>{width}}" if value is None else f"{value:>{width}.{digits}f}"

    for row in figures["rows"]:
        lines.append(
            f"{row['context_m_per_s']:>8.2f}  {row['value']:>8g}  "
            f"{row['true_utility']:>7.2f}  {100 * row['success_rate']:>6.0f}%  "
            f"{cell(row['peak_human_force_n'], 7, 1)}  {cell(row['handover_duration_s'], 6, 2)}"
            f"  {cell(row['peak_bottle_jerk_m_per_s3'], 5, 0)}"
        )
    return "\n".join(lines)
