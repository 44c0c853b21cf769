"""Query choice: the information of a pair is the BALD quantity, checked by Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from app.learning import queries, reward
from app.learning.reward import Feedback, Hyperparameters


@pytest.mark.parametrize("m, v", [(0.0, 4.0), (1.5, 2.0), (-0.5, 0.3), (3.0, 9.0)])
def test_pair_information_matches_monte_carlo(m: float, v: float) -> None:
    sp = 0.8
    rng = np.random.default_rng(0)
    d = rng.normal(m, np.sqrt(v), size=400_000)
    p_given_d = norm.cdf(d / (np.sqrt(2) * sp))
    exact = (
        queries.binary_entropy_bits(np.array(p_given_d.mean()))
        - queries.binary_entropy_bits(p_given_d).mean()
    )
    approx = queries.pair_information_bits(np.array(m), np.array(v), sp)
    # Houlsby et al.'s approximation is within a few hundredths of a bit.
    assert float(approx) == pytest.approx(float(exact), abs=0.03)


def test_information_is_bounded_and_vanishes_without_uncertainty() -> None:
    m = np.linspace(-3, 3, 13)
    for v in (0.0, 0.5, 5.0, 50.0):
        gain = queries.pair_information_bits(m, np.full_like(m, v), 1.0)
        assert np.all(gain >= 0) and np.all(gain <= 1.0)
    # More posterior uncertainty about an undecided pair means more to learn from it.
    at_zero = [
        float(queries.pair_information_bits(np.array(0.0), np.array(v), 1.0))
        for v in (0.1, 0.5, 2.0, 8.0)
    ]
    assert np.all(np.diff(at_zero) > 0)
    # The most uncertain, least decided comparison is the most informative.
    gains = queries.pair_information_bits(np.array([0.0, 2.0]), np.array([4.0, 4.0]), 1.0)
    assert gains[0] > gains[1]


def test_most_informative_pair_prefers_unexplored_trials() -> None:
    n = 6
    x = np.linspace(0, 1, n)[:, None]
    # Trials 0-3 compared a lot; 4 and 5 never.
    pref = np.array([1, 2, 3, 2, 3, 3])
    other = np.array([0, 1, 2, 0, 1, 0])
    fb = Feedback(n_points=n, preferred=pref, other=other)
    fit = reward.fit_map(x, fb, Hyperparameters(signal_std=2.0, lengthscales=np.array([0.15])))
    pair, gain = queries.most_informative_pair(fit, [(1, 0), (2, 1), (5, 4), (3, 2)])
    assert pair == (5, 4) and gain > 0


def test_nearest_context_pairs_take_the_closest_earlier_contexts_most_recent_first() -> None:
    contexts = np.array([0.30, 1.00, 0.90, 0.35, 0.95, 0.25, 0.95])
    # trial 6 (0.95 m/s): trial 4 at distance 0 first, then 2 and 1 (about 0.05 each)
    assert queries.nearest_context_pairs(6, contexts, 3) == [(6, 4), (6, 2), (6, 1)]
    # exact ties (binary fractions): the most recent of equally near trials comes first
    tied = np.array([0.5, 0.25, 0.75, 0.5, 0.5])
    assert queries.nearest_context_pairs(4, tied, 4) == [(4, 3), (4, 0), (4, 2), (4, 1)]
    # trial 5 (0.25 m/s) looks only at trials 0-4, never at the later trial 6
    assert queries.nearest_context_pairs(5, contexts, 2) == [(5, 0), (5, 3)]
    assert queries.nearest_context_pairs(1, contexts, 4) == [(1, 0)]
    with pytest.raises(ValueError, match="no earlier trial"):
        queries.nearest_context_pairs(0, contexts, 1)
    with pytest.raises(ValueError, match="k must be"):
        queries.nearest_context_pairs(3, contexts, 0)
    with pytest.raises(ValueError, match="trial 7 has none"):
        queries.nearest_context_pairs(7, contexts, 1)
    with pytest.raises(ValueError, match="finite"):
        queries.nearest_context_pairs(2, [0.3, np.nan, 0.4], 1)


def test_design_helpers_and_bad_input() -> None:
    assert queries.consecutive_pair(7) == (7, 6)
    pairs = queries.random_earlier_pairs(5, 3, np.random.default_rng(1))
    assert len(pairs) == 3 and len({j for _, j in pairs}) == 3
    assert all(i == 5 and 0 <= j < 5 for i, j in pairs)
    assert len(queries.random_earlier_pairs(2, 3, np.random.default_rng(1))) == 2
    with pytest.raises(ValueError, match="no previous trial"):
        queries.consecutive_pair(0)
    fit = reward.fit_map(
        np.array([[0.0], [1.0]]),
        Feedback(n_points=2, preferred=np.array([1]), other=np.array([0])),
        Hyperparameters(signal_std=1.0, lengthscales=np.array([0.5])),
    )
    with pytest.raises(ValueError, match="two different fitted trials"):
        queries.most_informative_pair(fit, [(0, 0)])


@pytest.mark.parametrize(
    "mi, mj, vi, vj, rho",
    [
        (0.0, 0.0, 1.0, 1.0, 0.0),
        (1.5, -0.3, 0.4, 2.0, 0.3),
        (-2.0, 1.0, 3.0, 0.5, -0.6),
        (4.0, 3.9, 0.01, 0.02, 0.9),
        (0.7, 0.2, 1.0, 1.0, 0.999),
    ],
)
def test_eubo_matches_monte_carlo(mi: float, mj: float, vi: float, vj: float, rho: float) -> None:
    rng = np.random.default_rng(3)
    cov_ij = rho * np.sqrt(vi * vj)
    samples = rng.multivariate_normal([mi, mj], [[vi, cov_ij], [cov_ij, vj]], size=1_000_000)
    best = samples.max(axis=1)
    exact = float(
        queries.pair_eubo(np.array(mi), np.array(mj), np.array(vi), np.array(vj), np.array(cov_ij))
    )
    # within 4 Monte Carlo standard errors
    assert exact == pytest.approx(best.mean(), abs=4 * best.std() / np.sqrt(len(best)) + 1e-12)


def test_eubo_bounds_symmetry_and_degenerate_pairs() -> None:
    rng = np.random.default_rng(4)
    mi, mj = rng.normal(size=50), rng.normal(size=50)
    vi, vj = rng.uniform(0, 3, size=50), rng.uniform(0, 3, size=50)
    cov = rng.uniform(-1, 1, size=50) * np.sqrt(vi * vj)
    value = queries.pair_eubo(mi, mj, vi, vj, cov)
    assert np.all(value >= np.maximum(mi, mj) - 1e-12)  # Jensen: E max ≥ max E
    np.testing.assert_allclose(value, queries.pair_eubo(mj, mi, vj, vi, cov), atol=1e-12)
    # perfectly correlated, equal variances: the difference is certain, EUBO = max of means
    np.testing.assert_allclose(
        queries.pair_eubo(mi, mj, vi, vi, vi), np.maximum(mi, mj), atol=1e-12
    )
    # more uncertainty about the difference, more expected utility of the better option
    grow = queries.pair_eubo(
        np.zeros(4), np.zeros(4), np.array([0.1, 0.5, 2.0, 8.0]), np.ones(4), np.zeros(4)
    )
    assert np.all(np.diff(grow) > 0)
    with pytest.raises(ValueError, match="finite"):
        queries.pair_eubo(
            np.array(np.nan), np.array(0.0), np.array(1.0), np.array(1.0), np.array(0.0)
        )


def test_best_eubo_pair_against_posterior_samples() -> None:
    """The chosen pair's EUBO equals the Monte Carlo mean of max(f_i, f_j) over samples of
    the Laplace posterior, and no candidate has a larger one."""
    n = 6
    x = np.linspace(0, 1, n)[:, None]
    fb = Feedback(n_points=n, preferred=np.array([1, 2, 3, 2]), other=np.array([0, 1, 2, 0]))
    fit = reward.fit_map(x, fb, Hyperparameters(signal_std=2.0, lengthscales=np.array([0.2])))
    candidates = [(1, 0), (3, 2), (5, 4), (3, 5), (4, 0)]
    pair, value = queries.best_eubo_pair(fit, candidates)
    rng = np.random.default_rng(9)
    f = rng.multivariate_normal(fit.f_map, fit.posterior_covariance(), size=400_000)
    mc = {c: float(np.maximum(f[:, c[0]], f[:, c[1]]).mean()) for c in candidates}
    assert value == pytest.approx(mc[pair], abs=0.01)
    assert value >= max(mc.values()) - 0.01
    assert queries.choose_pair(fit, candidates, "eubo") == (pair, value)
    assert queries.choose_pair(fit, candidates) == queries.most_informative_pair(fit, candidates)
    with pytest.raises(ValueError, match="criterion must be one of"):
        queries.choose_pair(fit, candidates, "thompson")
    with pytest.raises(ValueError, match="two different fitted trials"):
        queries.best_eubo_pair(fit, [(2, 2)])
