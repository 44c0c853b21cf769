"""One refit of the protocol at study size: evidence fit of the reward GP, MAP, and a
C-REPS update on 500 artificial samples scored by the posterior mean.

The data are synthetic but shaped like a session's: n trials with ω (7,) and a context,
n − 1 preferences between consecutive trials and n/3 scores, from a smooth hidden reward.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from app.learning import creps, kernels, reward

N_PARAMS = 7
CONTEXT_BOX = (0.1, 1.6)
LOW = np.r_[np.zeros(N_PARAMS), CONTEXT_BOX[0]]  # ω here already lives in [0, 1]
HIGH = np.r_[np.ones(N_PARAMS), CONTEXT_BOX[1]]


def _session(n: int, rng: np.random.Generator) -> tuple[np.ndarray, reward.Feedback]:
    omega = rng.uniform(size=(n, N_PARAMS))
    context = rng.uniform(*CONTEXT_BOX, size=(n, 1))
    x = kernels.normalise(np.hstack([omega, context]), LOW, HIGH)
    hidden = 6.0 + 2.0 * np.sin(3 * x[:, 0]) - 1.5 * (x[:, 4] - 0.5) ** 2 + x[:, -1]
    noisy = hidden + rng.normal(0, 0.5, n)
    first, second = np.arange(1, n), np.arange(0, n - 1)
    better = noisy[first] > noisy[second]
    scored = rng.choice(n, size=n // 3, replace=False)
    fb = reward.Feedback(
        n_points=n,
        preferred=np.where(better, first, second),
        other=np.where(better, second, first),
        score_index=scored,
        score_value=np.clip(np.rint(noisy[scored]), 1, 10),
    )
    return x, fb


def time_refit(n: int, rng: np.random.Generator, restarts: int) -> dict[str, float]:
    x, fb = _session(n, rng)
    start = reward.Hyperparameters(signal_std=2.0, lengthscales=np.full(N_PARAMS + 1, 0.5))
    t0 = time.perf_counter()
    fitted = reward.fit_hyperparameters(x, fb, start, rng=rng, restarts=restarts)
    t1 = time.perf_counter()
    policy = creps.LinearGaussianPolicy.initial(np.full(N_PARAMS, 0.5), np.full(N_PARAMS, 0.2))
    contexts = rng.uniform(*CONTEXT_BOX, size=500)
    samples = policy.sample(contexts, rng, low=np.zeros(N_PARAMS), high=np.ones(N_PARAMS))
    x_art = kernels.normalise(np.hstack([samples, contexts[:, None]]), LOW, HIGH)
    scores, _ = fitted.fit.predict(x_art)
    creps.update(policy, contexts, samples, scores, epsilon=0.5, min_std=np.full(N_PARAMS, 0.01))
    t2 = time.perf_counter()
    return {"hyperparameters_and_map_s": t1 - t0, "policy_update_s": t2 - t1, "total_s": t2 - t0}


def _medians(n: int, repeats: int, restarts: int, rng: np.random.Generator) -> dict[str, float]:
    runs = [time_refit(n, rng, restarts) for _ in range(repeats)]
    return {f"median_{k}": statistics.median(r[k] for r in runs) for k in runs[0]}


def run_benchmark(
    n: int = 300, repeats: int = 3, restarts: int = 3, sizes: list[int] | None = None
) -> dict[str, Any]:
    """Median times of `repeats` refits at n trials; with `sizes`, also at each of those
    session sizes ("scaling": one dict of medians per size, in the order given)."""
    if n < 3 or repeats < 1 or restarts < 0:
        raise ValueError(
            f"need trials >= 3, repeats >= 1 and restarts >= 0, got {n}, {repeats}, {restarts}"
        )
    if sizes is not None and any(m < 3 for m in sizes):
        raise ValueError(f"every scaling size must be at least 3 trials, got {sizes}")
    rng = np.random.default_rng(0)
    at_n = _medians(n, repeats, restarts, rng)
    out: dict[str, Any] = {"trials": n, "restarts": restarts, "repeats": repeats, **at_n}
    if sizes is not None:  # the size n itself is the measurement above
        out["scaling"] = [
            {"trials": m, **(at_n if m == n else _medians(m, repeats, restarts, rng))}
            for m in sizes
        ]
    return out


def format_table(figures: dict[str, Any]) -> str:
    return "\n".join(
        [
            f"refit at {figures['trials']} trials, {figures['trials'] - 1} preferences, "
            f"{figures['trials'] // 3} scores ({figures['restarts']} restarts, median of "
            f"{figures['repeats']})",
            f"hyperparameters + MAP   {figures['median_hyperparameters_and_map_s']:.2f} s",
            f"policy update (C-REPS)  {figures['median_policy_update_s']:.2f} s",
            f"total                   {figures['median_total_s']:.2f} s   (target: at most 1 s)",
            *[
                f"  at {row['trials']:>4} trials: total {row['median_total_s']:.2f} s "
                f"(hyperparameters + MAP {row['median_hyperparameters_and_map_s']:.2f} s)"
                for row in figures.get("scaling", [])
            ],
        ]
    )
