"""The Laplace evidence's gradient in the hyperparameters.

The Laplace evidence (each score term's normaliser included), at the MAP f̂ of
:mod:`app.learning.reward.laplace` (`LaplaceFit.log_evidence`):

    log Z = −S(f̂) − ½ log|I + K W| = Σ_t ℓ_t(c_tᵀ f̂) − ½ f̂ᵀ K⁻¹ f̂ − ½ log|I + K W(f̂)|.

`log_evidence_gradient` is its analytic gradient (no finite differences) in
θ = (log σ_f, log ℓ_1..D) (1 + D,), optionally followed by the cutpoint parameters β (9,),
log σ_p, log σ_a and the raters' log noise scales log κ (`n_noise_scales`,); the hyperparameter
search maximises log Z with it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from app.learning.reward.feedback import (
    N_SCORE_LEVELS,
    Array,
    Feedback,
    _cutpoint_jacobian,
    cutpoint_params,
)
from app.learning.reward.laplace import LaplaceFit, _laplace, prior_covariance
from app.learning.reward.likelihood import (
    _likelihood_partials,
    _Terms,
    _terms,
    _third_derivatives,
    n_noise_scales,
    n_offsets,
    term_log_likelihoods,
)

if TYPE_CHECKING:  # a type only: hyperparameters.py imports this module
    from app.learning.reward.hyperparameters import Hyperparameters


def log_evidence_gradient(
    x: Array,
    feedback: Feedback,
    hyp: Hyperparameters,
    fit: LaplaceFit | None = None,
    *,
    cutpoints: bool = False,
    preference_noise: bool = False,
    score_noise: bool = False,
    rater_noise: bool = False,
) -> Array:
    """∂ log Z / ∂θ of the Laplace evidence: θ = (log σ_f, log ℓ_1..D) (1 + D,), followed by
    the cutpoint parameters β (9,) of :func:`cutpoints_from_params` when `cutpoints`, then
    log σ_p when `preference_noise`, then log σ_a when `score_noise`, then the raters' log
    κ (`n_noise_scales`: one per answering rater, or two with `hyp.rater_noise_by_kind`)
    when `rater_noise` (each held otherwise). A κ scales the noise of each of its terms
    (`likelihood.noise_groups`), so ∂/∂ log κ_g is the sum over g's terms of the terms'
    derivatives in the log of their own noise.

    log Z = Σ ℓ_t(c_tᵀ f̂) − ½ f̂ᵀK⁻¹f̂ − ½ log|I + K W(f̂)|, Σ = (K⁻¹ + W)⁻¹, v_t = c_tᵀΣc_t,
    s = ½ Cᵀ (ℓ''' ⊙ v) = ∂ log Z/∂f̂ through W. Kernel parameters, with K_j = ∂K/∂θ_j
    (Rasmussen & Williams eqs. 5.22-5.24, generalised to a W that is not diagonal):
      explicit  ½ α̂ᵀ K_j α̂ − ½ tr(R K_j),  R = W (I + K W)⁻¹ = W − W Σ W
      implicit  rᵀ K_j Cᵀ ℓ',  r = (I + W K)⁻¹ s = s − W Σ s,
    summed as Σ_ab (K_j)_ab E_ab with E = ½ α̂α̂ᵀ − ½ R + sym(r ℓ'ᵀC): each K_j is K ⊙ (2, or
    (x_d − x_d')²/ℓ_d²), so all 1 + D need one n x n matrix and an n x D product.
    A likelihood parameter θ (∂f̂/∂θ = Σ Cᵀ ∂ℓ'/∂θ from f̂ = K Cᵀ ℓ'(f̂)):
      Σ_t [∂ℓ_t/∂θ + ½ v_t ∂ℓ''_t/∂θ + (C Σ s)_t ∂ℓ'_t/∂θ].
    Everything is analytic (no finite differences), and reuses the MAP's factors of K and B.
    """
    terms = _terms(feedback, hyp)
    fit = fit or _laplace(
        np.asarray(x, dtype=np.float64),
        prior_covariance(np.asarray(x, dtype=np.float64), hyp, n_offsets(feedback, hyp)),
        terms,
        hyp,
        f0=None,
        tol=1e-6,
        max_iterations=100,
    )
    return _evidence_gradient(
        fit,
        terms,
        cutpoints=cutpoints,
        preference_noise=preference_noise,
        score_noise=score_noise,
        rater_noise=rater_noise,
        n_noise=n_noise_scales(feedback, hyp),
    )


def _evidence_gradient(
    fit: LaplaceFit,
    terms: _Terms,
    *,
    cutpoints: bool = False,
    preference_noise: bool = False,
    score_noise: bool = False,
    rater_noise: bool = False,
    n_noise: int = 0,
) -> Array:
    """:func:`log_evidence_gradient` on a fit and its terms (n_noise: the count of noise
    scales κ, for `rater_noise`)."""
    hyp = fit.hyp
    chol_k, chol_b = fit.factors()
    u = terms.apply(fit.f_map)
    _, d1, d2 = term_log_likelihoods(u, terms, hyp)
    d3 = _third_derivatives(u, terms, hyp)
    dd = np.maximum(-d2, 0.0)
    # Z Cᵀ with Z = L_B⁻¹ Lᵀ, so Σ = Zᵀ Z and v_t = ‖Z c_t‖²; Z W = (Z Cᵀ) diag(dd) C.
    zc = solve_triangular(chol_b, terms.apply(chol_k).T, lower=True, check_finite=False)
    v = np.sum(zc * zc, axis=0)
    s_vec = 0.5 * terms.apply_t(d3 * v)

    def sigma_times(vec: Array) -> Array:
        return np.asarray(chol_k @ cho_solve((chol_b, True), chol_k.T @ vec, check_finite=False))

    sigma_s = sigma_times(s_vec)
    r = s_vec - terms.apply_t(dd * terms.apply(sigma_s))  # (I + W K)⁻¹ s
    grad_ll = terms.apply_t(d1)
    zw = (zc * dd[None, :]) @ terms.c  # Z W (n, n)
    zw = np.asarray(zw)
    n = len(fit.x)
    rmat = terms.curvature(dd) - zw.T @ zw  # R = W − W Σ W
    alpha = fit.alpha
    left = np.stack([alpha[:n], r[:n], grad_ll[:n]], axis=1)  # one rank-3 product
    right = np.stack([alpha[:n], grad_ll[:n], r[:n]], axis=1)
    e = 0.5 * (left @ right.T - rmat[:n, :n])
    k_se = fit.k[:n, :n] - hyp.jitter * np.eye(n)  # ∂K/∂θ does not see the jitter
    h = k_se * e
    xc = fit.x - fit.x.mean(axis=0)  # centred: Σ H (x_a − x_b)² = 2 (x²ᵀ H1 − xᵀ H x)
    row = h.sum(axis=1)
    dist = 2.0 * (row @ xc**2 - np.sum(xc * (h @ xc), axis=0)) / hyp.lengthscales**2
    parts = [np.array([2.0 * float(h.sum())]), dist]
    if cutpoints or preference_noise or score_noise or rater_noise:
        w_vec = terms.apply(sigma_s)
        per_term = [
            p0 + 0.5 * v * p2 + w_vec * p1
            for p0, p1, p2 in _likelihood_partials(
                u,
                terms,
                hyp,
                cutpoints=cutpoints,
                preference_noise=preference_noise,
                score_noise=score_noise,
                rater_noise=rater_noise,
            )
        ]
        by_group = None
        if rater_noise:
            by_group = np.bincount(
                np.asarray(terms.noise_group), weights=per_term.pop(), minlength=n_noise
            )
        lik = [float(np.sum(t)) for t in per_term]
        if cutpoints:
            beta = cutpoint_params(hyp.cutpoints)
            parts.append(_cutpoint_jacobian(beta).T @ np.asarray(lik[: N_SCORE_LEVELS - 1]))
            lik = lik[N_SCORE_LEVELS - 1 :]
        parts.append(np.asarray(lik))
        if by_group is not None:
            parts.append(by_group)
    return np.concatenate(parts)
