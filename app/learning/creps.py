"""Contextual relative entropy policy search (C-REPS) with a linear-Gaussian upper-level policy.

The upper-level policy π(ω | s) = N(ω | a + K s, Σ) maps a context s (c,) (here the taker's
approach speed in m/s) to controller parameters ω (d,) (Kupcsik et al. 2015, Sec. 3.2;
Kupcsik, Deisenroth, Peters, Neumann 2013, eq. 5).

One update (Kupcsik et al. 2013, Sec. 3; Peters et al. 2010 for the episodic REPS it extends):

1. Solve the dual (Kupcsik et al. 2013, eq. 7)

       g(η, θ) = η ε + θᵀψ̂ + η log( (1/N) Σ_i exp((R_i − θᵀψ(s_i)) / η) ),

   with value-function features ψ(s) = [1, s_i, s_i s_j (i ≤ j)] and ψ̂ = (1/N) Σ_i ψ(s_i),
   minimising over (log η, θ) so that η > 0.
2. Weight every sample by d_i ∝ exp((R_i − θᵀψ(s_i)) / η) (Kupcsik et al. 2013, eq. 6).
3. Refit the policy by weighted maximum likelihood (Kupcsik et al. 2013, eq. 8): weighted
   least squares for [a, K] on the mean features φ(s) = [1, s], then the weighted covariance of
   the residuals, raised to a floor so exploration never collapses.

If the weights are not finite or the dual solver fails, the old policy is kept and the
failure is reported, as the authors did when the weights came out NaN.

Why one module of about 500 lines: it is one algorithm, C-REPS, whose parts (the dual and
its gradient, the weights, the weighted maximum-likelihood step, the policy they update)
refer to each other's equations; split, each part would be read against the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import minimize
from scipy.special import logsumexp

Array = npt.NDArray[np.float64]

# Bounds of log η in units of the reward's standard deviation (the dual is solved on
# standardised rewards and features, see :func:`solve_dual`).
_LOG_ETA_BOUNDS = (np.log(1e-6), np.log(1e6))
_LOG_ETA_STARTS = (0.0, -2.0, 2.0)
# A solver result counts as converged if L-BFGS-B says so or its projected gradient is this
# small (standardised units): L-BFGS-B may stop with a line-search warning at the optimum.
_PROJECTED_GRADIENT_TOL = 1e-6
# The achieved KL may exceed ε by this relative margin before the update counts as failed.
_KL_SLACK = 1e-2
# Without a floor the covariance eigenvalues are still kept above this fraction of the old
# policy's mean variance, so the new Σ stays positive definite.
_JITTER = 1e-12


# --------------------------------------------------------------------------- the policy


def as_contexts(s: npt.ArrayLike, n_context: int) -> Array:
    """Contexts as a matrix (n, c): accepts (n,) when c == 1, or (n, c)."""
    arr = np.asarray(s, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1:
        if n_context != 1:
            raise ValueError(f"contexts of shape {arr.shape} need shape (n, {n_context})")
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != n_context:
        raise ValueError(f"contexts have shape {arr.shape}, expected (n, {n_context})")
    return arr


def mean_features(contexts: Array) -> Array:
    """Mean features φ(s) = [1, s_1..s_c] (n, 1 + c) for contexts (n, c)."""
    return np.hstack([np.ones((contexts.shape[0], 1)), contexts])


@dataclass(frozen=True, eq=False)
class LinearGaussianPolicy:
    """π(ω | s) = N(ω | a + K s, Σ) (Kupcsik et al. 2013, eq. 5).

    a: offset (d,); K: gain (d, c); Sigma: covariance (d, d), symmetric positive definite.
    """

    a: Array
    K: Array
    Sigma: Array

    def __post_init__(self) -> None:
        a = np.asarray(self.a, dtype=np.float64)
        K = np.asarray(self.K, dtype=np.float64)
        Sigma = np.asarray(self.Sigma, dtype=np.float64)
        d = a.shape[0] if a.ndim == 1 else -1
        if d < 1 or K.ndim != 2 or K.shape[0] != d or Sigma.shape != (d, d):
            raise ValueError(
                f"policy shapes inconsistent: a {a.shape}, K {K.shape}, Sigma {Sigma.shape}"
            )
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(K)) and np.all(np.isfinite(Sigma))):
            raise ValueError("policy parameters contain NaN or inf")
        if not np.allclose(Sigma, Sigma.T, rtol=1e-10, atol=1e-14):
            raise ValueError("policy Sigma is not symmetric")
        try:
            np.linalg.cholesky(Sigma)
        except np.linalg.LinAlgError as err:
            raise ValueError("policy Sigma is not positive definite") from err
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "Sigma", Sigma)

    @classmethod
    def initial(
        cls, mean: npt.ArrayLike, std: npt.ArrayLike, n_context: int = 1
    ) -> LinearGaussianPolicy:
        """Context-free start: a = mean (d,), K = 0 (d, c), Σ = diag(std²) (d, d)."""
        mean_arr = np.atleast_1d(np.asarray(mean, dtype=np.float64))
        std_arr = np.atleast_1d(np.asarray(std, dtype=np.float64))
        if mean_arr.shape != std_arr.shape or mean_arr.ndim != 1:
            raise ValueError(f"mean {mean_arr.shape} and std {std_arr.shape} must both be (d,)")
        if np.any(std_arr <= 0):
            raise ValueError("initial std must be > 0 in every dimension")
        if n_context < 1:
            raise ValueError(f"n_context must be >= 1, got {n_context}")
        zeros = np.zeros((mean_arr.shape[0], n_context))
        return cls(a=mean_arr, K=zeros, Sigma=np.diag(std_arr**2))

    @property
    def n_params(self) -> int:
        """Dimension d of ω."""
        return int(self.a.shape[0])

    @property
    def n_context(self) -> int:
        """Dimension c of the context s."""
        return int(self.K.shape[1])

    @property
    def coefficients(self) -> Array:
        """Mean coefficients [a | K] (d, 1 + c): mean(s) = [a | K] φ(s)."""
        return np.hstack([self.a[:, None], self.K])

    def mean(self, s: npt.ArrayLike) -> Array:
        """Policy mean a + K s (n, d) for contexts (n,) or (n, c)."""
        return mean_features(as_contexts(s, self.n_context)) @ self.coefficients.T

    def sample(
        self,
        s: npt.ArrayLike,
        rng: np.random.Generator,
        low: npt.ArrayLike | None = None,
        high: npt.ArrayLike | None = None,
    ) -> Array:
        """Draw ω ~ N(a + K s, Σ) (n, d) per context, clipped to [low, high] (d,) if given."""
        mu = self.mean(s)
        L = np.linalg.cholesky(self.Sigma)
        omega = mu + rng.standard_normal(mu.shape) @ L.T
        if low is None and high is None:
            return omega
        lo = np.full(self.n_params, -np.inf) if low is None else _box_side(low, self.n_params)
        hi = np.full(self.n_params, np.inf) if high is None else _box_side(high, self.n_params)
        if np.any(lo > hi):
            raise ValueError("clipping box needs low <= high in every dimension")
        return np.clip(omega, lo, hi)

    def log_density(self, s: npt.ArrayLike, omega: npt.ArrayLike) -> Array:
        """log N(ω_i | a + K s_i, Σ) (n,) for contexts (n,) or (n, c) and ω (n, d).

        The density of the unclipped Gaussian: clipping in :meth:`sample` is not accounted for.
        """
        mu = self.mean(s)
        omega_arr = np.asarray(omega, dtype=np.float64).reshape(mu.shape)
        L = np.linalg.cholesky(self.Sigma)
        white = np.linalg.solve(L, (omega_arr - mu).T)
        log_det = 2.0 * np.sum(np.log(np.diag(L)))
        return np.asarray(
            -0.5 * np.sum(white**2, axis=0) - 0.5 * (log_det + self.n_params * np.log(2 * np.pi))
        )


def _box_side(bound: npt.ArrayLike, d: int) -> Array:
    """A clipping bound, scalar or (d,), broadcast to (d,)."""
    arr = np.asarray(bound, dtype=np.float64)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != d):
        raise ValueError(f"clipping bound has shape {arr.shape}, expected () or ({d},)")
    return np.broadcast_to(arr, (d,)).astype(np.float64)


# --------------------------------------------------------------------------- the dual


def value_features(contexts: Array) -> Array:
    """Value-function features ψ(s) = [1, s_i, s_i s_j (i ≤ j)] (n, 1 + c + c(c+1)/2).

    For a scalar context this is [1, s, s²] (Kupcsik et al. 2013, Sec. 3: quadratic V(s)).
    """
    n, c = contexts.shape
    rows, cols = np.triu_indices(c)
    quadratic = contexts[:, rows] * contexts[:, cols]
    return np.hstack([np.ones((n, 1)), contexts, quadratic])


def creps_dual(x: Array, rewards: Array, features: Array, epsilon: float) -> tuple[float, Array]:
    """Dual g(η, θ) of C-REPS and its gradient w.r.t. x = [log η, θ] (1 + m,).

    rewards R (N,), features ψ(s_i) (N, m). With z_i = (R_i − θᵀψ_i)/η, L = logsumexp(z) − log N
    and weights w = softmax(z) (Kupcsik et al. 2013, eq. 7; Peters et al. 2010, eq. 9):

        g            = η ε + θᵀψ̂ + η L
        ∂g/∂θ        = ψ̂ − Σ_i w_i ψ_i
        ∂g/∂(log η)  = η (ε + L − Σ_i w_i z_i) = η (ε − KL(w ‖ uniform)).

    With ψ_0 = 1 the dual does not depend on θ_0 (∂g/∂θ_0 = 1 − Σ w_i = 0): θ_0 is a free
    offset of V(s) and does not affect the weights.
    """
    eta = float(np.exp(x[0]))
    theta = x[1:]
    z = (rewards - features @ theta) / eta
    lse = float(logsumexp(z))
    log_mean_exp = lse - np.log(z.shape[0])
    w = np.exp(z - lse)
    psi_hat = features.mean(axis=0)
    value = eta * epsilon + float(theta @ psi_hat) + eta * log_mean_exp
    grad = np.empty_like(x, dtype=np.float64)
    grad[0] = eta * (epsilon + log_mean_exp - float(w @ z))
    grad[1:] = psi_hat - w @ features
    return value, grad


def reps_weights(eta: float, theta: Array, rewards: Array, features: Array) -> Array:
    """Normalised weights d_i ∝ exp((R_i − θᵀψ_i)/η) (N,) (Kupcsik et al. 2013, eq. 6)."""
    z = (rewards - features @ theta) / eta
    return np.asarray(np.exp(z - logsumexp(z)))


def kl_from_uniform(weights: Array) -> float:
    """KL(d ‖ uniform) = Σ_i d_i log(N d_i) for normalised weights (N,); 0 log 0 = 0."""
    positive = weights[weights > 0]
    return float(np.sum(positive * np.log(weights.shape[0] * positive)))


def effective_sample_size(weights: Array) -> float:
    """ESS = 1 / Σ_i d_i² for normalised weights (N,): between 1 and N."""
    return float(1.0 / np.sum(weights**2))


@dataclass(frozen=True)
class DualSolution:
    """Minimiser of the dual: η (reward units), θ (m,), and whether the solver converged."""

    eta: float
    theta: Array
    converged: bool
    message: str


@dataclass(frozen=True)
class _Standardisation:
    """Affine maps R' = (R − r_mean)/r_std, ψ'_j = (ψ_j − f_mean_j)/f_std_j (j ≥ 1)."""

    r_mean: float
    r_std: float
    f_mean: Array
    f_std: Array

    def theta_to_raw(self, theta_std: Array) -> Array:
        """θ (m,) for raw R, ψ from θ' (m,) for standardised ones, so that z_i is unchanged."""
        theta = np.empty_like(theta_std)
        theta[1:] = self.r_std * theta_std[1:] / self.f_std[1:]
        theta[0] = self.r_mean + self.r_std * (
            theta_std[0] - float(np.sum(theta_std[1:] * self.f_mean[1:] / self.f_std[1:]))
        )
        return theta


def _standardise(rewards: Array, features: Array) -> tuple[Array, Array, _Standardisation]:
    """Standardised rewards (N,), features (N, m) with the constant column kept, and the map."""
    r_mean = float(rewards.mean())
    r_std = float(rewards.std())
    r_std = r_std if r_std > 0 else 1.0
    f_mean = features.mean(axis=0)
    f_mean[0] = 0.0
    f_std = features.std(axis=0)
    f_std[f_std <= 0] = 1.0
    f_std[0] = 1.0
    scale = _Standardisation(r_mean, r_std, f_mean, f_std)
    return (rewards - r_mean) / r_std, (features - f_mean) / f_std, scale


def _projected_gradient_norm(x: Array, grad: Array) -> float:
    """Max |gradient| after zeroing log η components pushing against their bound."""
    g = grad.copy()
    lo, hi = _LOG_ETA_BOUNDS
    if (x[0] <= lo + 1e-12 and g[0] > 0) or (x[0] >= hi - 1e-12 and g[0] < 0):
        g[0] = 0.0
    return float(np.max(np.abs(g)))


def solve_dual(rewards: Array, features: Array, epsilon: float) -> DualSolution:
    """Minimise :func:`creps_dual` with L-BFGS-B and its analytic gradient.

    rewards (N,), features (N, m). The dual is solved on standardised rewards and features
    (the weights are invariant under these affine maps) from successive starts of log η until
    one converges; that minimum is mapped back to η, θ for the raw rewards and features.
    """
    if epsilon <= 0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}")
    r_std, f_std, scale = _standardise(rewards, features)
    bounds = [_LOG_ETA_BOUNDS] + [(None, None)] * features.shape[1]
    best: tuple[float, Array, bool, str] | None = None
    for log_eta0 in _LOG_ETA_STARTS:
        x0 = np.zeros(1 + features.shape[1])
        x0[0] = log_eta0
        res = minimize(
            creps_dual,
            x0,
            args=(r_std, f_std, epsilon),
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 2000, "ftol": 1e-15, "gtol": 1e-10},
        )
        value, grad = creps_dual(res.x, r_std, f_std, epsilon)
        if not (np.isfinite(value) and np.all(np.isfinite(res.x))):
            continue
        converged = bool(res.success) or _projected_gradient_norm(res.x, grad) < (
            _PROJECTED_GRADIENT_TOL
        )
        candidate = (value, np.asarray(res.x), converged, str(res.message))
        if best is None or (converged, -value) > (best[2], -best[0]):
            best = candidate
        if converged:
            break  # the dual is convex in (η, θ): a converged start is the minimum
    if best is None:
        return DualSolution(
            float("nan"),
            np.full(features.shape[1], np.nan),
            False,
            "dual is not finite at any start",
        )
    _, x, converged, message = best
    eta = scale.r_std * float(np.exp(x[0]))
    return DualSolution(eta, scale.theta_to_raw(x[1:]), converged, message)


# --------------------------------------------------------------------------- the M-step


def weighted_linear_fit(
    contexts: Array, samples: Array, weights: Array, ridge: float
) -> tuple[Array, Array]:
    """Weighted ridge least squares for the mean: a (d,), K (d, c) (Kupcsik et al. 2013, eq. 8).

    [a | K]ᵀ = (Φᵀ D Φ + λ I')⁻¹ Φᵀ D Ω with Φ = [1, s] (N, 1 + c), D = diag(d), Ω (N, d).
    I' leaves the offset unpenalised; λ = ridge · (1 + mean_j Σ_i d_i s_ij²) so the penalty
    scales with the weighted second moment of the context.
    """
    phi = mean_features(contexts)
    gram = phi.T @ (weights[:, None] * phi)
    lam = ridge * (1.0 + float(np.mean(np.diag(gram)[1:])))
    penalty = lam * np.eye(phi.shape[1])
    penalty[0, 0] = 0.0
    rhs = phi.T @ (weights[:, None] * samples)
    coef: Array = np.asarray(np.linalg.lstsq(gram + penalty, rhs, rcond=None)[0], dtype=np.float64)
    return coef[0], coef[1:].T


def weighted_covariance(residuals: Array, weights: Array) -> Array:
    """Plain weighted covariance Σ_i d_i r_i r_iᵀ (d, d) of residuals (N, d) about the new mean.

    This is the weighted maximum-likelihood estimate (Kupcsik et al. 2013, eq. 8), without the
    unbiasing factor 1/(1 − Σ d_i²): it would blow up as the weights concentrate, and the
    covariance floor guards against collapse instead.
    """
    cov = residuals.T @ (weights[:, None] * residuals)
    return np.asarray(0.5 * (cov + cov.T))


def apply_covariance_floor(Sigma: Array, min_std: Array) -> Array:
    """Raise Σ (d, d) so that Σ − diag(min_std²) is positive semi-definite.

    With D = diag(min_std) (d,), the eigenvalues of D⁻¹ Σ D⁻¹ are clipped at 1 and mapped back;
    hence every marginal std is at least min_std and every eigenvalue at least min(min_std)².
    A Σ that already satisfies the floor is returned unchanged (up to rounding).
    """
    scaled = Sigma / np.outer(min_std, min_std)
    vals, vecs = np.linalg.eigh(0.5 * (scaled + scaled.T))
    clipped = (vecs * np.maximum(vals, 1.0)) @ vecs.T
    floored = clipped * np.outer(min_std, min_std)
    return np.asarray(0.5 * (floored + floored.T))


def _apply_jitter(Sigma: Array, scale: float) -> Array:
    """Clip the eigenvalues of Σ (d, d) at _JITTER · scale so it stays positive definite."""
    vals, vecs = np.linalg.eigh(Sigma)
    out = (vecs * np.maximum(vals, _JITTER * scale)) @ vecs.T
    return np.asarray(0.5 * (out + out.T))


# --------------------------------------------------------------------------- the update


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """Outcome of one C-REPS update.

    policy: the new policy, or the old one if ``success`` is False (``reason`` says why);
    eta, theta (m,): the dual's minimiser for the raw rewards and ψ(s); weights (N,);
    kl = KL(d ‖ uniform) achieved; ess = 1 / Σ d_i².
    """

    policy: LinearGaussianPolicy
    eta: float
    theta: Array
    weights: Array
    kl: float
    ess: float
    success: bool
    reason: str


def _validate(
    policy: LinearGaussianPolicy,
    contexts: npt.ArrayLike,
    samples: npt.ArrayLike,
    rewards: npt.ArrayLike,
    epsilon: float,
    ridge: float,
    min_std: npt.ArrayLike | None,
) -> tuple[Array, Array, Array, Array | None]:
    """Checked arrays: contexts (N, c), samples (N, d), rewards (N,), min_std (d,) or None."""
    if not epsilon > 0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}")
    if not ridge >= 0:
        raise ValueError(f"ridge must be >= 0, got {ridge}")
    s = as_contexts(contexts, policy.n_context)
    omega = np.asarray(samples, dtype=np.float64)
    if omega.ndim == 1 and policy.n_params == 1:
        omega = omega[:, None]
    r = np.asarray(rewards, dtype=np.float64)
    if omega.ndim != 2 or omega.shape[1] != policy.n_params:
        raise ValueError(f"samples have shape {omega.shape}, expected (N, {policy.n_params})")
    if r.ndim != 1:
        raise ValueError(f"rewards have shape {r.shape}, expected (N,)")
    if not s.shape[0] == omega.shape[0] == r.shape[0]:
        raise ValueError(
            f"mismatched lengths: {s.shape[0]} contexts, {omega.shape[0]} samples, "
            f"{r.shape[0]} rewards"
        )
    if r.shape[0] < 2:
        raise ValueError(f"need at least 2 samples, got {r.shape[0]}")
    for name, arr in (("rewards", r), ("samples", omega), ("contexts", s)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} contain NaN or inf")
    floor = None
    if min_std is not None:
        floor = np.broadcast_to(np.asarray(min_std, dtype=np.float64), (policy.n_params,))
        if not np.all(floor > 0) or not np.all(np.isfinite(floor)):
            raise ValueError("min_std must be finite and > 0 in every dimension")
    return s, omega, r, floor


def refit_policy(
    contexts: Array, samples: Array, weights: Array, ridge: float, floor_or_scale: Array | float
) -> LinearGaussianPolicy:
    """Weighted ML policy (Kupcsik et al. 2013, eq. 8) from contexts (N, c), samples (N, d).

    ``floor_or_scale`` is min_std (d,) for :func:`apply_covariance_floor`, or a variance scale
    for a tiny positive-definiteness jitter when no floor is given.
    """
    a, K = weighted_linear_fit(contexts, samples, weights, ridge)
    residuals = samples - mean_features(contexts) @ np.hstack([a[:, None], K]).T
    Sigma = weighted_covariance(residuals, weights)
    if isinstance(floor_or_scale, np.ndarray):
        Sigma = apply_covariance_floor(Sigma, floor_or_scale)
    else:
        Sigma = _apply_jitter(Sigma, floor_or_scale)
    return LinearGaussianPolicy(a=a, K=K, Sigma=Sigma)


def update(
    policy: LinearGaussianPolicy,
    contexts: npt.ArrayLike,
    samples: npt.ArrayLike,
    rewards: npt.ArrayLike,
    epsilon: float = 0.5,
    ridge: float = 1e-6,
    min_std: npt.ArrayLike | None = None,
) -> UpdateResult:
    """One C-REPS update of ``policy`` from N rollouts (Kupcsik et al. 2013, Alg. 1).

    contexts (N,) or (N, c), samples ω (N, d), rewards R (N,); epsilon bounds KL(d ‖ uniform);
    ridge is the relative ridge of :func:`weighted_linear_fit`; min_std (d,) is the
    covariance floor of :func:`apply_covariance_floor` (None: no floor, only a PD jitter).
    Raises ValueError for invalid input; solver failure or non-finite weights keep the old
    policy and set ``success=False`` with a ``reason``.
    """
    s, omega, r, floor = _validate(policy, contexts, samples, rewards, epsilon, ridge, min_std)
    features = value_features(s)
    dual = solve_dual(r, features, epsilon)
    weights = (
        reps_weights(dual.eta, dual.theta, r, features)
        if np.isfinite(dual.eta) and np.all(np.isfinite(dual.theta))
        else np.full(r.shape[0], np.nan)
    )

    def failed(reason: str, kl: float = float("nan"), ess: float = float("nan")) -> UpdateResult:
        return UpdateResult(policy, dual.eta, dual.theta, weights, kl, ess, False, reason)

    if not np.all(np.isfinite(weights)):
        return failed("non-finite weights; old policy kept")
    kl = kl_from_uniform(weights)
    ess = effective_sample_size(weights)
    if not dual.converged:
        return failed(f"dual optimiser failed ({dual.message}); old policy kept", kl, ess)
    if kl > epsilon * (1.0 + _KL_SLACK):
        return failed(
            f"achieved KL {kl:.4g} exceeds epsilon {epsilon:.4g}; old policy kept", kl, ess
        )
    scale = float(np.trace(policy.Sigma)) / policy.n_params
    new_policy = refit_policy(s, omega, weights, ridge, floor if floor is not None else scale)
    return UpdateResult(new_policy, dual.eta, dual.theta, weights, kl, ess, True, "")
