"""The initial policy's handovers against the real robot's (docs/sources.md).

Runs the initial policy mean for a set of seeds at a static, a dynamic and a runner's context and
prints min / median / max of each outcome beside the ranges measured on the real robot
(trials 151-196 of the authors' log: peak force 24-74 N, contact 0.16-0.46 s, done in
0.4-1.0 s, and a jerk of 116-412 in a unit the log does not give).
"""

from __future__ import annotations

import statistics
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from sim.params import INITIAL_MEAN
from sim.trial import run_trial

REAL_ROBOT = {
    "peak_human_force_n": "24-74",
    "contact_to_release_s": "0.16-0.46",
    "handover_duration_s": "0.4-1.0",
    # Their log's jerk column has no unit; its range beside ours in m/s³, marked unitless.
    "peak_bottle_jerk_m_per_s3": "116-412 (?)",
}
# The authors' report contexts (app/learning/contexts.py) and a runner's (ours).
CONTEXTS = {"static": 0.2, "dynamic": 0.5, "runner": 1.2}


def _metrics(job: tuple[float, int]) -> dict[str, Any]:
    context, seed = job
    return run_trial(context, INITIAL_MEAN, seed).metrics.as_dict()


def run_outcomes(seeds: int, workers: int = 2) -> dict[str, Any]:
    jobs = [(context, seed) for context in CONTEXTS.values() for seed in range(seeds)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(_metrics, jobs))
    out: dict[str, Any] = {"seeds": seeds}
    for i, (name, context) in enumerate(CONTEXTS.items()):
        rows = results[i * seeds : (i + 1) * seeds]
        summary: dict[str, Any] = {
            "context_m_per_s": context,
            "success_rate": sum(r["success"] for r in rows) / seeds,
            "failures": sorted({r["failure_kind"] for r in rows if r["failure_kind"]}),
        }
        for key in REAL_ROBOT:
            values = [r[key] for r in rows if r[key] is not None]
            summary[key] = (
                {"min": min(values), "median": statistics.median(values), "max": max(values)}
                if values
                else None
            )
        out[name] = summary
    return out


def format_outcomes(figures: dict[str, Any]) -> str:
    lines = [
        f"initial policy mean, seeds 0-{figures['seeds'] - 1}: min / median / max",
        f"{'outcome':<24}{'real robot':>12}"
        + "".join(f"{name + ' s=' + str(CONTEXTS[name]):>26}" for name in CONTEXTS),
    ]
    for key, real in REAL_ROBOT.items():
        cells = []
        for name in CONTEXTS:
            s = figures[name][key]
            cells.append(
                "-" if s is None else f"{s['min']:.2f} / {s['median']:.2f} / {s['max']:.2f}"
            )
        lines.append(f"{key:<24}{real:>12}" + "".join(f"{c:>26}" for c in cells))
    rates = "".join(f"{figures[n]['success_rate']:>26.0%}" for n in CONTEXTS)
    lines.append(f"{'success rate':<24}{'>95%':>12}" + rates)
    return "\n".join(lines)
