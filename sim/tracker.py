"""The Kinect-like hand tracker as the robot sees it, and the approach speed it estimates.

The tracker samples the simulated person's true hand position (sim/taker.py) at its frame
rate with noise, latency and dropped frames, and may lose the hand for good; the robot
estimates the context s (m/s) from its samples by a least-squares straight walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrackerConfig:
    """A Kinect-like hand tracker as the robot sees it."""

    rate_hz: float = 30.0
    noise_std_m: float = 0.01
    latency_s: float = 0.067
    frame_drop_probability: float = 0.02
    loss_probability: float = 0.03  # per trial: the hand is lost for good
    loss_after_context_s: tuple[float, float] = (0.2, 2.0)


class Tracker:
    """Samples the true hand position at rate_hz with noise and latency; may lose the hand.

    A lost hand is lost for the rest of the trial. It happens, with loss_probability per
    trial, at a random time after the context estimate (so the robot always has its context).
    """

    def __init__(self, config: TrackerConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.period_s = 1.0 / config.rate_hz
        self.next_sample_s = 0.0
        self.pending: list[tuple[float, Vec]] = []  # (time it becomes visible, position)
        self.latest: Vec | None = None
        self.latest_time_s = -math.inf
        self.samples: list[tuple[float, Vec]] = []  # what the robot received
        self.will_lose = bool(rng.uniform() < config.loss_probability)
        self.loss_delay_s = float(rng.uniform(*config.loss_after_context_s))
        self.lost_at_s: float | None = None
        self.context_time_s: float | None = None

    def observe(self, t_s: float, true_hand_world: Vec) -> None:
        """Feed the true position at time t_s; sample when a camera frame is due."""
        if t_s + 1e-12 >= self.next_sample_s:
            self.next_sample_s += self.period_s
            noise = self.rng.normal(0.0, self.config.noise_std_m, size=3)
            dropped = self.rng.uniform() < self.config.frame_drop_probability
            if (
                self.will_lose
                and self.context_time_s is not None
                and self.lost_at_s is None
                and t_s >= self.context_time_s + self.loss_delay_s
            ):
                self.lost_at_s = t_s
            if not dropped and self.lost_at_s is None:
                self.pending.append((t_s + self.config.latency_s, true_hand_world + noise))
        while self.pending and self.pending[0][0] <= t_s + 1e-12:
            _, pos = self.pending.pop(0)
            self.latest = pos
            self.latest_time_s = t_s
            self.samples.append((t_s, pos))

    def hand(self, t_s: float, max_age_s: float = 0.3) -> Vec | None:
        """The latest tracked hand position, or None when nothing arrived for max_age_s."""
        if self.latest is None or t_s - self.latest_time_s > max_age_s:
            return None
        return self.latest


def estimate_speed(samples: list[tuple[float, Vec]]) -> float:
    """Least-squares speed ‖v‖ (m/s) from tracked samples [(t, pos (3,))] of a straight walk.

    Fits pos(t) = p0 + v t per axis (ordinary least squares) over the given samples.
    """
    if len(samples) < 3:
        raise ValueError(
            f"need at least 3 tracked samples to estimate the speed, got {len(samples)}"
        )
    t = np.array([s[0] for s in samples])
    pos = np.stack([s[1] for s in samples])
    design = np.stack([np.ones_like(t), t - t.mean()], axis=1)
    coef, *_ = np.linalg.lstsq(design, pos, rcond=None)
    return float(np.linalg.norm(coef[1]))
