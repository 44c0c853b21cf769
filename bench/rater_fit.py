"""`handover bench rater-fit`: refit the synthetic rater's base and force, time and jerk
weights to the paper's figure and to real people (docs/world.md#the-synthetic-rater).

Trials: the paper's initial policy (ω ~ N(initial mean, diag(initial std²)), clipped to the
box, d_max ≥ d_min) at contexts drawn from the `authors` preset, seeds 5000-5039 and
7000-7119 for the fit and 6000-6079 for the check (tests/integration/test_rater_calibration.py
draws the same). The fit minimises, over (base, force, time, jerk) ≥ 0 with the tilt and
slowdown weights held,

    4 (ū − 6.8)² + Σ_k (ρ_k − ρ_k,people)²,

ū the mean utility over all fit trials (failures at their fixed utilities), ρ_k Spearman's
rank correlation of the utility with peak force, handover time and jerk over the
successful ones, and ρ_people = (−0.60, −0.68, −0.42), the real robot's 20 scored handovers
(docs/sources.md). Nelder-Mead from four starts. It prints the fit and the check; the
constants in app/learning/raters.py are set from it by hand (rounded), not at run time.
"""

from __future__ import annotations

import dataclasses
import functools
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.stats import spearmanr

from app.learning.protocol import ProtocolConfig
from app.learning.raters import WEIGHTS, UtilityWeights, handover_utility
from sim.params import INITIAL_MEAN, INITIAL_STD, clip_to_box
from sim.trial import TrialConfig, run_trial

FIT_SEEDS = (*range(5000, 5040), *range(7000, 7120))
CHECK_SEEDS = tuple(range(6000, 6080))
TARGET_MEAN = 6.8
PEOPLE = {
    "peak_human_force_n": -0.60,
    "handover_duration_s": -0.68,
    "peak_bottle_jerk_m_per_s3": -0.42,
}
STARTS = ((11.0, 1.5, 1.2, 0.4), (9.0, 3.0, 0.5, 0.5), (10.0, 5.0, 0.3, 1.0), (8.0, 2.0, 0.2, 0.2))


def initial_policy_trial(seed: int, finger_gear: bool = False) -> dict[str, Any]:
    """One trial of the paper's initial policy at an `authors` context: its metrics
    (`finger_gear`: fingers a pull cannot push open, TrialConfig)."""
    rng = np.random.default_rng(seed)
    context = float(ProtocolConfig().draw_contexts(1, rng)[0])
    omega = clip_to_box(rng.normal(INITIAL_MEAN, INITIAL_STD))
    omega[6] = max(omega[6], omega[5])
    return run_trial(
        context, omega, seed, config=TrialConfig(finger_gear=finger_gear)
    ).metrics.as_dict()


def agreement(outcomes: list[dict[str, Any]], weights: UtilityWeights) -> dict[str, float]:
    """Mean utility over all outcomes and its rank correlations over the successful ones."""
    u = [handover_utility(o, weights) for o in outcomes]
    done = [(ui, o) for ui, o in zip(u, outcomes, strict=True) if o["success"]]
    out = {"mean": float(np.mean(u))}
    for key in PEOPLE:
        out[key] = float(spearmanr([ui for ui, _ in done], [o[key] for _, o in done])[0])
    return out


def fit(outcomes: list[dict[str, Any]]) -> UtilityWeights:
    """The weights minimising the module docstring's loss (tilt and slowdown held)."""

    def weights(x: np.ndarray) -> UtilityWeights:
        return dataclasses.replace(
            WEIGHTS,
            base=x[0],
            force_points_per_10n=x[1],
            time_points_per_100ms=x[2],
            jerk_points_per_100=x[3],
        )

    def loss(x: np.ndarray) -> float:
        if np.min(x[1:]) < 0:
            return 1e9
        a = agreement(outcomes, weights(x))
        return 4.0 * (a["mean"] - TARGET_MEAN) ** 2 + sum(
            (a[k] - people) ** 2 for k, people in PEOPLE.items()
        )

    best = min(
        (
            minimize(
                loss,
                np.array(x0),
                method="Nelder-Mead",
                options={"maxiter": 4000, "xatol": 1e-4, "fatol": 1e-8},
            )
            for x0 in STARTS
        ),
        key=lambda r: float(r.fun),
    )
    return weights(best.x)


def run_rater_fit(workers: int = 2, *, finger_gear: bool = False) -> dict[str, Any]:
    trial = functools.partial(initial_policy_trial, finger_gear=finger_gear)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        fit_outcomes = list(pool.map(trial, FIT_SEEDS))
        check_outcomes = list(pool.map(trial, CHECK_SEEDS))
    fitted = fit(fit_outcomes)
    return {
        "finger_gear": finger_gear,
        "fitted": dataclasses.asdict(fitted),
        "current": dataclasses.asdict(WEIGHTS),
        "fit_with_fitted": agreement(fit_outcomes, fitted),
        "fit_with_current": agreement(fit_outcomes, WEIGHTS),
        "check_with_fitted": agreement(check_outcomes, fitted),
        "check_with_current": agreement(check_outcomes, WEIGHTS),
        "check_success_rate": float(np.mean([o["success"] for o in check_outcomes])),
        "people": PEOPLE,
        "target_mean": TARGET_MEAN,
    }


def format_rater_fit(figures: dict[str, Any]) -> str:
    def row(name: str, a: dict[str, float]) -> str:
        return f"{name:<34}{a['mean']:>6.2f}" + "".join(f"{a[k]:>8.2f}" for k in PEOPLE)

    fitted = ", ".join(f"{k} {v:.3g}" for k, v in figures["fitted"].items())
    current = ", ".join(f"{k} {v:.3g}" for k, v in figures["current"].items())
    return "\n".join(
        [
            f"fitted:  {fitted}",
            f"current: {current}",
            "",
            f"{'':<34}{'mean':>6}{'force':>8}{'time':>8}{'jerk':>8}",
            row("target / real people", {"mean": figures["target_mean"], **figures["people"]}),
            row("fit trials, fitted weights", figures["fit_with_fitted"]),
            row("fit trials, current weights", figures["fit_with_current"]),
            row("check trials, fitted weights", figures["check_with_fitted"]),
            row("check trials, current weights", figures["check_with_current"]),
            "",
            f"check trials successful: {100 * figures['check_success_rate']:.0f} %"
            + ("; fingers a pull cannot open (--finger-gear)" if figures["finger_gear"] else ""),
        ]
    )
