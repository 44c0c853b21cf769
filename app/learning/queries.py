"""Which pair of trials to ask a rater about next.

- the paper's design: each new trial against the previous one (`consecutive_pair`);
- k random earlier trials (`random_earlier_pairs`), as in the authors' toy-task variants;
- the most informative pair under the current reward model (`most_informative_pair`):
  the expected information gain about the latent rewards from the answer (BALD, Houlsby,
  Huszár, Ghahramani, Lengyel 2011, eq. 3, with their probit approximation of the
  conditional entropy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy.stats import norm

from app.learning.reward import LaplaceFit

Array = npt.NDArray[np.float64]
STRATEGIES = ("consecutive", "random", "information")
_C2_PER_VAR = math.pi * math.log(2.0)  # h(Φ(x)) ≈ exp(−x² / (π ln 2)) (Houlsby et al.)


def consecutive_pair(new_index: int) -> tuple[int, int]:
    """(new, previous): the paper's protocol."""
    if new_index < 1:
        raise ValueError("the first trial has no previous trial to compare with")
    return new_index, new_index - 1


def random_earlier_pairs(new_index: int, k: int, rng: np.random.Generator
                         ) -> list[tuple[int, int]]:
    """(new, j) for k distinct earlier trials j drawn uniformly (fewer if there are fewer)."""
    if new_index < 1:
        raise ValueError("the first trial has no earlier trial to compare with")
    chosen = rng.choice(new_index, size=min(k, new_index), replace=False)
    return [(new_index, int(j)) for j in chosen]


def binary_entropy_bits(p: Array) -> Array:
    """h(p) = −p log₂ p − (1 − p) log₂(1 − p), 0 at p ∈ {0, 1}."""
    p = np.clip(p, 1e-300, 1.0 - 1e-16)
    return np.asarray(-(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p)))


def pair_information_bits(mean_diff: Array, var_diff: Array, preference_noise_std: float
                          ) -> Array:
    """Expected information (bits) from asking "is i better than j?" (BALD).

    With d = f_i − f_j ~ N(m, v) under the posterior and P(i ≻ j | d) = Φ(d / (√2 σ_p)):
      I = h(Φ(m / √(2σ_p² + v))) − E_d[h(Φ(d / (√2 σ_p)))],
      E_d[h(·)] ≈ c / √(c² + v) · exp(−m² / (2 (c² + v))),  c² = π ln 2 · σ_p².
    """
    m = np.asarray(mean_diff, dtype=np.float64)
    v = np.maximum(np.asarray(var_diff, dtype=np.float64), 0.0)
    sp2 = preference_noise_std**2
    marginal = binary_entropy_bits(norm.cdf(m / np.sqrt(2.0 * sp2 + v)))
    c2 = _C2_PER_VAR * sp2
    expected = np.sqrt(c2 / (c2 + v)) * np.exp(-(m**2) / (2.0 * (c2 + v)))
    return np.asarray(np.maximum(marginal - expected, 0.0))


def most_informative_pair(fit: LaplaceFit, candidates: Sequence[tuple[int, int]]
                          ) -> tuple[tuple[int, int], float]:
    """The candidate pair (i, j) of fitted trials with the largest expected information.

    Uses the Laplace posterior of the latent rewards at the fitted points.
    """
    if not candidates:
        raise ValueError("no candidate pairs to choose from")
    cov = fit.posterior_covariance()
    n = len(fit.x)
    pairs = np.asarray(candidates, dtype=np.int64)
    if np.any((pairs < 0) | (pairs >= n)) or np.any(pairs[:, 0] == pairs[:, 1]):
        raise ValueError("candidate pairs must name two different fitted trials")
    i, j = pairs[:, 0], pairs[:, 1]
    mean_diff = fit.f_map[i] - fit.f_map[j]
    var_diff = cov[i, i] + cov[j, j] - 2.0 * cov[i, j]
    gain = pair_information_bits(mean_diff, var_diff, fit.hyp.preference_noise_std)
    best = int(np.argmax(gain))
    return (int(i[best]), int(j[best])), float(gain[best])
