"""Synthetic raters: a simulated person who scores and compares handovers from their outcome.

Ground-truth utility u(outcome) on the 1-10 scale, encoding the paper's findings
(Kupcsik, Hsu, Lee 2015, section "Experiments"; docs/sources.md):

- failures are rated lowest: dropped 1.0, collision 1.5, not released 2.0, hand lost 3.0;
- a successful handover starts from UtilityWeights.base and loses (weights per unit in
  UtilityWeights)
  - force points for every 10 N of peak pull beyond FORCE_FREE_N (people disliked
    having to pull; their scores fall with peak force, Spearman −0.60 on the real robot),
  - time points for every 100 ms the handover took beyond TIME_FREE_S (good ones
    took 0.4-0.6 s; −0.68), doubled in dynamic handovers (a strong preference for speed),
  - jerk points for every 100 m/s³ of peak bottle jerk beyond JERK_FREE (−0.42),
  - tilt points for every 10° the bottle tilted beyond TILT_FREE_DEG (a bottle
    that slips and tips in the person's hand; ours, no real data measured it),
  - in dynamic handovers, slowdown points times the fraction of walking speed the person lost;
- clipped to [1, 10].

The rater answers with noise: a score is the utility plus N(0, score_noise²), rounded to
1..10, and is given mostly for very good or very bad trials (as the paper observed): with
probability 0.2 + 0.8 ((u − 5.5) / 4.5)². A comparison looks at u_a − u_b plus
N(0, 2 compare_noise²) and answers "equal" within ±tie_threshold.

The utility is pluggable: :func:`load_utility` takes "path/to/file.py:function".
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

Outcome = Mapping[str, Any]
Utility = Callable[[Outcome], float]

FAILURE_UTILITY = {"dropped": 1.0, "collision": 1.5, "not_released": 2.0, "tracking_lost": 3.0}
# A perfect handover's utility before the penalties; fitted (with the force, time and jerk
# weights below) by `handover bench rater-fit` (bench/rater_fit.py) on 160 simulated trials
# of the paper's initial policy (seeds 5000-5039 and 7000-7119, contexts from the `authors`
# preset, app/learning/contexts.py), so that it averages 6.8 (the paper's figure) and its
# rank correlations with peak force, handover time and jerk over the successful ones come
# near people's on the real robot (−0.60, −0.68, −0.42); the tilt and slowdown weights are
# ours and held (docs/world.md#the-synthetic-rater has the last fit's figures: mean 6.78 and
# −0.51, −0.65, −0.44 with these weights). A test checks both on 80 other trials;
# it also ranks the real robot's 20 scored handovers as people did.
FORCE_FREE_N = 20.0
TIME_FREE_S = 0.5
JERK_FREE = 300.0
TILT_FREE_DEG = 10.0


@dataclass(frozen=True)
class UtilityWeights:
    """The default utility's base and points per unit of each outcome (module docstring)."""

    base: float = 10.4
    force_points_per_10n: float = 1.9
    time_points_per_100ms: float = 0.2
    jerk_points_per_100: float = 0.2
    tilt_points_per_10deg: float = 0.5
    slowdown_points: float = 1.5


WEIGHTS = UtilityWeights()


def handover_utility(outcome: Outcome, weights: UtilityWeights = WEIGHTS) -> float:
    """The default ground truth: see the module docstring for every term."""
    kind = outcome.get("failure_kind")
    if not outcome.get("success", False):
        return FAILURE_UTILITY.get(str(kind), 1.0)
    w = weights
    dynamic = bool(outcome.get("dynamic", False))
    force = float(outcome["peak_human_force_n"])
    total = float(outcome["handover_duration_s"])
    jerk = float(outcome["peak_bottle_jerk_m_per_s3"])
    u = w.base
    u -= w.force_points_per_10n * max(0.0, force - FORCE_FREE_N) / 10.0
    u -= (2.0 if dynamic else 1.0) * w.time_points_per_100ms * max(0.0, total - TIME_FREE_S) / 0.1
    u -= w.jerk_points_per_100 * max(0.0, jerk - JERK_FREE) / 100.0
    tilt_deg = math.degrees(float(outcome.get("bottle_max_tilt_rad", 0.0)))
    u -= w.tilt_points_per_10deg * max(0.0, tilt_deg - TILT_FREE_DEG) / 10.0
    kept = outcome.get("taker_speed_kept_ratio")
    if dynamic and kept is not None:
        u -= w.slowdown_points * (1.0 - min(1.0, max(0.0, float(kept))))
    return float(min(10.0, max(1.0, u)))


def load_utility(spec: str) -> Utility:
    """A utility from "path/to/file.py:function" (a callable from an outcome to a float)."""
    path_text, sep, name = spec.rpartition(":")
    if not sep or not path_text or not name:
        raise ValueError(f"utility must be given as path/to/file.py:function, got {spec!r}")
    path = Path(path_text)
    if not path.is_file():
        raise ValueError(f"utility file {path} does not exist")
    module_spec = importlib.util.spec_from_file_location(f"user_utility_{path.stem}", path)
    if module_spec is None or module_spec.loader is None:
        raise ValueError(f"cannot load {path} as a Python module")
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    function = getattr(module, name, None)
    if not callable(function):
        raise ValueError(f"{path} has no function {name!r}")
    return function


@dataclass(frozen=True)
class SyntheticRater:
    """A noisy person with a ground-truth utility (defaults: the paper-like handover rater)."""

    utility: Utility = handover_utility
    score_noise: float = 0.7
    compare_noise: float = 0.4
    tie_threshold: float = 0.3
    always_score: bool = False

    def score_probability(self, u: float) -> float:
        """How likely this rater gives a score at all for a trial of utility u."""
        if self.always_score:
            return 1.0
        return 0.2 + 0.8 * min(1.0, ((u - 5.5) / 4.5) ** 2)

    def score(self, outcome: Outcome, rng: np.random.Generator) -> int | None:
        """A 1-10 score, or None when the rater does not bother."""
        u = self.utility(outcome)
        if rng.uniform() >= self.score_probability(u):
            return None
        return int(min(10, max(1, round(u + rng.normal(0.0, self.score_noise)))))

    def compare(self, outcome_a: Outcome, outcome_b: Outcome, rng: np.random.Generator) -> str:
        """ "a", "b" or "equal"."""
        diff = (
            self.utility(outcome_a)
            - self.utility(outcome_b)
            + rng.normal(0.0, math.sqrt(2.0) * self.compare_noise)
        )
        if abs(diff) <= self.tie_threshold:
            return "equal"
        return "a" if diff > 0 else "b"
