"""The authors' toy-task study (Kupcsik, Hsu, Lee 2015, docs/sources.md) over settings × seeds.

Each (setting, seed) job runs `app.learning.toy_study.run` in a process pool (one BLAS thread
per process); a job's random numbers depend only on (setting, seed), so results do not depend
on the pool or its order.
Figures at the last evaluation (190 trials for the full schedule) are the mean and standard
deviation over seeds (sample std, ddof = 1; 0 for one seed) of the authors' evaluation
(policy mean, 30 fixed contexts, one noisy shot each) and of the noise-free dense one, printed
beside the paper's numbers at 190 evaluations.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.learning import toy_settings, toy_study
from app.learning.blas import single_threaded_blas
from bench.ray_engine import engine_map

# The paper's results at 190 evaluations: (mean, std) over 15 seeds (raw r, as plotted).
PAPER_RESULTS: dict[str, tuple[float, float]] = {
    "consecutive+abs5": (-0.48, 0.20),
    "random1+abs5": (-0.70, 0.43),
    "random3+abs5": (-1.11, 0.82),
    "consecutive": (-1.43, 1.37),
    "random1": (-2.55, 1.99),
    "random3": (-2.85, 1.78),
    "abs-only-1": (-1.04, 0.79),
    "abs-only-3": (-1.41, 1.17),
    "abs-only-5": (-1.91, 1.17),
}
# The paper's learning curve for consecutive+abs5 at 40, 55, ..., 190 evaluations.
PAPER_CURVE_EVALUATIONS: tuple[int, ...] = tuple(range(40, 191, 15))
PAPER_CURVE: dict[str, tuple[float, ...]] = {
    "consecutive+abs5": (
        -4.67,
        -2.79,
        -2.07,
        -1.30,
        -1.00,
        -0.81,
        -0.71,
        -0.63,
        -0.56,
        -0.52,
        -0.48,
    ),
}


# The paper's best figure at 190 evaluations; the table reports when each mean curve gets there.
TARGET_REWARD = PAPER_RESULTS["consecutive+abs5"][0]


def first_reaching(
    evaluations: list[int], curve: list[float], target: float = TARGET_REWARD
) -> int | None:
    """The first evaluation count whose mean reward is at least `target` (None: never)."""
    for n, value in zip(evaluations, curve, strict=True):
        if value >= target:
            return n
    return None


def _job(job: tuple[str, int, int | None]) -> dict[str, Any]:
    """One (setting, seed, max_updates) run as a plain dict (top-level: picklable)."""
    setting, seed, max_updates = job
    r = toy_study.run(setting, seed, max_updates)
    return {
        "setting": r.setting,
        "seed": r.seed,
        "evaluations": r.evaluations,
        "authors_curve": r.authors_reward,
        "dense_curve": r.dense_reward,
        "a": r.final_a,
        "A": r.final_A,
        "authors": r.authors_reward[-1],
        "dense": r.dense_reward[-1],
        "failed_updates": r.n_failed_updates,
        "seconds": r.seconds,
        "phase_seconds": r.phase_seconds,
    }


def _std(values: list[float]) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def _summary(name: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate the runs of one setting (sorted by seed) into the documented dict."""
    authors = [float(r["authors"]) for r in runs]
    dense = [float(r["dense"]) for r in runs]
    curves = np.array([r["authors_curve"] for r in runs], dtype=np.float64)
    dense_curves = np.array([r["dense_curve"] for r in runs], dtype=np.float64)
    paper = PAPER_RESULTS.get(name)
    return {
        "name": name,
        "evaluations": list(runs[0]["evaluations"]),
        "mean": float(np.mean(authors)),
        "std": _std(authors),
        "dense_mean": float(np.mean(dense)),
        "dense_std": _std(dense),
        "curve_mean": [float(v) for v in curves.mean(axis=0)],
        "first_reaching_target": first_reaching(
            list(runs[0]["evaluations"]), [float(v) for v in curves.mean(axis=0)]
        ),
        "dense_curve_mean": [float(v) for v in dense_curves.mean(axis=0)],
        "per_seed": [
            {
                "seed": r["seed"],
                "a": r["a"],
                "A": r["A"],
                "authors": r["authors"],
                "dense": r["dense"],
                "failed_updates": r["failed_updates"],
                "seconds": r["seconds"],
                "phase_seconds": r["phase_seconds"],
            }
            for r in runs
        ],
        "paper": None if paper is None else {"mean": paper[0], "std": paper[1]},
        "paper_curve": (
            None
            if name not in PAPER_CURVE
            else {"evaluations": list(PAPER_CURVE_EVALUATIONS), "mean": list(PAPER_CURVE[name])}
        ),
    }


def run_benchmark(
    settings: list[str],
    seeds: int,
    workers: int = 2,
    max_updates: int | None = None,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Run every (setting, seed) for seeds 0..seeds−1 with `workers` processes, or each as
    a Ray task on the Ray `ray_address` names (bench/ray_engine.py; "workers" is then the
    cluster's CPUs).

    Returns a JSON-able dict {"settings": [{"name", "evaluations", "mean", "std",
    "dense_mean", "dense_std", "curve_mean", "first_reaching_target", "dense_curve_mean",
    "per_seed": [{"seed", "a", "A", "authors", "dense", "failed_updates", "seconds",
    "phase_seconds"}], "paper": {"mean", "std"} or None, "paper_curve"}], "seeds",
    "max_updates", "workers",
    "wall_seconds"}. mean/std: the authors' evaluation at the last evaluation over seeds.
    """
    for name in settings:
        toy_settings.toy_setting(name)  # ValueError before any process starts
    if seeds < 1:
        raise ValueError(f"need at least 1 seed, got {seeds}")
    if workers < 1:
        raise ValueError(f"need at least 1 worker, got {workers}")
    jobs = [(name, seed, max_updates) for name in settings for seed in range(seeds)]
    single_threaded_blas()  # threaded OpenBLAS is many times slower on these small matrices
    start = time.perf_counter()
    with engine_map(min(workers, len(jobs)), ray_address) as (mapper, workers):
        runs = mapper(_job, jobs)
    wall = time.perf_counter() - start
    by_name = {
        name: sorted((r for r in runs if r["setting"] == name), key=lambda r: r["seed"])
        for name in settings
    }
    return {
        "settings": [_summary(name, by_name[name]) for name in dict.fromkeys(settings)],
        "seeds": seeds,
        "max_updates": max_updates,
        "workers": workers,
        "wall_seconds": wall,
    }


def _reach_cell(summary: dict[str, Any]) -> str:
    """The table cell for `first_reaching_target` (recomputed for older result dicts)."""
    reach = summary.get(
        "first_reaching_target", first_reaching(summary["evaluations"], summary["curve_mean"])
    )
    return "never" if reach is None else str(reach)


def format_table(result: dict[str, Any]) -> str:
    """One row per setting: ours (authors' evaluation, dense) beside the paper's numbers.

    All figures are raw rewards at the last evaluation, mean ± std over seeds, except the
    first evaluation count at which the mean curve (authors' evaluation) reaches the
    paper's best figure, −0.48.
    """
    header = (
        "setting",
        "evals",
        "ours (authors' eval)",
        "ours (dense)",
        "paper @190",
        f"mean ≥ {TARGET_REWARD:.2f} at",
        "failed upd.",
    )
    rows: list[tuple[str, ...]] = [header]
    for s in result["settings"]:
        paper = s["paper"]
        failed = sum(p["failed_updates"] for p in s["per_seed"])
        rows.append(
            (
                s["name"],
                str(s["evaluations"][-1]),
                f"{s['mean']:.2f} ± {s['std']:.2f}",
                f"{s['dense_mean']:.2f} ± {s['dense_std']:.2f}",
                "—" if paper is None else f"{paper['mean']:.2f} ± {paper['std']:.2f}",
                _reach_cell(s),
                str(failed),
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    seeds = result.get("seeds")
    lines.append(
        f"mean ± std over {seeds} seed(s); raw reward (0 is a hit); "
        f"wall {result.get('wall_seconds', float('nan')):.0f} s"
    )
    for s in result["settings"]:
        curve = s.get("paper_curve")
        if curve is None:
            continue
        ours = dict(zip(s["evaluations"], s["curve_mean"], strict=True))
        shown = [
            (n, m) for n, m in zip(curve["evaluations"], curve["mean"], strict=True) if n in ours
        ]
        if shown:
            lines.append(
                f"{s['name']} curve (evals: ours / paper): "
                + ", ".join(f"{n}: {ours[n]:.2f} / {m:.2f}" for n, m in shown)
            )
    return "\n".join(lines)
