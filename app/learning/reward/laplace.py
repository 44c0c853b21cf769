"""The prior, the MAP of the latent rewards and the Laplace posterior there.

Prior f ~ N(0, K) on the latent rewards f (n,) at the trial inputs X (n, D), K the SE-ARD
kernel plus jitter (and blockdiag(K, σ_o² I) with per-rater offsets, `prior_covariance`).
With the likelihood terms ℓ_t(c_tᵀ f) of :mod:`app.learning.reward.likelihood`, the
negative log posterior

    S(f) = −Σ_t ℓ_t(c_tᵀ f) + ½ fᵀ K⁻¹ f

has gradient ∇S = −Cᵀ ℓ' + K⁻¹ f and Hessian K⁻¹ + W with W = Cᵀ diag(−ℓ'') C ⪰ 0
(the paper's Λ). The MAP is found by Newton's method written without K⁻¹ (f = K α):
f_new = K (I + W K)⁻¹ (W f + Cᵀ ℓ'), with backtracking on S so every step decreases it;
computed as L B⁻¹ Lᵀ (W f + Cᵀ ℓ') with K = L Lᵀ and B = I + Lᵀ W L ⪰ I (one Cholesky a
step), whose factors the fit (`LaplaceFit`) keeps for prediction and the evidence's
gradient. `_predict_map` predicts the MAP after a step of the kernel parameters (a warm
start for the hyperparameter search).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import cho_solve, lapack, solve_triangular

from app.learning import kernels
from app.learning.reward.feedback import Array, Feedback
from app.learning.reward.likelihood import _Terms, _terms, n_offsets, term_log_likelihoods

if TYPE_CHECKING:  # a type only: hyperparameters.py imports this module
    from app.learning.reward.hyperparameters import Hyperparameters


def _curvature(terms: _Terms, d2: Array) -> Array:
    """W = Cᵀ diag(−ℓ'') C (dense, n x n)."""
    return terms.curvature(-d2)


def _cholesky(a: Array) -> Array:
    """Lower Cholesky factor (upper triangle zeroed) of a symmetric positive definite
    matrix, by LAPACK potrf directly; LinAlgError if it is not positive definite."""
    chol, info = lapack.dpotrf(a, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix is not positive definite (potrf info {info})")
    return np.asarray(chol)


def prior_covariance(x: Array, hyp: Hyperparameters, n_extra: int = 0) -> Array:
    """Prior covariance of (f, o): blockdiag(K + jitter·I, σ_o² I) (n + n_extra, n + n_extra)
    at normalised inputs x (n, D); n_extra per-rater offsets."""
    n = len(x)
    k = np.zeros((n + n_extra, n + n_extra))
    k[:n, :n] = kernels.se_ard(x, x, hyp.signal_std, hyp.lengthscales)
    k[np.arange(n), np.arange(n)] += hyp.jitter
    if n_extra:
        k[n:, n:] = (hyp.rater_offset_std or 0.0) ** 2 * np.eye(n_extra)
    return k


@dataclass(frozen=True)
class LaplaceFit:
    """The MAP f̂ (n,), α = K⁻¹ f̂, W at f̂, and what prediction and the evidence need.

    chol_k = L (K = L Lᵀ) and chol_b = L_B (B = I + Lᵀ W L = L_B L_Bᵀ), both lower (n, n),
    are kept so that prediction, the posterior covariance and the evidence's gradient reuse
    the MAP's factorisations; a fit built without them computes them when needed.
    """

    x: Array
    hyp: Hyperparameters
    f_map: Array
    alpha: Array
    w: Array
    k: Array
    objective: float  # S(f̂)
    log_evidence: float  # −S(f̂) − ½ log|I + K W|
    newton_iterations: int
    chol_k: Array | None = field(default=None, repr=False, compare=False)
    chol_b: Array | None = field(default=None, repr=False, compare=False)

    def factors(self) -> tuple[Array, Array]:
        """(L, L_B): the Cholesky factors of K and of B = I + Lᵀ W L (both (n, n), lower)."""
        if self.chol_k is not None and self.chol_b is not None:
            return self.chol_k, self.chol_b
        chol_k = _cholesky(self.k)
        b = chol_k.T @ self.w @ chol_k
        b[np.diag_indices_from(b)] += 1.0
        return chol_k, _cholesky(0.5 * (b + b.T))

    def predict(self, x_new: Array) -> tuple[Array, Array]:
        """Predictive mean (m,) and variance (m,) of the latent reward at x_new (m, D).

        mean = k*ᵀ α;  var = k** − k*ᵀ (I + W K)⁻¹ W k*  (= k** − k*ᵀ (K + W⁻¹)⁻¹ k*, needing
        no inverse of a singular W, as preferences alone give). With K = L Lᵀ and
        B = I + Lᵀ W L: (I + W K)⁻¹ W = L⁻ᵀ (I − B⁻¹) L⁻¹, so with v = L⁻¹ k*
        var = k** − ‖v‖² + ‖L_B⁻¹ v‖² (Rasmussen & Williams, Algorithm 3.2, for this W).
        """
        k_star, v, v_b = self._cross(x_new)
        mean = k_star.T @ self.alpha
        var = self.hyp.signal_std**2 - np.sum(v * v, axis=0) + np.sum(v_b * v_b, axis=0)
        return mean, np.maximum(var, 0.0)

    def _cross(self, x_new: Array) -> tuple[Array, Array, Array]:
        """K* (n + offsets, m) between the fit's inputs and x_new (m, D), checked, with
        V = L⁻¹ K* and V_B = L_B⁻¹ V: what :meth:`predict` and :meth:`predict_joint` share."""
        x_new = np.atleast_2d(np.asarray(x_new, dtype=np.float64))
        if x_new.shape[1] != self.x.shape[1]:
            raise ValueError(f"x_new must have {self.x.shape[1]} columns, got {x_new.shape[1]}")
        if not np.all(np.isfinite(x_new)):
            raise ValueError("x_new must be finite")
        k_star = np.zeros((len(self.k), len(x_new)))  # offsets are independent of f*
        k_star[: len(self.x)] = kernels.se_ard(
            self.x, x_new, self.hyp.signal_std, self.hyp.lengthscales
        )
        chol_k, chol_b = self.factors()
        v = solve_triangular(chol_k, k_star, lower=True, check_finite=False)
        v_b = solve_triangular(chol_b, v, lower=True, check_finite=False)
        return k_star, v, v_b

    def predict_joint(self, x_new: Array) -> tuple[Array, Array]:
        """Joint predictive mean (m,) and covariance (m, m) of the latent rewards at x_new
        (m, D) under the Laplace posterior f ~ N(f̂, (K⁻¹ + W)⁻¹).

        mean = K*ᵀ α;  cov = K** − K*ᵀ (I + W K)⁻¹ W K* = K** − VᵀV + V_BᵀV_B with
        V = L⁻¹ K* and V_B = L_B⁻¹ V (the same factors as :meth:`predict`, whose variance
        is this covariance's diagonal). K** carries no jitter; the result is symmetrised.
        """
        x_new = np.atleast_2d(np.asarray(x_new, dtype=np.float64))
        k_star, v, v_b = self._cross(x_new)
        k_ss = kernels.se_ard(x_new, x_new, self.hyp.signal_std, self.hyp.lengthscales)
        cov = k_ss - v.T @ v + v_b.T @ v_b
        return np.asarray(k_star.T @ self.alpha), np.asarray(0.5 * (cov + cov.T))

    def posterior_covariance(self) -> Array:
        """(K⁻¹ + W)⁻¹ = (I + K W)⁻¹ K = Zᵀ Z with Z = L_B⁻¹ Lᵀ, symmetric (n, n)."""
        chol_k, chol_b = self.factors()
        z = solve_triangular(chol_b, chol_k.T, lower=True, check_finite=False)
        return np.asarray(z.T @ z)


def negative_log_posterior(f: Array, alpha: Array, terms: _Terms, hyp: Hyperparameters) -> float:
    """S(f) = −Σ ℓ_t(c_tᵀ f) + ½ fᵀ α with α = K⁻¹ f."""
    ell, _, _ = term_log_likelihoods(terms.apply(f), terms, hyp)
    return float(-ell.sum() + 0.5 * f @ alpha)


def fit_map(
    x: Array,
    feedback: Feedback,
    hyp: Hyperparameters,
    *,
    f0: Array | None = None,
    tol: float = 1e-6,
    max_iterations: int = 100,
) -> LaplaceFit:
    """MAP of the latent rewards by damped Newton, and the Laplace approximation there.

    Stops when the Newton step moves f by less than tol (max norm). f0 (n,) starts Newton
    (a warm start: the previous MAP); None starts from 0. Raises ValueError for non-finite
    inputs or a feedback set that does not match x.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) != feedback.n_points:
        raise ValueError(f"x must have shape ({feedback.n_points}, D), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("inputs must be finite")
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    return _laplace(x, k, terms, hyp, f0=f0, tol=tol, max_iterations=max_iterations)


def _laplace(
    x: Array,
    k: Array,
    terms: _Terms,
    hyp: Hyperparameters,
    *,
    f0: Array | None,
    tol: float,
    max_iterations: int,
    f0_alternative: Array | None = None,
) -> LaplaceFit:
    """Damped Newton on S(f) with one Cholesky of B = I + Lᵀ W L (n, n) an iteration.

    With K = L Lᵀ, W = Gᵀ G (G = diag(√−ℓ'') C, (n_terms, n)) and b = W f + Cᵀ ℓ':
      f_new = (K⁻¹ + W)⁻¹ b = L B⁻¹ Lᵀ b,  α_new = K⁻¹ f_new = L⁻ᵀ B⁻¹ Lᵀ b,
    and log|I + K W| = log|B| = 2 Σ log diag(L_B). C L (n_terms, n) is formed once, so an
    iteration costs one (n_terms x n)ᵀ(n_terms x n) product and one n x n Cholesky. B ⪰ I
    whatever W is (every ℓ'' ≤ 0, clamped at 0 against rounding), so the factorisation
    cannot fail for finite values. f0_alternative: a second start; Newton begins from
    whichever of the two has the lower S.
    """
    n = len(k)
    if f0 is not None:
        f0 = np.asarray(f0, dtype=np.float64).reshape(-1)
        if len(f0) != n or not np.all(np.isfinite(f0)):
            raise ValueError(f"f0 must hold {n} finite values")
    chol_k = _cholesky(k)
    cl = terms.apply(chol_k)  # C L (n_terms, n)

    def factor_b(d2: Array) -> Array:
        g = np.sqrt(np.maximum(-d2, 0.0))[:, None] * cl
        b = g.T @ g
        b[np.diag_indices_from(b)] += 1.0
        return _cholesky(b)

    def cho(chol: Array, v: Array) -> Array:
        return np.asarray(cho_solve((chol, True), v, check_finite=False))

    f = np.zeros(n) if f0 is None else f0.copy()
    alpha = cho(chol_k, f)
    objective = negative_log_posterior(f, alpha, terms, hyp)
    if f0_alternative is not None and np.all(np.isfinite(f0_alternative)):
        alpha_alt = cho(chol_k, f0_alternative)
        objective_alt = negative_log_posterior(f0_alternative, alpha_alt, terms, hyp)
        if objective_alt < objective:
            f, alpha, objective = f0_alternative.copy(), alpha_alt, objective_alt
    iterations = 0
    converged = False
    chol_b: Array | None = None
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported below
        u = terms.apply(f)
        _, d1, d2 = term_log_likelihoods(u, terms, hyp)
        chol_b = factor_b(d2)
        v = cho(chol_b, chol_k.T @ terms.apply_t(np.maximum(-d2, 0.0) * u + d1))
        f_new = chol_k @ v
        if n == 0 or float(np.max(np.abs(f_new - f))) < tol:
            # Converged: the full Newton step would move f by less than tol. It is not
            # taken, so that L_B belongs to the f returned (the evidence and its gradient
            # need W at f̂); f is within about tol of the optimum.
            converged = True
            break
        alpha_new = solve_triangular(chol_k.T, v, lower=False, check_finite=False)
        step = 1.0
        while True:
            f_try = f + step * (f_new - f)
            alpha_try = alpha + step * (alpha_new - alpha)
            objective_try = negative_log_posterior(f_try, alpha_try, terms, hyp)
            if objective_try <= objective + 1e-12 or step < 1e-8:
                break
            step *= 0.5
        f, alpha, objective = f_try, alpha_try, objective_try
    _, _, d2 = term_log_likelihoods(terms.apply(f), terms, hyp)
    if chol_b is None or not converged:  # stopped at max_iterations: factor at the last f
        chol_b = factor_b(d2)
    logdet = 2.0 * float(np.sum(np.log(np.diag(chol_b))))
    return LaplaceFit(
        x=x,
        hyp=hyp,
        f_map=f,
        alpha=alpha,
        w=_curvature(terms, d2),
        k=k,
        objective=objective,
        log_evidence=-objective - 0.5 * logdet,
        newton_iterations=iterations,
        chol_k=chol_k,
        chol_b=chol_b,
    )


def objective_gradient(f: Array, x: Array, feedback: Feedback, hyp: Hyperparameters) -> Array:
    """∇S(f) (n,) = −Cᵀ ℓ' + K⁻¹ f, for checking the MAP and its derivatives."""
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    _, d1, _ = term_log_likelihoods(terms.apply(f), terms, hyp)
    return np.asarray(-terms.apply_t(d1) + np.linalg.solve(k, f))


def objective_value(f: Array, x: Array, feedback: Feedback, hyp: Hyperparameters) -> float:
    """S(f) computed directly (with K⁻¹ f by a linear solve)."""
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    alpha = np.asarray(np.linalg.solve(k, f), dtype=np.float64)
    return negative_log_posterior(f, alpha, terms, hyp)


def _predict_map(fit: LaplaceFit, step: Array) -> Array:
    """First-order prediction of the MAP after the kernel parameters (log σ_f, log ℓ) move
    by `step` (1 + D,): f̂ + (I + K W)⁻¹ K_Δ Cᵀℓ' with K_Δ = Σ_j step_j ∂K/∂θ_j, from
    differentiating f̂ = K Cᵀ ℓ'(C f̂) (Rasmussen & Williams eq. 5.24). Cᵀℓ' = α̂ at the mode;
    K_Δ g needs one product of K with 1 + 2D vectors; (I + K W)⁻¹ = L B⁻¹ L⁻¹ uses the
    fit's factors. A warm start for Newton at the next hyperparameters, nothing more.
    """
    chol_k, chol_b = fit.factors()
    n = len(fit.x)
    g = fit.alpha[:n]
    xc = fit.x - fit.x.mean(axis=0)
    k_se = fit.k[:n, :n] - fit.hyp.jitter * np.eye(n)
    prods = k_se @ np.column_stack([g, xc * g[:, None], xc**2 * g[:, None]])
    dim = fit.x.shape[1]
    kg, kxg, kx2g = prods[:, 0], prods[:, 1 : 1 + dim], prods[:, 1 + dim :]
    weights = step[1:] / fit.hyp.lengthscales**2
    # (K ⊙ (x_a − x_b)²) g = x² ⊙ K g − 2 x ⊙ K (x ⊙ g) + K (x² ⊙ g), per dimension
    k_delta_g = np.zeros(len(fit.k))
    k_delta_g[:n] = 2.0 * step[0] * kg + (xc**2 * kg[:, None] - 2.0 * xc * kxg + kx2g) @ weights
    inner = solve_triangular(chol_k, k_delta_g, lower=True, check_finite=False)
    return np.asarray(fit.f_map + chol_k @ cho_solve((chol_b, True), inner, check_finite=False))
