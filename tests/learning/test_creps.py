"""Contextual REPS (app/learning/creps.py): the dual, its constraints and the policy update."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import rel_entr
from scipy.stats import multivariate_normal

from app.learning import creps
from app.learning.creps import (
    DualSolution,
    LinearGaussianPolicy,
    apply_covariance_floor,
    creps_dual,
    update,
    value_features,
    weighted_linear_fit,
)

Array = np.ndarray


def _central_difference(x: Array, rewards: Array, features: Array, epsilon: float) -> Array:
    h = 1e-6
    grad = np.empty_like(x)
    for k in range(x.shape[0]):
        step = np.zeros_like(x)
        step[k] = h
        plus = creps_dual(x + step, rewards, features, epsilon)[0]
        minus = creps_dual(x - step, rewards, features, epsilon)[0]
        grad[k] = (plus - minus) / (2 * h)
    return grad


@pytest.mark.parametrize("n_context", [1, 2])
def test_dual_gradient_matches_central_differences(n_context: int) -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        contexts = rng.uniform(-1.0, 1.0, size=(40, n_context))
        features = value_features(contexts)
        rewards = rng.normal(size=40)
        x = np.concatenate([[rng.uniform(-1.0, 1.0)], rng.normal(size=features.shape[1])])
        _, grad = creps_dual(x, rewards, features, 0.5)
        fd = _central_difference(x, rewards, features, 0.5)
        assert np.linalg.norm(fd - grad) <= 1e-5 * np.linalg.norm(grad)


def test_value_features_are_one_s_and_products() -> None:
    s = np.array([[2.0, 3.0], [-1.0, 0.5]])
    expected = np.array([[1, 2, 3, 4, 6, 9], [1, -1, 0.5, 1, -0.5, 0.25]])
    np.testing.assert_allclose(value_features(s), expected)
    np.testing.assert_allclose(value_features(np.array([[3.0]])), [[1.0, 3.0, 9.0]])


def test_dual_is_finite_for_large_rewards_and_small_eta() -> None:
    rng = np.random.default_rng(1)
    features = value_features(rng.uniform(size=(50, 1)))
    rewards = 1e4 * rng.normal(size=50)
    value, grad = creps_dual(np.array([np.log(1e-3), 0.0, 0.0, 0.0]), rewards, features, 0.5)
    assert np.isfinite(value)
    assert np.all(np.isfinite(grad))


def _random_problem(rng: np.random.Generator, n: int) -> tuple[Array, Array, Array]:
    contexts = rng.uniform(0.0, 2.0, size=n)
    samples = rng.normal(size=(n, 2))
    rewards = 10.0 * rng.normal(size=n) + 3.0 * contexts**2 + 5.0
    return contexts, samples, rewards


@pytest.mark.parametrize("epsilon", [0.1, 0.5, 1.0])
def test_achieved_kl_is_epsilon_and_weights_are_a_distribution(epsilon: float) -> None:
    rng = np.random.default_rng(2)
    n = 200
    contexts, samples, rewards = _random_problem(rng, n)
    policy = LinearGaussianPolicy.initial([0.0, 0.0], [1.0, 1.0])
    result = update(policy, contexts, samples, rewards, epsilon=epsilon)
    assert result.success, result.reason
    d = result.weights
    assert np.all(d >= 0)
    assert d.sum() == pytest.approx(1.0, abs=1e-12)
    kl = float(np.sum(rel_entr(d, np.full(n, 1.0 / n))))
    assert result.kl == pytest.approx(kl, rel=1e-9)
    assert kl <= epsilon * (1 + 1e-3)
    # log N > ε, so the bound is active: the weights are not simply left uniform.
    assert kl >= epsilon * (1 - 1e-3)
    assert 1.0 <= result.ess <= n
    assert result.ess == pytest.approx(1.0 / np.sum(d**2))


def test_reported_eta_theta_reproduce_the_weights_on_raw_rewards() -> None:
    rng = np.random.default_rng(3)
    contexts, samples, rewards = _random_problem(rng, 150)
    result = update(
        LinearGaussianPolicy.initial([0.0, 0.0], [1.0, 1.0]),
        contexts,
        samples,
        rewards,
        epsilon=0.5,
    )
    psi = np.stack([np.ones_like(contexts), contexts, contexts**2], axis=1)
    logits = (rewards - psi @ result.theta) / result.eta
    expected = np.exp(logits - logits.max())
    np.testing.assert_allclose(result.weights, expected / expected.sum(), rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("n_context", [1, 2])
def test_weights_match_the_value_features_at_the_optimum(n_context: int) -> None:
    rng = np.random.default_rng(4)
    contexts = rng.uniform(0.0, 2.0, size=(300, n_context))
    # Rewards that depend on the context: without the constraint the weights would favour
    # large contexts and the weighted feature mean would drift from ψ̂.
    rewards = 4.0 * contexts.sum(axis=1) ** 2 + rng.normal(size=300)
    samples = rng.normal(size=(300, 1))
    policy = LinearGaussianPolicy.initial([0.0], [1.0], n_context=n_context)
    result = update(policy, contexts, samples, rewards, epsilon=0.5)
    assert result.success, result.reason
    psi = value_features(contexts)
    np.testing.assert_allclose(result.weights @ psi, psi.mean(axis=0), atol=1e-4)


def _quadratic_reward(s: Array, omega: Array) -> Array:
    return -((omega[:, 0] - (2.0 + 3.0 * s)) ** 2)


def test_repeated_updates_find_the_optimal_linear_policy() -> None:
    rng = np.random.default_rng(5)
    policy = LinearGaussianPolicy.initial([0.0], [2.0])
    for _ in range(30):
        s = rng.uniform(0.0, 1.0, size=500)
        omega = policy.sample(s, rng)
        result = update(policy, s, omega, _quadratic_reward(s, omega), epsilon=0.5, min_std=[0.05])
        assert result.success, result.reason
        policy = result.policy
    assert policy.a[0] == pytest.approx(2.0, abs=0.2)
    assert policy.K[0, 0] == pytest.approx(3.0, abs=0.2)


def test_repeated_updates_with_vector_context_and_parameters() -> None:
    rng = np.random.default_rng(6)
    gain = np.array([[1.0, -2.0], [0.5, 1.5]])
    offset = np.array([1.0, -1.0])
    policy = LinearGaussianPolicy.initial([0.0, 0.0], [2.0, 2.0], n_context=2)
    for _ in range(15):
        s = rng.uniform(0.0, 1.0, size=(200, 2))
        omega = policy.sample(s, rng)
        rewards = -np.sum((omega - (offset + s @ gain.T)) ** 2, axis=1)
        result = update(policy, s, omega, rewards, epsilon=0.5, min_std=[0.05, 0.05])
        assert result.success, result.reason
        policy = result.policy
    np.testing.assert_allclose(policy.a, offset, atol=0.3)
    np.testing.assert_allclose(policy.K, gain, atol=0.3)


def _collapsing_problem(n: int = 20) -> tuple[Array, Array, Array]:
    """Identical contexts and one outstanding reward: with ε > log N all weight goes there."""
    rng = np.random.default_rng(7)
    contexts = np.full(n, 0.3)
    samples = rng.normal(size=(n, 2))
    rewards = np.zeros(n)
    rewards[4] = 100.0
    return contexts, samples, rewards


def test_covariance_floor_holds_when_the_weights_collapse() -> None:
    contexts, samples, rewards = _collapsing_problem()
    policy = LinearGaussianPolicy.initial([0.0, 0.0], [1.0, 1.0])
    epsilon = 2 * np.log(contexts.shape[0])
    min_std = np.array([0.1, 0.3])

    bare = update(policy, contexts, samples, rewards, epsilon=epsilon)
    assert bare.success, bare.reason
    assert bare.ess == pytest.approx(1.0, abs=1e-6)
    assert np.max(np.linalg.eigvalsh(bare.policy.Sigma)) < 1e-6  # the floor is what saves it

    floored = update(policy, contexts, samples, rewards, epsilon=epsilon, min_std=min_std)
    assert floored.success, floored.reason
    Sigma = floored.policy.Sigma
    assert np.all(np.linalg.eigvalsh(Sigma) >= np.min(min_std) ** 2 * (1 - 1e-9))
    assert np.all(np.linalg.eigvalsh(Sigma - np.diag(min_std**2)) >= -1e-12)
    np.testing.assert_allclose(floored.policy.mean([0.3])[0], samples[4], atol=1e-4)


def test_covariance_floor_raises_small_and_keeps_large_covariances() -> None:
    rng = np.random.default_rng(8)
    min_std = np.array([0.2, 0.5, 1.0])
    for _ in range(5):
        A = rng.normal(size=(3, 3))
        small = 0.01 * A @ A.T
        raised = apply_covariance_floor(small, min_std)
        assert np.all(np.linalg.eigvalsh(raised - np.diag(min_std**2)) >= -1e-12)
        large = np.diag(4 * min_std**2) + 0.1 * A @ A.T
        np.testing.assert_allclose(apply_covariance_floor(large, min_std), large, atol=1e-12)


def test_weighted_linear_fit_recovers_an_exact_linear_map() -> None:
    rng = np.random.default_rng(9)
    contexts = rng.uniform(size=(50, 2))
    a = np.array([1.0, -2.0, 0.5])
    K = rng.normal(size=(3, 2))
    samples = a + contexts @ K.T
    weights = rng.uniform(size=50)
    a_fit, K_fit = weighted_linear_fit(contexts, samples, weights / weights.sum(), ridge=1e-10)
    np.testing.assert_allclose(a_fit, a, atol=1e-6)
    np.testing.assert_allclose(K_fit, K, atol=1e-6)


def test_samples_with_a_box_lie_in_the_box() -> None:
    rng = np.random.default_rng(10)
    policy = LinearGaussianPolicy(
        a=np.array([0.0, 1.0]),
        K=np.array([[1.0], [-1.0]]),
        Sigma=np.array([[1.0, 0.3], [0.3, 2.0]]),
    )
    low, high = np.array([-0.5, 0.0]), np.array([1.0, 1.5])
    omega = policy.sample(rng.uniform(size=2000), rng, low=low, high=high)
    assert omega.shape == (2000, 2)
    assert np.all(omega >= low)
    assert np.all(omega <= high)
    assert np.any(omega == low) and np.any(omega == high)  # the box was really binding


def test_samples_follow_the_policy_and_log_density_is_gaussian() -> None:
    rng = np.random.default_rng(11)
    Sigma = np.array([[1.0, 0.3], [0.3, 2.0]])
    policy = LinearGaussianPolicy(a=np.array([0.5, 1.0]), K=np.array([[1.0], [-1.0]]), Sigma=Sigma)
    s = np.full(20000, 0.7)
    omega = policy.sample(s, rng)
    np.testing.assert_allclose(omega.mean(axis=0), [1.2, 0.3], atol=0.05)
    np.testing.assert_allclose(np.cov(omega.T), Sigma, atol=0.08)
    expected = multivariate_normal(mean=[1.2, 0.3], cov=Sigma).logpdf(omega[:5])
    np.testing.assert_allclose(policy.log_density(s[:5], omega[:5]), expected, rtol=1e-10)


def test_mean_accepts_flat_and_column_contexts() -> None:
    policy = LinearGaussianPolicy(
        a=np.array([1.0, 2.0]), K=np.array([[3.0], [4.0]]), Sigma=np.eye(2)
    )
    s = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(policy.mean(s), policy.mean(s[:, None]))
    np.testing.assert_allclose(policy.mean(s)[2], [4.0, 6.0])
    initial = LinearGaussianPolicy.initial([1.0, 2.0], [0.1, 3.0], n_context=2)
    np.testing.assert_allclose(initial.K, np.zeros((2, 2)))
    np.testing.assert_allclose(initial.Sigma, np.diag([0.01, 9.0]))
    np.testing.assert_allclose(initial.mean(np.ones((4, 2))), np.tile([1.0, 2.0], (4, 1)))


def _valid_inputs() -> tuple[Array, Array, Array]:
    rng = np.random.default_rng(12)
    return rng.uniform(size=10), rng.normal(size=(10, 2)), rng.normal(size=10)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("nan_reward", "rewards contain NaN or inf"),
        ("inf_reward", "rewards contain NaN or inf"),
        ("inf_sample", "samples contain NaN or inf"),
        ("nan_sample", "samples contain NaN or inf"),
        ("short_rewards", "mismatched lengths"),
        ("short_contexts", "mismatched lengths"),
        ("one_sample", "need at least 2 samples"),
        ("zero_epsilon", "epsilon must be > 0"),
        ("negative_epsilon", "epsilon must be > 0"),
    ],
)
def test_bad_input_raises_a_clear_value_error(change: str, message: str) -> None:
    contexts, samples, rewards = _valid_inputs()
    epsilon = 0.5
    if change == "nan_reward":
        rewards[3] = np.nan
    elif change == "inf_reward":
        rewards[0] = np.inf
    elif change == "inf_sample":
        samples[2, 1] = -np.inf
    elif change == "nan_sample":
        samples[5, 0] = np.nan
    elif change == "short_rewards":
        rewards = rewards[:-1]
    elif change == "short_contexts":
        contexts = contexts[:-2]
    elif change == "one_sample":
        contexts, samples, rewards = contexts[:1], samples[:1], rewards[:1]
    elif change == "zero_epsilon":
        epsilon = 0.0
    elif change == "negative_epsilon":
        epsilon = -1.0
    policy = LinearGaussianPolicy.initial([0.0, 0.0], [1.0, 1.0])
    with pytest.raises(ValueError, match=message):
        update(policy, contexts, samples, rewards, epsilon=epsilon)


def test_a_failed_dual_keeps_the_old_policy(monkeypatch: pytest.MonkeyPatch) -> None:
    contexts, samples, rewards = _valid_inputs()
    policy = LinearGaussianPolicy.initial([0.0, 0.0], [1.0, 1.0])

    def failing(rewards: Array, features: Array, epsilon: float) -> DualSolution:
        return DualSolution(1.0, np.zeros(features.shape[1]), False, "ABNORMAL")

    monkeypatch.setattr(creps, "solve_dual", failing)
    result = update(policy, contexts, samples, rewards)
    assert not result.success
    assert result.policy is policy
    assert "optimiser failed" in result.reason

    def nan_dual(rewards: Array, features: Array, epsilon: float) -> DualSolution:
        return DualSolution(float("nan"), np.zeros(features.shape[1]), True, "")

    monkeypatch.setattr(creps, "solve_dual", nan_dual)
    result = update(policy, contexts, samples, rewards)
    assert not result.success
    assert result.policy is policy
    assert "non-finite weights" in result.reason
