"""The latent-reward GP: derivatives, the MAP, the Laplace evidence, and bad input."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
from scipy import sparse

from app.learning import kernels, reward
from app.learning.reward import Feedback, Hyperparameters
from app.learning.reward.laplace import _predict_map
from app.learning.reward.likelihood import _Terms

RNG = np.random.default_rng(7)


def _hyp(d: int, **kw: float) -> Hyperparameters:
    return Hyperparameters(signal_std=kw.pop("signal_std", 2.0), lengthscales=np.full(d, 0.4), **kw)


def _mixed_feedback(n: int, rng: np.random.Generator) -> Feedback:
    pairs = rng.choice(n, size=(12, 2), replace=True)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    ties = np.array([[0, 1], [2, 3]])
    scored = rng.choice(n, size=5, replace=False)
    return Feedback(
        n_points=n,
        preferred=pairs[:6, 0],
        other=pairs[:6, 1],
        tie_a=ties[:, 0],
        tie_b=ties[:, 1],
        score_index=scored,
        score_value=rng.uniform(1, 10, size=5),
    )


def _terms_of(kind: int, n: int, lo: float = -np.inf, hi: float = np.inf) -> _Terms:
    return _Terms(
        c=sparse.csr_matrix(np.eye(n)),
        kind=np.full(n, kind),
        target=np.full(n, 4.0),
        lo=np.full(n, lo),
        hi=np.full(n, hi),
    )


@pytest.mark.parametrize(
    "kind, lo, hi",
    [
        (reward.PREF, -np.inf, np.inf),
        (reward.TIE, -np.inf, np.inf),
        (reward.SCORE, -np.inf, np.inf),
        (reward.ORDINAL, 4.5, 5.5),
        (reward.ORDINAL, -np.inf, 1.5),
        (reward.ORDINAL, 9.5, np.inf),
    ],
)
def test_term_derivatives_match_finite_differences(kind: int, lo: float, hi: float) -> None:
    hyp = _hyp(1, preference_noise_std=0.7, score_noise_std=0.8, tie_margin=0.6)
    u = np.array([-30.0, -6.0, -1.3, -0.2, 0.0, 0.4, 2.5, 7.0, 25.0])
    terms = _terms_of(kind, len(u), lo, hi)
    ell, d1, d2 = reward.term_log_likelihoods(u, terms, hyp)
    h = 1e-5
    ell_p, d1_p, _ = reward.term_log_likelihoods(u + h, terms, hyp)
    ell_m, d1_m, _ = reward.term_log_likelihoods(u - h, terms, hyp)
    assert np.all(np.isfinite(ell))
    if kind != reward.SCORE:  # log-probabilities of an answer
        assert np.all(ell <= 0.0)
    np.testing.assert_allclose(d1, (ell_p - ell_m) / (2 * h), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(d2, (d1_p - d1_m) / (2 * h), rtol=1e-4, atol=1e-6)
    assert np.all(d2 <= 1e-12)  # every term is log-concave: the MAP problem is convex


def test_tie_likelihood_is_a_probability_band() -> None:
    hyp = _hyp(1, preference_noise_std=1.0, tie_margin=0.5)
    d = np.linspace(-4, 4, 81)
    terms = _terms_of(reward.TIE, len(d))
    ell, _, _ = reward.term_log_likelihoods(d, terms, hyp)
    p = np.exp(ell)
    assert np.all((p > 0) & (p < 1))
    assert np.argmax(p) == len(d) // 2  # most likely "equal" when the rewards are equal
    np.testing.assert_allclose(p, p[::-1], rtol=1e-10)  # symmetric in the difference
    from scipy.stats import norm

    s = np.sqrt(2.0)
    assert p[len(d) // 2] == pytest.approx(norm.cdf(0.5 / s) - norm.cdf(-0.5 / s))


def test_objective_gradient_matches_finite_differences() -> None:
    n, dim = 9, 3
    x = RNG.uniform(size=(n, dim))
    fb = _mixed_feedback(n, RNG)
    hyp = _hyp(dim)
    f = RNG.normal(size=n)
    grad = reward.objective_gradient(f, x, fb, hyp)
    h = 1e-6
    numeric = np.array(
        [
            (
                reward.objective_value(f + h * e, x, fb, hyp)
                - reward.objective_value(f - h * e, x, fb, hyp)
            )
            / (2 * h)
            for e in np.eye(n)
        ]
    )
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6)


def test_map_is_the_unique_optimum_from_any_start() -> None:
    n, dim = 12, 2
    x = RNG.uniform(size=(n, dim))
    fb = _mixed_feedback(n, RNG)
    hyp = _hyp(dim)
    fits = [
        reward.fit_map(x, fb, hyp, f0=start, tol=1e-10)
        for start in (None, RNG.normal(scale=5, size=n), np.full(n, 8.0))
    ]
    for fit in fits[1:]:
        np.testing.assert_allclose(fit.f_map, fits[0].f_map, atol=1e-6)
    assert np.max(np.abs(reward.objective_gradient(fits[0].f_map, x, fb, hyp))) < 1e-5


def test_scores_only_gives_exact_gp_regression_and_evidence() -> None:
    """With Gaussian scores only, the Laplace approximation is exact (Rasmussen & Williams
    eqs. 2.25-2.26 and 2.30)."""
    n, dim = 10, 2
    x = RNG.uniform(size=(n, dim))
    y = RNG.uniform(1, 10, size=n)
    hyp = _hyp(dim, score_noise_std=0.7)
    fb = Feedback(n_points=n, score_index=np.arange(n), score_value=y)
    fit = reward.fit_map(x, fb, hyp, tol=1e-12)
    k = reward.prior_covariance(x, hyp)
    ky = k + hyp.score_noise_std**2 * np.eye(n)
    np.testing.assert_allclose(fit.f_map, k @ np.linalg.solve(ky, y), atol=1e-8)
    _, logdet = np.linalg.slogdet(ky)
    exact = -0.5 * y @ np.linalg.solve(ky, y) - 0.5 * logdet - 0.5 * n * np.log(2 * np.pi)
    assert fit.log_evidence == pytest.approx(exact, rel=1e-9)
    x_new = RNG.uniform(size=(4, dim))
    k_star = kernels.se_ard(x, x_new, hyp.signal_std, hyp.lengthscales)
    mean, var = fit.predict(x_new)
    np.testing.assert_allclose(mean, k_star.T @ np.linalg.solve(ky, y), atol=1e-8)
    np.testing.assert_allclose(
        var, hyp.signal_std**2 - np.sum(k_star * np.linalg.solve(ky, k_star), axis=0), atol=1e-8
    )


def test_preferences_order_the_map_and_shrink_the_variance() -> None:
    n = 6
    x = np.linspace(0, 1, n)[:, None]
    chain = Feedback(n_points=n, preferred=np.arange(1, n), other=np.arange(0, n - 1))
    hyp = _hyp(1)
    fit = reward.fit_map(x, chain, hyp)
    assert np.all(np.diff(fit.f_map) > 0)  # each later point was preferred to the one before
    _, var = fit.predict(x)
    assert np.all(var < hyp.signal_std**2)
    assert np.all(var >= 0)


def test_a_tie_pulls_two_rewards_together() -> None:
    n = 4
    x = np.linspace(0, 1, n)[:, None]
    hyp = _hyp(1)
    base = dict(n_points=n, preferred=np.array([1, 2, 3]), other=np.array([0, 1, 2]))
    without = reward.fit_map(x, Feedback(**base), hyp)
    with_tie = reward.fit_map(x, Feedback(**base, tie_a=np.array([3]), tie_b=np.array([0])), hyp)
    gap = lambda fit: fit.f_map[3] - fit.f_map[0]  # noqa: E731
    assert gap(with_tie) < gap(without)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(preferred=np.array([0]), other=np.array([7])), "refers to trial 7"),
        (dict(preferred=np.array([2]), other=np.array([2])), "compares trial 2 with itself"),
        (
            dict(score_index=np.array([1]), score_value=np.array([11.0])),
            r"scores must lie in \[1, 10\]",
        ),
        (dict(score_index=np.array([1]), score_value=np.array([np.nan])), "scores must be finite"),
        (dict(tie_a=np.array([0, 1]), tie_b=np.array([2])), "differ in length"),
    ],
)
def test_bad_feedback_is_refused_by_name(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Feedback(n_points=5, **kwargs)


def test_non_finite_inputs_and_hyperparameters_are_refused() -> None:
    fb = Feedback(n_points=2, preferred=np.array([0]), other=np.array([1]))
    with pytest.raises(ValueError, match="inputs must be finite"):
        reward.fit_map(np.array([[0.0], [np.inf]]), fb, _hyp(1))
    with pytest.raises(ValueError, match="signal_std must be positive"):
        Hyperparameters(signal_std=-1.0, lengthscales=np.ones(1))
    for bad in (np.nan, np.inf, 0.0):
        with pytest.raises(ValueError, match="jitter must be positive and finite"):
            Hyperparameters(signal_std=1.0, lengthscales=np.ones(1), jitter=bad)
    with pytest.raises(ValueError, match="rater_offset_std must be positive and finite"):
        Hyperparameters(signal_std=1.0, lengthscales=np.ones(1), rater_offset_std=np.inf)
    fit = reward.fit_map(np.array([[0.0], [1.0]]), fb, _hyp(1))
    with pytest.raises(ValueError, match="x_new must be finite"):
        fit.predict(np.array([[0.5], [np.nan]]))
    with pytest.raises(ValueError, match="x_new must have 1 columns"):
        fit.predict(np.zeros((3, 2)))


def _assert_evidence_gradient(
    x: np.ndarray, fb: Feedback, signal_std: float, lengthscales: list[float], **likelihood: object
) -> None:
    """The analytic ∂ log Z / ∂(log σ_f, log ℓ) against central differences of refits."""

    def hyp_at(theta: np.ndarray) -> Hyperparameters:
        return Hyperparameters(
            signal_std=float(np.exp(theta[0])), lengthscales=np.exp(theta[1:]), **likelihood
        )

    theta = np.log([signal_std, *lengthscales])
    analytic = reward.log_evidence_gradient(x, fb, hyp_at(theta))
    step = 1e-5
    numeric = np.array(
        [
            (
                reward.fit_map(x, fb, hyp_at(theta + step * e), tol=1e-12).log_evidence
                - reward.fit_map(x, fb, hyp_at(theta - step * e), tol=1e-12).log_evidence
            )
            / (2 * step)
            for e in np.eye(len(theta))
        ]
    )
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


def test_evidence_gradient_matches_finite_differences() -> None:
    x = RNG.uniform(size=(10, 2))
    _assert_evidence_gradient(
        x, _mixed_feedback(10, RNG), 1.7, [0.3, 0.8], preference_noise_std=0.8, score_noise_std=1.2
    )


def test_hyperparameter_fit_does_not_lose_evidence_and_finds_the_relevant_input() -> None:
    """Scores that depend on input 0 only: the fitted lengthscale of input 1 grows."""
    rng = np.random.default_rng(3)
    n = 30
    x = rng.uniform(size=(n, 2))
    y = np.clip(5.5 + 4.0 * np.sin(3.0 * x[:, 0]) - 2.0, 1, 10)
    fb = Feedback(n_points=n, score_index=np.arange(n), score_value=y)
    start = Hyperparameters(signal_std=2.0, lengthscales=np.array([0.5, 0.5]), score_noise_std=0.5)
    result = reward.fit_hyperparameters(x, fb, start, rng=rng, restarts=2)
    assert result.log_evidence >= reward.fit_map(x, fb, start).log_evidence - 1e-9
    assert result.hyp.lengthscales[1] > 3 * result.hyp.lengthscales[0]


def test_lengthscale_prior_fit_is_the_optimum_of_evidence_plus_prior() -> None:
    """Noisy scores of a function of input 0 only. With a log-normal prior on the
    lengthscales, the fit must (a) be a stationary point of log Z + log p(ℓ), checked with
    the separately tested evidence gradient plus the prior's (so a wrong prior gradient in
    the optimiser shows), (b) end with an objective no lower than the evidence-only
    optimum has under it, and so (c) closer to the prior's median in sum, at some cost in
    evidence."""
    rng = np.random.default_rng(5)
    n = 25
    x = rng.uniform(size=(n, 3))
    y = np.clip(5.5 + 1.5 * x[:, 0] + rng.normal(0.0, 1.0, n), 1, 10)
    fb = Feedback(n_points=n, score_index=np.arange(n), score_value=y)
    start = Hyperparameters(signal_std=2.0, lengthscales=np.full(3, 0.5))
    prior = (4.0, 0.5)

    def objective(hyp: Hyperparameters) -> float:
        log_prior = (
            -0.5 * np.sum((np.log(hyp.lengthscales) - np.log(prior[0])) ** 2) / prior[1] ** 2
        )
        return reward.fit_map(x, fb, hyp).log_evidence + float(log_prior)

    plain = reward.fit_hyperparameters(x, fb, start, rng=np.random.default_rng(0), restarts=2)
    with_prior = reward.fit_hyperparameters(
        x, fb, start, rng=np.random.default_rng(0), restarts=2, lengthscale_prior=prior
    )
    evidence_gradient = reward.log_evidence_gradient(x, fb, with_prior.hyp)
    log_ls = np.log(with_prior.hyp.lengthscales)
    total = evidence_gradient.copy()
    total[1:] -= (log_ls - np.log(prior[0])) / prior[1] ** 2
    assert np.all(np.log(with_prior.hyp.lengthscales) < np.log(50.0) - 0.1)  # interior
    assert np.max(np.abs(evidence_gradient[2:])) > 0.1  # the prior is what holds them
    np.testing.assert_allclose(total, 0.0, atol=1e-2)
    assert objective(with_prior.hyp) >= objective(plain.hyp) - 1e-6
    assert plain.log_evidence >= with_prior.log_evidence - 1e-6  # the prior costs evidence

    # (b) and the evidence's ordering imply log p(ℓ_prior) >= log p(ℓ_plain): closer in sum
    def squared_log_distance(hyp: Hyperparameters) -> float:
        return float(np.sum((np.log(hyp.lengthscales) - np.log(prior[0])) ** 2))

    assert squared_log_distance(with_prior.hyp) <= squared_log_distance(plain.hyp) + 1e-6
    # the reported fit is the one at the returned hyperparameters
    assert with_prior.fit.log_evidence == pytest.approx(
        reward.fit_map(x, fb, with_prior.hyp).log_evidence, abs=1e-6
    )
    for bad in [(0.0, 1.0), (2.0, -1.0), (np.nan, 1.0)]:
        with pytest.raises(ValueError, match="lengthscale_prior"):
            reward.fit_hyperparameters(x, fb, start, rng=rng, lengthscale_prior=bad)


def test_ordinal_probabilities_of_the_ten_levels_sum_to_one() -> None:
    hyp = _hyp(1, score_model="ordinal", score_noise_std=0.9)
    f = np.array([-40.0, -2.0, 0.3, 3.7, 5.5, 8.9, 14.0, 60.0])
    edges = np.concatenate([[-np.inf], hyp.cutpoints, [np.inf]])
    total = np.zeros_like(f)
    for level in range(1, 11):
        log_p, _, _ = reward.interval_log_prob(
            f, edges[level - 1], edges[level], hyp.score_noise_std
        )
        total += np.exp(log_p)
    np.testing.assert_allclose(total, 1.0, atol=1e-12)


def test_ordinal_scores_order_the_map_like_the_scores() -> None:
    n = 8
    x = np.linspace(0, 1, n)[:, None]
    y = np.array([2, 3, 3, 5, 6, 8, 9, 10], dtype=float)
    fb = Feedback(n_points=n, score_index=np.arange(n), score_value=y)
    fit = reward.fit_map(x, fb, _hyp(1, signal_std=4.0, score_model="ordinal"))
    assert np.all(np.diff(fit.f_map) >= -1e-9)
    assert fit.f_map[-1] > 9.5 - 1.0 and fit.f_map[0] < 2.5 + 1.0


def test_rater_offsets_absorb_a_raters_habit() -> None:
    """Rater 1 scores every trial 2 points above rater 0: the offsets take the difference."""
    rng = np.random.default_rng(11)
    n = 12
    x = rng.uniform(size=(n, 1))
    truth = 4.0 + 3.0 * np.sin(4.0 * x[:, 0])
    idx = np.concatenate([np.arange(n), np.arange(n)])
    raters = np.concatenate([np.zeros(n, dtype=np.int64), np.ones(n, dtype=np.int64)])
    values = np.clip(np.concatenate([truth, truth + 2.0]), 1, 10)
    fb = Feedback(n_points=n, score_index=idx, score_value=values, score_rater=raters)
    hyp = _hyp(1, signal_std=5.0, score_noise_std=0.3, rater_offset_std=2.0)
    fit = reward.fit_map(x, fb, hyp)
    offsets = fit.f_map[n:]
    assert offsets[1] - offsets[0] == pytest.approx(2.0, abs=0.15)
    mean, _ = fit.predict(x)
    # prediction sees f, not o (up to the jitter on the diagonal of K, 1e-4 · α)
    np.testing.assert_allclose(mean, fit.f_map[:n], atol=1e-3)
    assert np.ptp(mean + offsets[0] - truth) < 0.5  # f tracks the truth up to one shift


def test_evidence_gradient_with_ordinal_scores_and_rater_offsets() -> None:
    n, dim = 9, 2
    x = RNG.uniform(size=(n, dim))
    base = _mixed_feedback(n, RNG)
    fb = Feedback(
        n_points=n,
        preferred=base.preferred,
        other=base.other,
        tie_a=base.tie_a,
        tie_b=base.tie_b,
        score_index=base.score_index,
        score_value=np.rint(base.score_value),
        score_rater=np.array([0, 1, 1, 2, 0]),
    )
    _assert_evidence_gradient(
        x,
        fb,
        2.2,
        [0.5, 0.3],
        preference_noise_std=0.9,
        score_noise_std=0.8,
        score_model="ordinal",
        rater_offset_std=1.5,
    )


# --- learned likelihood parameters: cutpoints, σ_p, σ_a --------------------------------


@pytest.mark.parametrize(
    "lo, hi", [(0.0, np.inf), (-0.6, 0.6), (4.5, 5.5), (-np.inf, 1.5), (9.5, np.inf)]
)
def test_interval_partials_match_finite_differences(lo: float, hi: float) -> None:
    """ℓ''' and ∂(ℓ, ℓ', ℓ'')/∂(lo, hi, log s) of log(Φ((hi − u)/s) − Φ((lo − u)/s))."""
    s = 0.8
    u = np.array([-12.0, -3.0, -0.7, 0.0, 0.4, 1.9, 5.0, 6.3, 14.0])

    def derivs(uu: np.ndarray, lo_: float, hi_: float, s_: float) -> np.ndarray:
        return np.array(reward.interval_log_prob(uu, lo_, hi_, s_))

    p = reward.interval_partials(u, lo, hi, s)
    # ℓ'' itself loses ~1e-11 to cancellation far outside the interval: a five-point
    # stencil with a wider step (truncation O(h⁴)) keeps the reference clean.
    h = 1e-3

    def stencil(at: Callable[[float], np.ndarray]) -> np.ndarray:
        return (-at(2 * h) + 8 * at(h) - 8 * at(-h) + at(-2 * h)) / (12 * h)

    np.testing.assert_allclose(
        p.d3, stencil(lambda e: derivs(u + e, lo, hi, s)[2]), rtol=1e-5, atol=1e-7
    )
    cases = [("log_s", lambda e: derivs(u, lo, hi, s * np.exp(e)))]
    if np.isfinite(lo):
        cases.append(("lo", lambda e: derivs(u, lo + e, hi, s)))
    if np.isfinite(hi):
        cases.append(("hi", lambda e: derivs(u, lo, hi + e, s)))
    for name, at in cases:
        numeric = stencil(at)
        analytic = [getattr(p, name), getattr(p, name + "1"), getattr(p, name + "2")]
        for k in range(3):
            np.testing.assert_allclose(
                analytic[k], numeric[k], rtol=1e-5, atol=1e-7, err_msg=f"{name}, derivative {k}"
            )


def test_cutpoint_parametrisation_is_ordered_and_invertible() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        beta = rng.normal(scale=3.0, size=9)
        cuts = reward.cutpoints_from_params(beta)
        assert np.all(np.diff(cuts) > 0)
        np.testing.assert_allclose(reward.cutpoint_params(cuts), beta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(
        reward.cutpoints_from_params(reward.cutpoint_params(reward.DEFAULT_CUTPOINTS)),
        reward.DEFAULT_CUTPOINTS,
    )
    with pytest.raises(ValueError, match="9 increasing values"):
        reward.cutpoint_params(np.r_[1.0, 1.0, np.arange(7.0) + 3])
    with pytest.raises(ValueError, match="cutpoints must be 9 increasing values"):
        Hyperparameters(
            signal_std=1.0, lengthscales=np.ones(1), cutpoints=np.r_[np.arange(8.0), np.inf]
        )


def test_ordinal_probabilities_sum_to_one_for_any_ordered_cutpoints() -> None:
    rng = np.random.default_rng(8)
    f = np.linspace(-30, 40, 57)
    for _ in range(5):
        cuts = reward.cutpoints_from_params(rng.normal(scale=1.5, size=9))
        sd = float(rng.uniform(0.05, 3.0))
        edges = np.concatenate([[-np.inf], cuts, [np.inf]])
        probs = np.array(
            [
                np.exp(reward.interval_log_prob(f, edges[k - 1], edges[k], sd)[0])
                for k in range(1, 11)
            ]
        )
        assert np.all(probs >= 0)
        np.testing.assert_allclose(probs.sum(axis=0), 1.0, atol=1e-12)


def _hyp_from_theta(
    theta: np.ndarray,
    dim: int,
    base: Hyperparameters,
    *,
    cutpoints: bool,
    preference_noise: bool,
    score_noise: bool,
) -> Hyperparameters:
    rest = list(theta[1 + dim :])
    kw: dict = {"signal_std": float(np.exp(theta[0])), "lengthscales": np.exp(theta[1 : 1 + dim])}
    if cutpoints:
        kw["cutpoints"] = reward.cutpoints_from_params(np.array(rest[:9]))
        rest = rest[9:]
    if preference_noise:
        kw["preference_noise_std"] = float(np.exp(rest.pop(0)))
    if score_noise:
        kw["score_noise_std"] = float(np.exp(rest.pop(0)))
    from dataclasses import replace

    return replace(base, **kw)


@pytest.mark.parametrize(
    "model, cutpoints, preference_noise, score_noise, offsets",
    [
        ("ordinal", True, False, False, None),
        ("ordinal", True, True, True, 1.5),
        ("ordinal", False, True, True, None),
        ("gaussian", False, True, True, None),
        ("gaussian", False, False, True, 2.0),
    ],
)
def test_evidence_gradient_in_likelihood_parameters_matches_finite_differences(
    model: str, cutpoints: bool, preference_noise: bool, score_noise: bool, offsets: float | None
) -> None:
    rng = np.random.default_rng(21)
    n, dim = 11, 2
    x = rng.uniform(size=(n, dim))
    base = _mixed_feedback(n, rng)
    values = np.array([2.0, 4.0, 5.0, 7.0, 10.0])  # levels at both open ends
    fb = Feedback(
        n_points=n,
        preferred=base.preferred,
        other=base.other,
        tie_a=base.tie_a,
        tie_b=base.tie_b,
        score_index=base.score_index,
        score_value=values,
        score_rater=np.array([0, 1, 0, 1, 0]),
    )
    cuts = reward.cutpoints_from_params(np.r_[1.2, np.log(rng.uniform(0.4, 1.6, size=8))])
    hyp = Hyperparameters(
        signal_std=2.5,
        lengthscales=np.array([0.5, 0.3]),
        preference_noise_std=0.9,
        score_noise_std=0.8,
        tie_margin=0.5,
        score_model=model,
        cutpoints=cuts,
        rater_offset_std=offsets,
    )
    flags = dict(cutpoints=cutpoints, preference_noise=preference_noise, score_noise=score_noise)
    theta = np.concatenate(
        [
            [np.log(hyp.signal_std)],
            np.log(hyp.lengthscales),
            reward.cutpoint_params(cuts) if cutpoints else [],
            [np.log(hyp.preference_noise_std)] if preference_noise else [],
            [np.log(hyp.score_noise_std)] if score_noise else [],
        ]
    )
    analytic = reward.log_evidence_gradient(
        x,
        fb,
        reward.fit_map(x, fb, hyp, tol=1e-12).hyp,
        reward.fit_map(x, fb, hyp, tol=1e-12),
        **flags,
    )
    assert analytic.shape == theta.shape
    step = 1e-5

    def evidence(t: np.ndarray) -> float:
        h = _hyp_from_theta(t, dim, hyp, **flags)
        return reward.fit_map(x, fb, h, tol=1e-12).log_evidence

    numeric = np.array(
        [
            (evidence(theta + step * e) - evidence(theta - step * e)) / (2 * step)
            for e in np.eye(len(theta))
        ]
    )
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


def test_learned_cutpoints_stay_ordered_and_gain_evidence() -> None:
    """Scores from a latent reward through uneven cutpoints (the top levels crowded, as
    people's ratings are): learning the cutpoints finds more evidence than the fixed ones,
    and they stay ordered."""
    rng = np.random.default_rng(4)
    n = 40
    x = rng.uniform(size=(n, 2))
    latent = 2.0 + 7.0 * x[:, 0] ** 2
    true_cuts = np.array([1.5, 2.5, 3.5, 4.5, 5.5, 6.0, 6.5, 7.0, 7.5])
    noisy = latent + rng.normal(0, 0.3, size=n)
    levels = 1 + np.searchsorted(true_cuts, noisy)
    fb = Feedback(
        n_points=n,
        score_index=np.arange(n),
        score_value=levels.astype(float),
        preferred=np.arange(1, 20),
        other=np.arange(0, 19),
    )
    start = Hyperparameters(
        signal_std=3.0,
        lengthscales=np.array([0.5, 0.5]),
        score_model="ordinal",
        score_noise_std=0.5,
        rater_offset_std=5.0,
    )
    fixed = reward.fit_hyperparameters(x, fb, start, rng=np.random.default_rng(0), restarts=0)
    learned = reward.fit_hyperparameters(
        x, fb, start, rng=np.random.default_rng(0), restarts=0, learn_cutpoints=True
    )
    assert np.all(np.diff(learned.hyp.cutpoints) > 0)
    assert learned.log_evidence > fixed.log_evidence
    assert learned.log_evidence == pytest.approx(learned.fit.log_evidence)
    # the fit returned is the MAP at the returned hyperparameters
    refit = reward.fit_map(x, fb, learned.hyp, tol=1e-10)
    np.testing.assert_allclose(learned.fit.f_map, refit.f_map, atol=1e-4)


def test_learning_cutpoints_needs_the_ordinal_model_and_f0_must_fit() -> None:
    x = np.array([[0.0], [1.0]])
    fb = Feedback(n_points=2, preferred=np.array([1]), other=np.array([0]))
    hyp = Hyperparameters(signal_std=1.0, lengthscales=np.array([0.5]))
    with pytest.raises(ValueError, match="learn_cutpoints needs score_model 'ordinal'"):
        reward.fit_hyperparameters(x, fb, hyp, rng=np.random.default_rng(0), learn_cutpoints=True)
    with pytest.raises(ValueError, match="f0 must hold 2 finite values"):
        reward.fit_map(x, fb, hyp, f0=np.array([0.0, np.nan]))


def test_factored_prediction_matches_the_direct_formulas() -> None:
    """Preferences only (W singular): mean, variance and posterior covariance from the
    Cholesky factors equal k*ᵀα, k** − k*ᵀ(I + WK)⁻¹Wk* and (I + KW)⁻¹K."""
    rng = np.random.default_rng(12)
    n = 15
    x = rng.uniform(size=(n, 2))
    fb = Feedback(n_points=n, preferred=np.arange(1, n), other=np.arange(0, n - 1))
    fit = reward.fit_map(x, fb, _hyp(2, signal_std=1.5))
    x_new = rng.uniform(size=(6, 2))
    k_star = kernels.se_ard(x, x_new, 1.5, np.full(2, 0.4))
    mean, var = fit.predict(x_new)
    direct = np.linalg.solve(np.eye(n) + fit.w @ fit.k, fit.w @ k_star)
    np.testing.assert_allclose(mean, k_star.T @ fit.alpha, atol=1e-10)
    np.testing.assert_allclose(var, 1.5**2 - np.sum(k_star * direct, axis=0), atol=1e-9)
    np.testing.assert_allclose(
        fit.posterior_covariance(), np.linalg.solve(np.eye(n) + fit.k @ fit.w, fit.k), atol=1e-9
    )


def test_a_gap_prior_keeps_the_cutpoints_of_unused_levels_off_their_bounds() -> None:
    """Only levels 4-9 used: on the evidence alone the gaps below 4 and above 9 have nothing
    to hold them; the prior on log gaps (type-II MAP) keeps every gap inside its bounds."""
    rng = np.random.default_rng(6)
    n = 30
    x = rng.uniform(size=(n, 1))
    levels = np.clip(np.rint(4 + 5 * x[:, 0] + rng.normal(0, 0.4, n)), 4, 9)
    fb = Feedback(n_points=n, score_index=np.arange(n), score_value=levels)
    start = Hyperparameters(
        signal_std=3.0, lengthscales=np.array([0.5]), score_model="ordinal", rater_offset_std=5.0
    )
    low, high = reward.LOG_BOUNDS_CUTPOINT_GAP
    fitted = reward.fit_hyperparameters(
        x,
        fb,
        start,
        rng=np.random.default_rng(0),
        restarts=0,
        learn_cutpoints=True,
        cutpoint_gap_prior_std=1.0,
    )
    gaps = np.log(np.diff(fitted.hyp.cutpoints))
    assert np.all(gaps > low + 0.5) and np.all(gaps < high - 0.5)
    assert np.all(np.diff(fitted.hyp.cutpoints) > 0)
    with pytest.raises(ValueError, match="cutpoint_gap_prior_std must be positive"):
        reward.fit_hyperparameters(
            x,
            fb,
            start,
            rng=np.random.default_rng(0),
            learn_cutpoints=True,
            cutpoint_gap_prior_std=0.0,
        )


def test_map_predictor_is_first_order_in_the_kernel_parameters() -> None:
    """The warm start f̂ + (I + KW)⁻¹ K_Δ Cᵀℓ' misses the refitted MAP by O(‖Δθ‖²)."""
    from dataclasses import replace

    rng = np.random.default_rng(1)
    n = 20
    x = rng.uniform(size=(n, 2))
    fb = Feedback(
        n_points=n,
        preferred=np.arange(1, n),
        other=np.arange(0, n - 1),
        score_index=np.arange(0, n, 3),
        score_value=rng.uniform(1, 10, size=7),
    )
    hyp = Hyperparameters(signal_std=2.0, lengthscales=np.array([0.4, 0.7]))
    fit = reward.fit_map(x, fb, hyp, tol=1e-12)
    misses = []
    for size in (1e-2, 1e-3):
        step = np.array([0.5, -1.0, 0.7]) * size
        moved = replace(
            hyp, signal_std=2.0 * np.exp(step[0]), lengthscales=hyp.lengthscales * np.exp(step[1:])
        )
        target = reward.fit_map(x, fb, moved, tol=1e-12).f_map
        assert np.max(np.abs(target - fit.f_map)) > 0.5 * size  # the MAP does move
        misses.append(np.max(np.abs(target - _predict_map(fit, step))))
    assert misses[1] < misses[0] / 50  # a tenth of the step, a hundredth of the miss


# --- rater reliability: a noise scale per rater (ours) ---------------------------------


@pytest.mark.parametrize(
    "model, offsets, shared_noise, by_kind",
    [
        ("gaussian", None, False, False),
        ("gaussian", 1.5, True, False),
        ("ordinal", 2.0, True, False),
        ("gaussian", 1.5, True, True),
        ("ordinal", None, False, True),
    ],
)
def test_evidence_gradient_in_the_raters_noise_scales_matches_finite_differences(
    model: str, offsets: float | None, shared_noise: bool, by_kind: bool
) -> None:
    """Three raters (one only compares); each κ_r scales the noise of every answer of r,
    or by kind κ_r its comparisons' and κ_{3+r} its scores'."""
    rng = np.random.default_rng(33)
    n, dim = 11, 2
    x = rng.uniform(size=(n, dim))
    base = _mixed_feedback(n, rng)
    fb = Feedback(
        n_points=n,
        preferred=base.preferred,
        other=base.other,
        tie_a=base.tie_a,
        tie_b=base.tie_b,
        score_index=base.score_index,
        score_value=np.array([2.0, 4.0, 5.0, 7.0, 10.0]),
        score_rater=np.array([0, 1, 0, 1, 0]),
        preference_rater=np.array([0, 2, 1, 2, 0, 2])[: len(base.preferred)],
        tie_rater=np.array([2, 1]),
    )
    assert fb.n_answering_raters == 3 and fb.n_raters == 2
    kappa = np.array([0.7, 1.6, 2.3, 1.3, 0.5, 0.9] if by_kind else [0.7, 1.6, 2.3])
    n_kappa = len(kappa)
    hyp = Hyperparameters(
        signal_std=2.5,
        lengthscales=np.array([0.5, 0.3]),
        preference_noise_std=0.9,
        score_noise_std=0.8,
        score_model=model,
        rater_offset_std=offsets,
        rater_noise_scales=kappa,
        rater_noise_by_kind=by_kind,
    )
    flags = dict(preference_noise=shared_noise, score_noise=shared_noise)

    def hyp_at(t: np.ndarray) -> Hyperparameters:
        rest = list(t[1 + dim : len(t) - n_kappa])
        return dataclasses.replace(
            hyp,
            signal_std=float(np.exp(t[0])),
            lengthscales=np.exp(t[1 : 1 + dim]),
            preference_noise_std=float(np.exp(rest[0])) if shared_noise else 0.9,
            score_noise_std=float(np.exp(rest[1])) if shared_noise else 0.8,
            rater_noise_scales=np.exp(t[len(t) - n_kappa :]),
        )

    theta = np.concatenate(
        [
            [np.log(hyp.signal_std)],
            np.log(hyp.lengthscales),
            np.log([0.9, 0.8]) if shared_noise else [],
            np.log(kappa),
        ]
    )
    fit = reward.fit_map(x, fb, hyp, tol=1e-12)
    analytic = reward.log_evidence_gradient(x, fb, hyp, fit, rater_noise=True, **flags)
    assert analytic.shape == theta.shape
    step = 1e-5

    def evidence(t: np.ndarray) -> float:
        return reward.fit_map(x, fb, hyp_at(t), tol=1e-12).log_evidence

    numeric = np.array(
        [
            (evidence(theta + step * e) - evidence(theta - step * e)) / (2 * step)
            for e in np.eye(len(theta))
        ]
    )
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6)


def test_unit_noise_scales_are_the_model_without_them() -> None:
    rng = np.random.default_rng(8)
    x = rng.uniform(size=(9, 2))
    fb = _mixed_feedback(9, rng)
    plain = Hyperparameters(signal_std=2.0, lengthscales=np.array([0.4, 0.6]))
    ones = dataclasses.replace(plain, rater_noise_scales=np.ones(1))
    a, b = reward.fit_map(x, fb, plain, tol=1e-12), reward.fit_map(x, fb, ones, tol=1e-12)
    np.testing.assert_allclose(a.f_map, b.f_map, rtol=1e-12, atol=1e-12)
    assert a.log_evidence == pytest.approx(b.log_evidence, rel=1e-12)
    with pytest.raises(ValueError, match="rater_noise_scales has 1 values for 2 raters"):
        two = dataclasses.replace(fb, score_rater=np.array([0, 1, 0, 1, 0]))
        reward.fit_map(x, two, ones)
    with pytest.raises(ValueError, match="positive and finite"):
        dataclasses.replace(plain, rater_noise_scales=np.array([1.0, -2.0]))
    by_kind = dataclasses.replace(plain, rater_noise_scales=np.ones(2), rater_noise_by_kind=True)
    c = reward.fit_map(x, fb, by_kind, tol=1e-12)
    np.testing.assert_allclose(a.f_map, c.f_map, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match=r"1 values for 1 raters \(by kind"):
        reward.fit_map(x, fb, dataclasses.replace(by_kind, rater_noise_scales=np.ones(1)))


def test_by_kind_a_rater_who_scores_at_random_weighs_less_in_its_scores_only() -> None:
    """Three raters compare by the true reward and score it; the third scores at random.
    Fitted one κ per kind, its scores' κ is at least 3 times the others' and its
    comparisons' stays within 1.5 times theirs; each kind's scales have geometric mean 1."""
    rng = np.random.default_rng(5)
    n = 40
    x = rng.uniform(size=(n, 2))
    truth = 3.0 * np.sin(3.0 * x[:, 0]) + 2.0 * x[:, 1]
    pairs = np.array([rng.choice(n, size=2, replace=False) for _ in range(90)])
    noisy = truth[:, None] + rng.normal(0, 0.3, size=(n, 1))
    first_wins = noisy[pairs[:, 0], 0] > noisy[pairs[:, 1], 0]
    scored = rng.choice(n, size=60)
    values = np.clip(np.round(5.5 + truth[scored] + rng.normal(0, 0.5, 60)), 1, 10)
    values[40:] = rng.integers(1, 11, size=20)  # the third rater's 20 scores: at random
    fb = Feedback(
        n_points=n,
        preferred=np.where(first_wins, pairs[:, 0], pairs[:, 1]),
        other=np.where(first_wins, pairs[:, 1], pairs[:, 0]),
        preference_rater=np.repeat([0, 1, 2], 30),
        score_index=scored,
        score_value=values,
        score_rater=np.repeat([0, 1, 2], 20),
    )
    start = Hyperparameters(
        signal_std=2.0,
        lengthscales=np.array([0.5, 0.5]),
        preference_noise_std=0.5,
        score_noise_std=0.7,
        rater_noise_by_kind=True,
    )
    result = reward.fit_hyperparameters(
        x, fb, start, rng=np.random.default_rng(0), restarts=0, learn_rater_noise=True
    )
    kappa = result.hyp.rater_noise_scales
    assert kappa is not None and kappa.shape == (6,)
    comparisons, scores = kappa[:3], kappa[3:]
    assert scores[2] >= 3.0 * max(scores[0], scores[1])
    assert comparisons[2] <= 1.5 * min(comparisons[0], comparisons[1])
    assert np.prod(comparisons) == pytest.approx(1.0) and np.prod(scores) == pytest.approx(1.0)


def test_a_rater_who_answers_at_random_gets_a_noise_scale_three_times_an_attentive_ones() -> None:
    """Issue 16's goal: within 60 answers each, a random clicker's κ is at least 3 times that
    of a rater who compares by the true reward (with a little noise of its own)."""
    rng = np.random.default_rng(16)
    n = 40
    x = rng.uniform(size=(n, 2))
    truth = 3.0 * np.sin(3.0 * x[:, 0]) + 2.0 * x[:, 1]
    pairs = np.array([rng.choice(n, size=2, replace=False) for _ in range(120)])
    attentive = truth[pairs[:60, 0]] + rng.normal(0, 0.3, 60) > truth[pairs[:60, 1]] + rng.normal(
        0, 0.3, 60
    )
    clicker = rng.uniform(size=60) < 0.5
    first_wins = np.concatenate([attentive, clicker])
    winner = np.where(first_wins, pairs[:, 0], pairs[:, 1])
    loser = np.where(first_wins, pairs[:, 1], pairs[:, 0])
    fb = Feedback(
        n_points=n,
        preferred=winner,
        other=loser,
        preference_rater=np.repeat([0, 1], 60),
    )
    start = Hyperparameters(
        signal_std=2.0, lengthscales=np.array([0.5, 0.5]), preference_noise_std=0.5
    )
    result = reward.fit_hyperparameters(
        x, fb, start, rng=np.random.default_rng(0), restarts=1, learn_rater_noise=True
    )
    kappa = result.hyp.rater_noise_scales
    assert kappa is not None and kappa.shape == (2,)
    assert kappa[1] >= 3.0 * kappa[0]
    assert np.prod(kappa) == pytest.approx(1.0)  # relative scales
    # the fit is a stationary point of log Z + log p in the centred log κ: the centred
    # gradient equals log κ / τ² (τ = 1), the prior's pull
    grad = reward.log_evidence_gradient(x, fb, result.hyp, result.fit, rater_noise=True)[-2:]
    np.testing.assert_allclose(grad - grad.mean(), np.log(kappa), atol=2e-2)


def _one_compares_both_score(n: int, rng: np.random.Generator) -> tuple[np.ndarray, Feedback]:
    """Two raters score 10 trials each; only rater 0 compares (8 pairs)."""
    x = rng.uniform(size=(n, 2))
    truth = 2.0 * np.sin(3.0 * x[:, 0])
    pairs = np.array([rng.choice(n, size=2, replace=False) for _ in range(8)])
    first = truth[pairs[:, 0]] > truth[pairs[:, 1]]
    scored = np.concatenate([np.arange(10), np.arange(10)]) % n
    fb = Feedback(
        n_points=n,
        preferred=np.where(first, pairs[:, 0], pairs[:, 1]),
        other=np.where(first, pairs[:, 1], pairs[:, 0]),
        preference_rater=np.zeros(8, dtype=np.int64),
        score_index=scored,
        score_value=np.clip(np.round(5.5 + truth[scored] + rng.normal(0, 1, 20)), 1, 10),
        score_rater=np.repeat([0, 1], 10),
    )
    return x, fb


def test_by_kind_a_scale_no_answer_takes_stays_one_and_leaves_the_others_alone() -> None:
    """Rater 1 never compares: its comparisons' κ is held at 1 and out of the block's mean,
    so rater 0, the only one who compares, keeps κ = 1 for its comparisons too (else the
    two could drift apart like a new σ_p and its reciprocal)."""
    x, fb = _one_compares_both_score(12, np.random.default_rng(2))
    start = Hyperparameters(
        signal_std=1.0, lengthscales=np.array([5.0, 5.0]), rater_noise_by_kind=True
    )
    result = reward.fit_hyperparameters(
        x, fb, start, rng=np.random.default_rng(0), learn_rater_noise=True, learn_kernel=False
    )
    kappa = result.hyp.rater_noise_scales
    assert kappa is not None
    np.testing.assert_array_equal(kappa[:2], [1.0, 1.0])
    assert kappa[2] * kappa[3] == pytest.approx(1.0) and kappa[2] != pytest.approx(1.0)


def test_the_searchs_gradient_in_the_centred_log_scales_matches_finite_differences() -> None:
    """The objective L-BFGS-B sees (`_EvidenceObjective.negative`): log Z + log p(c) in the
    free c of each kind, centred per kind over the answered scales (one held at 0)."""
    from app.learning.reward.evidence_search import _EvidenceObjective

    x, fb = _one_compares_both_score(12, np.random.default_rng(7))
    initial = Hyperparameters(
        signal_std=1.5, lengthscales=np.array([0.6, 0.9]), rater_noise_by_kind=True
    )
    objective = _EvidenceObjective(
        x,
        fb,
        initial,
        learn_cutpoints=False,
        learn_preference_noise=False,
        learn_score_noise=False,
        cutpoint_gap_prior_std=None,
        lengthscale_prior=None,
        f0=None,
        learn_rater_noise=True,
    )
    theta = np.concatenate([[np.log(1.5)], np.log([0.6, 0.9]), [0.3, 0.0, -0.4, 0.5]])
    _, grad = objective.negative(theta)
    assert grad[-3] == 0.0  # rater 1's comparisons' c: nothing depends on it

    def at(t: np.ndarray) -> float:
        objective.f_start = None  # each evaluation's MAP from the same start
        return objective.negative(t)[0]

    step = 1e-5
    numeric = np.array(
        [(at(theta + step * e) - at(theta - step * e)) / (2 * step) for e in np.eye(len(theta))]
    )
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-6)
