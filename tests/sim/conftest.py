"""Trials shared by several physics tests (each takes about a second)."""

from __future__ import annotations

import functools

import numpy as np

from sim.params import INITIAL_MEAN
from sim.trial import TrialConfig, TrialResult, run_trial


def omega_with(**changes: float) -> np.ndarray:
    """The initial policy mean with some entries replaced, by index name."""
    from sim.params import PARAM_NAMES

    omega = INITIAL_MEAN.copy()
    for name, value in changes.items():
        omega[PARAM_NAMES.index(name)] = value
    return omega


@functools.lru_cache(maxsize=64)
def cached_trial(
    context: float, omega: tuple[float, ...], seed: int, config: TrialConfig | None = None
) -> TrialResult:
    return run_trial(context, np.array(omega), seed, config=config)
