"""The robot's estimate of the context, and the ω it then acts with.

One job: from the tracker's samples [(t (s), hand position (3,) m, world frame)], estimate
the person's approach speed (m/s) once, when the tracked hand first comes within
CONTEXT_WINDOW_M (1 m) of the bottle's grip point; and turn `params` (a fixed ω or a
policy, a callable from the estimated speed to ω) into ControllerParams.

The estimate uses the samples from beyond 1 m, or all the tracker delivered if fewer than
3 came from there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from sim.params import ControllerParams, validate
from sim.tracker import estimate_speed

# The robot estimates the approach speed while the tracked hand is farther than this from
# the bottle's grip point (ours; the paper: "while the person is still more than 1 m away").
CONTEXT_WINDOW_M = 1.0

Vec = npt.NDArray[np.float64]
Policy = Callable[[float], "ControllerParams | Sequence[float] | npt.NDArray[np.float64]"]
ParamsOrPolicy = ControllerParams | Sequence[float] | npt.NDArray[np.float64] | Policy


def resolve(params: ParamsOrPolicy, estimated: float) -> ControllerParams:
    """ω for the estimated context (m/s): a fixed ω validated, or the policy's choice."""
    if isinstance(params, ControllerParams):
        return params
    if callable(params):
        chosen = params(estimated)
        if isinstance(chosen, ControllerParams):
            return chosen
        try:
            return validate(chosen)
        except ValueError as exc:
            raise ValueError(
                f"the policy returned an invalid ω for the estimated context "
                f"{estimated:.3f} m/s: {exc}"
            ) from exc
    return validate(params)


class ContextEstimator:
    """Collects the tracker's samples from beyond 1 m and estimates the speed once."""

    def __init__(self, grip_home_world: Vec) -> None:
        self.grip_home_world = grip_home_world  # (3,) m, the bottle's grip point at home
        self.far_samples: list[tuple[float, Vec]] = []  # tracker samples > 1 m away
        self.estimated_m_per_s: float | None = None

    def update(self, samples: list[tuple[float, Vec]]) -> float | None:
        """Look at the tracker's latest sample; return the estimate on the step it is made.

        `samples` is everything the tracker delivered so far. Returns None before the
        estimate and on every step after it.
        """
        far_samples = self.far_samples
        if (
            self.estimated_m_per_s is None
            and samples
            and (len(far_samples) == 0 or samples[-1] is not far_samples[-1])
        ):
            latest = samples[-1]
            if math.hypot(*(latest[1] - self.grip_home_world)) > CONTEXT_WINDOW_M:
                far_samples.append(latest)
            elif len(far_samples) >= 3 or len(samples) >= 3:
                # Normally from the samples beyond 1 m; if the tracker delivered too
                # few of those, from everything it delivered so far.
                self.estimated_m_per_s = estimate_speed(
                    far_samples if len(far_samples) >= 3 else samples
                )
                return self.estimated_m_per_s
        return None
