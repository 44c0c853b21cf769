"""Which pair of trials to ask a rater about next.

- the paper's design: each new trial against the previous one (`consecutive_pair`);
- k random earlier trials (`random_earlier_pairs`), as in the authors' toy-task variants;
- the k earlier trials of the nearest contexts (`nearest_context_pairs`, ours): a pair at
  (almost) the same context compares the parameters ω alone, which is what C-REPS needs
  (its weights exp((R − V(s)) / η) subtract a baseline per context), while a pair across
  contexts is mostly decided by the context (a static handover against a fast one);
- the most informative pair under the current reward model (`most_informative_pair`):
  the expected information gain about the latent rewards from the answer (BALD, Houlsby,
  Huszár, Ghahramani, Lengyel 2011, eq. 3, with their probit approximation of the
  conditional entropy);
- the pair with the largest expected utility of the best option (`best_eubo_pair`):
  EUBO(i, j) = E[max(f_i, f_j)] under the joint Gaussian posterior (Lin, Astudillo,
  Frazier, Bakshy 2022, eq. 3; Astudillo, Lin, Bakshy, Frazier 2023 "qEUBO"), in closed
  form (Clark 1961).

`choose_pair(fit, candidates, criterion)` selects between the two model-based choices
(`PAIR_CRITERIA`). `STRATEGIES` are the names the loop's configuration accepts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
from scipy.stats import norm

from app.learning.reward import LaplaceFit

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
QueryStrategy = Literal["consecutive", "random", "nearest", "information", "eubo"]
STRATEGIES: tuple[QueryStrategy, ...] = get_args(QueryStrategy)
PAIR_CRITERIA = ("information", "eubo")
_C2_PER_VAR = math.pi * math.log(2.0)  # h(Φ(x)) ≈ exp(−x² / (π ln 2)) (Houlsby et al.)


def consecutive_pair(new_index: int) -> tuple[int, int]:
    """(new, previous): the paper's protocol."""
    if new_index < 1:
        raise ValueError("the first trial has no previous trial to compare with")
    return new_index, new_index - 1


def random_earlier_pairs(new_index: int, k: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """(new, j) for k distinct earlier trials j drawn uniformly (fewer if there are fewer)."""
    if new_index < 1:
        raise ValueError("the first trial has no earlier trial to compare with")
    chosen = rng.choice(new_index, size=min(k, new_index), replace=False)
    return [(new_index, int(j)) for j in chosen]


def nearest_context_pairs(new_index: int, contexts: npt.ArrayLike, k: int) -> list[tuple[int, int]]:
    """(new, j) for the k earlier trials j whose context s_j (contexts[:new_index]) is
    closest to the new trial's s_new = contexts[new_index], nearest first; among equally
    near ones the most recent first (fewer pairs if there are fewer earlier trials).

    contexts: (n,) with n > new_index, any unit (the robot's estimates, in m/s, in the loop).
    """
    if new_index < 1:
        raise ValueError("the first trial has no earlier trial to compare with")
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    s = np.asarray(contexts, dtype=np.float64).reshape(-1)
    if len(s) <= new_index:
        raise ValueError(f"contexts has {len(s)} entries; trial {new_index} has none")
    if not np.all(np.isfinite(s[: new_index + 1])):
        raise ValueError("contexts must be finite")
    distance = np.abs(s[:new_index] - s[new_index])
    earlier = np.arange(new_index)
    order = np.lexsort((-earlier, distance))  # by distance, then most recent first
    return [(new_index, int(j)) for j in order[:k]]


def binary_entropy_bits(p: Array) -> Array:
    """h(p) = −p log₂ p − (1 − p) log₂(1 − p), 0 at p ∈ {0, 1}."""
    p = np.clip(p, 1e-300, 1.0 - 1e-16)
    return np.asarray(-(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p)))


def pair_information_bits(mean_diff: Array, var_diff: Array, preference_noise_std: float) -> Array:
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


def most_informative_pair(
    fit: LaplaceFit, candidates: Sequence[tuple[int, int]]
) -> tuple[tuple[int, int], float]:
    """The candidate pair (i, j) of fitted trials with the largest expected information.

    Uses the Laplace posterior of the latent rewards at the fitted points.
    """
    pairs, _, cov = _pair_moments(fit, candidates)
    i, j = pairs[:, 0], pairs[:, 1]
    mean_diff = fit.f_map[i] - fit.f_map[j]
    var_diff = cov[i, i] + cov[j, j] - 2.0 * cov[i, j]
    gain = pair_information_bits(mean_diff, var_diff, fit.hyp.preference_noise_std)
    best = int(np.argmax(gain))
    return (int(i[best]), int(j[best])), float(gain[best])


def pair_eubo(mean_i: Array, mean_j: Array, var_i: Array, var_j: Array, cov_ij: Array) -> Array:
    """E[max(f_i, f_j)] for (f_i, f_j) jointly Gaussian; all arguments broadcast (k,).

    max(f_i, f_j) = f_j + max(d, 0) with d = f_i − f_j ~ N(m, v), m = μ_i − μ_j,
    v = σ_i² + σ_j² − 2σ_ij, and E[max(d, 0)] = m Φ(m/√v) + √v φ(m/√v) (Clark 1961), so
      EUBO = μ_j + m Φ(m/√v) + √v φ(m/√v)   (= max(μ_i, μ_j) when v = 0).
    """
    mi = np.asarray(mean_i, dtype=np.float64)
    mj = np.asarray(mean_j, dtype=np.float64)
    v = (
        np.asarray(var_i, dtype=np.float64)
        + np.asarray(var_j, dtype=np.float64)
        - 2.0 * np.asarray(cov_ij, dtype=np.float64)
    )
    if not (np.all(np.isfinite(mi)) and np.all(np.isfinite(mj)) and np.all(np.isfinite(v))):
        raise ValueError("EUBO needs finite means and covariances")
    sd = np.sqrt(np.maximum(v, 0.0))
    m = mi - mj
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sd > 0, m / np.where(sd > 0, sd, 1.0), 0.0)
    gain = np.where(sd > 0, m * norm.cdf(z) + sd * norm.pdf(z), np.maximum(m, 0.0))
    return np.asarray(mj + gain)


def _pair_moments(
    fit: LaplaceFit, candidates: Sequence[tuple[int, int]]
) -> tuple[IntArray, Array, Array]:
    """(pairs (k, 2), posterior means (n,), posterior covariance (n, n)) after checking."""
    if not candidates:
        raise ValueError("no candidate pairs to choose from")
    n = len(fit.x)
    pairs = np.asarray(candidates, dtype=np.int64).reshape(-1, 2)
    if np.any((pairs < 0) | (pairs >= n)) or np.any(pairs[:, 0] == pairs[:, 1]):
        raise ValueError("candidate pairs must name two different fitted trials")
    return pairs, fit.f_map, fit.posterior_covariance()


def best_eubo_pair(
    fit: LaplaceFit, candidates: Sequence[tuple[int, int]]
) -> tuple[tuple[int, int], float]:
    """The candidate pair (i, j) of fitted trials with the largest EUBO, and its value.

    Uses the Laplace posterior N(f̂, (K⁻¹ + W)⁻¹) of the latent rewards at the fitted points.
    """
    pairs, mean, cov = _pair_moments(fit, candidates)
    i, j = pairs[:, 0], pairs[:, 1]
    value = pair_eubo(mean[i], mean[j], cov[i, i], cov[j, j], cov[i, j])
    best = int(np.argmax(value))
    return (int(i[best]), int(j[best])), float(value[best])


def choose_pair(
    fit: LaplaceFit, candidates: Sequence[tuple[int, int]], criterion: str = "information"
) -> tuple[tuple[int, int], float]:
    """The best candidate pair under `criterion` ("information": BALD bits, as
    `most_informative_pair`; "eubo": `best_eubo_pair`), and its score."""
    if criterion == "information":
        return most_informative_pair(fit, candidates)
    if criterion == "eubo":
        return best_eubo_pair(fit, candidates)
    raise ValueError(f"criterion must be one of {PAIR_CRITERIA}, got {criterion!r}")
