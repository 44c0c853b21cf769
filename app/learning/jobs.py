"""Trial jobs: what one trial runs, and the simulator's side of running it.

A job (`TrialJob`, `plan_batch`) is (true context s, sim seed, z (d,) standard normals),
drawn when the batch is planned; the robot acts on its ESTIMATED context ŝ through
`policy_callable`: ω = clip(a + K ŝ + L z, box), L Lᵀ = Σ (Kupcsik et al. 2013, eq. 5: a
sample of π(ω | ŝ) = N(a + K ŝ, Σ) with its noise fixed in advance). So a job replays bit
for bit from stored data. `PolicyCallable` holds arrays only, so it pickles into a worker
process.

Nothing here imports the simulator: a simulator is any `Simulate` (true context, policy
ŝ ↦ ω, seed) -> `SimulatedTrial`, and `MapFn` maps one over a batch. Pure numpy.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from app.learning import creps
from app.learning.protocol import ParameterSpace, ProtocolConfig

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TrialJob:
    """One trial to run: true context s (m/s), simulator seed, policy noise z (d,) ~ N(0, I)."""

    context_m_per_s: float
    seed: int
    z: FloatArray


@dataclass(frozen=True, eq=False)
class PolicyCallable:
    """ŝ ↦ ω = clip(a + K ŝ + L z, [low, high]) (d,), L = chol(Σ): one fixed sample of π.

    A plain picklable object (arrays only), so it can go to a worker process.
    """

    a: FloatArray
    K: FloatArray
    L: FloatArray
    z: FloatArray
    low: FloatArray
    high: FloatArray

    def __call__(self, context_estimated_m_per_s: float) -> FloatArray:
        s = float(context_estimated_m_per_s)
        omega = self.a + self.K[:, 0] * s + self.L @ self.z
        return np.asarray(np.clip(omega, self.low, self.high))


def policy_callable(
    policy: creps.LinearGaussianPolicy, space: ParameterSpace, z: npt.ArrayLike | None = None
) -> PolicyCallable:
    """The policy sample with noise z (d,) as a callable of the estimated context (m/s);
    z None (or zeros) gives the policy mean, clipped."""
    d = space.n_params
    if policy.n_params != d or policy.n_context != 1:
        raise ValueError(f"policy must map a scalar context to {d} parameters")
    z_arr = np.zeros(d) if z is None else np.asarray(z, dtype=np.float64).reshape(-1)
    if z_arr.shape != (d,) or not np.all(np.isfinite(z_arr)):
        raise ValueError(f"z must be {d} finite values")
    return PolicyCallable(
        a=policy.a.copy(),
        K=policy.K.copy(),
        L=np.asarray(np.linalg.cholesky(policy.Sigma), dtype=np.float64),
        z=z_arr,
        low=np.array(space.low),
        high=np.array(space.high),
    )


def plan_batch(
    policy: creps.LinearGaussianPolicy, n: int, rng: np.random.Generator, config: ProtocolConfig
) -> list[TrialJob]:
    """n jobs: contexts from the config's mixture, seeds in [0, 2³¹), z ~ N(0, I_d) each.

    The policy enters only through its dimension d: the jobs with the policy version they
    were planned under replay the trials exactly (`policy_callable`).
    """
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    contexts = config.draw_contexts(n, rng)
    seeds = rng.integers(0, 2**31, size=n)
    z = rng.standard_normal((n, policy.n_params))
    return [
        TrialJob(float(c), int(s), z[i].copy())
        for i, (c, s) in enumerate(zip(contexts, seeds, strict=True))
    ]


@dataclass(frozen=True, eq=False)
class SimulatedTrial:
    """What a simulator returns for one job: ω it used (d,) or None (the policy was never
    asked, e.g. the hand was lost first), the robot's estimated context (m/s) or None, and
    the outcome metrics (sim's `Metrics.as_dict()`)."""

    omega: FloatArray | None
    context_estimated_m_per_s: float | None
    metrics: dict[str, Any]


class Simulate(Protocol):
    """simulate(true context m/s, policy ŝ ↦ ω (d,), seed) -> SimulatedTrial."""

    def __call__(
        self, context_m_per_s: float, policy: Callable[[float], FloatArray], seed: int
    ) -> SimulatedTrial: ...


MapFn = Callable[..., Iterable[SimulatedTrial]]
