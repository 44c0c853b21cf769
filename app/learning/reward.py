"""Latent reward from preferences, ties and 1-10 scores: a GP with a Laplace posterior.

The paper's model (Kupcsik, Hsu, Lee 2015, section "Learning the latent reward"; Chu &
Ghahramani 2005 for preferences): latent rewards f (n,) at the trial inputs X (n, D) with
prior f ~ N(0, K), K the SE-ARD kernel plus jitter, and the likelihood terms

- preference i ≻ j:  P = Φ((f_i − f_j) / (√2 σ_p))                    (Chu & Ghahramani eq. 3)
- "equal" (ours, not in the paper; the answer is kept, not dropped):
  P = Φ((τ − d) / (√2 σ_p)) − Φ((−τ − d) / (√2 σ_p)),  d = f_i − f_j: the probability that
  the noisy difference falls within ±τ. Log-concave in d, so the MAP stays convex.
- score y_k (raw 1-10, the paper's Gaussian model):  y_k ~ N(f_k, σ_a²);
  or (ours) ordinal: P(y_k = l) = Φ((b_l − f_k)/σ_a) − Φ((b_{l−1} − f_k)/σ_a) with ordered
  cutpoints b (Chu & Ghahramani's ordinal regression), halves rounded up;
- optionally a per-rater offset o_r ~ N(0, σ_o²) added to f_k in that rater's scores (extra
  latent variables; with one rater it is the scores' unknown mean, which a zero-mean prior
  on raw 1-10 scores otherwise lacks).

"Can't tell" answers carry no information and are not terms at all.

Every term is a function of one linear functional u_t = c_tᵀ f (c_t = e_i − e_j for a pair,
e_k for a score), so the negative log posterior

    S(f) = −Σ_t ℓ_t(c_tᵀ f) + ½ fᵀ K⁻¹ f

has gradient ∇S = −Cᵀ ℓ' + K⁻¹ f and Hessian K⁻¹ + W with W = Cᵀ diag(−ℓ'') C ⪰ 0
(the paper's Λ). The MAP is found by Newton's method written without K⁻¹ (f = K α):
f_new = K (I + W K)⁻¹ (W f + Cᵀ ℓ'), with backtracking on S so every step decreases it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.special import log_ndtr

from app.learning import kernels

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
SQRT2 = math.sqrt(2.0)
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
SCORE_MIN, SCORE_MAX = 1.0, 10.0
N_SCORE_LEVELS = 10
# Ordinal model: score k when the noisy latent reward lies in (b_{k-1}, b_k]; by default the
# cutpoints sit halfway between the levels, so both score models start on the same scale.
DEFAULT_CUTPOINTS: Array = np.arange(1, N_SCORE_LEVELS, dtype=np.float64) + 0.5


def _log_phi(z: Array) -> Array:
    """log of the standard normal density."""
    return -0.5 * z**2 - LOG_SQRT_2PI


@dataclass(frozen=True)
class Feedback:
    """Feedback on n points, as indices into the rows of X.

    preferred / other (m,): preferred[i] was judged better than other[i];
    tie_a / tie_b (t,): judged equal; score_index (q,) with score_value (q,) in [1, 10].
    """

    n_points: int
    preferred: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    other: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tie_a: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tie_b: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    score_index: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    score_value: Array = field(default_factory=lambda: np.zeros(0))
    score_rater: IntArray | None = None  # (q,) who gave each score; None: one rater
    # The scale absolute feedback lives on: people's 1-10 scores, or any other range (the
    # toy task scores its raw reward, −12 .. 0).
    score_range: tuple[float, float] = (SCORE_MIN, SCORE_MAX)

    def __post_init__(self) -> None:
        raters = (np.zeros(len(np.asarray(self.score_index).reshape(-1)), dtype=np.int64)
                  if self.score_rater is None else np.asarray(self.score_rater))
        if raters.size and (not np.issubdtype(raters.dtype, np.integer) or raters.min() < 0):
            raise ValueError("score_rater must hold non-negative integer rater numbers")
        raters = raters.astype(np.int64).reshape(-1)
        object.__setattr__(self, "score_rater", raters)
        if len(raters) != len(np.asarray(self.score_index).reshape(-1)):
            raise ValueError("score_rater and score_index differ in length")
        for name in ("preferred", "other", "tie_a", "tie_b", "score_index"):
            arr = np.asarray(getattr(self, name))
            if arr.size and not np.issubdtype(arr.dtype, np.integer):
                raise ValueError(f"{name} must hold integer trial indices")
            arr = arr.astype(np.int64).reshape(-1)
            if np.any((arr < 0) | (arr >= self.n_points)):
                bad = arr[(arr < 0) | (arr >= self.n_points)][0]
                raise ValueError(f"{name} refers to trial {bad}, but there are only "
                                 f"{self.n_points} trials")
            object.__setattr__(self, name, arr)
        values = np.asarray(self.score_value, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "score_value", values)
        for a, b, what in (("preferred", "other", "preference"), ("tie_a", "tie_b", "tie")):
            if len(getattr(self, a)) != len(getattr(self, b)):
                raise ValueError(f"{a} and {b} differ in length")
            same = getattr(self, a) == getattr(self, b)
            if np.any(same):
                raise ValueError(f"a {what} compares trial {getattr(self, a)[same][0]} with "
                                 "itself")
        if len(values) != len(self.score_index):
            raise ValueError("score_index and score_value differ in length")
        if not np.all(np.isfinite(values)):
            raise ValueError("scores must be finite")
        low, high = self.score_range
        outside = (values < low) | (values > high)
        if np.any(outside):
            raise ValueError(f"scores must lie in [{low:g}, {high:g}], got "
                             f"{values[outside][0]:g}")

    @property
    def n_terms(self) -> int:
        return len(self.preferred) + len(self.tie_a) + len(self.score_index)

    @property
    def n_raters(self) -> int:
        raters = np.asarray(self.score_rater)
        return int(raters.max()) + 1 if raters.size else 0


@dataclass(frozen=True)
class Hyperparameters:
    """σ_f, lengthscales ℓ (D,) over normalised inputs, σ_p, σ_a, tie margin τ, jitter.

    Defaults follow the paper where it gives them (σ_a = 1 on the raw 1-10 scale, jitter
    1e-4); τ = 0.5 is ours.
    """

    signal_std: float
    lengthscales: Array
    preference_noise_std: float = 1.0
    score_noise_std: float = 1.0
    tie_margin: float = 0.5
    jitter: float = 1e-4
    score_model: str = "gaussian"  # or "ordinal"
    cutpoints: Array = field(default_factory=lambda: DEFAULT_CUTPOINTS.copy())
    rater_offset_std: float | None = None  # None: no per-rater offsets

    def __post_init__(self) -> None:
        ls = np.asarray(self.lengthscales, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "lengthscales", ls)
        cuts = np.asarray(self.cutpoints, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "cutpoints", cuts)
        if self.score_model not in ("gaussian", "ordinal"):
            raise ValueError(f"score_model must be 'gaussian' or 'ordinal', got "
                             f"{self.score_model!r}")
        if len(cuts) != N_SCORE_LEVELS - 1 or not np.all(np.diff(cuts) > 0):
            raise ValueError(f"cutpoints must be {N_SCORE_LEVELS - 1} increasing values")
        if self.rater_offset_std is not None and not self.rater_offset_std > 0:
            raise ValueError("rater_offset_std must be positive (or None for no offsets)")
        for name in ("signal_std", "preference_noise_std", "score_noise_std", "tie_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (np.all(np.isfinite(ls)) and np.all(ls > 0)):
            raise ValueError("lengthscales must be positive and finite")


@dataclass(frozen=True)
class _Terms:
    """All likelihood terms: C (n_terms, n) and what each term needs."""

    c: sparse.csr_matrix  # (n_terms, n_points + n_offsets); one or two entries a row
    kind: IntArray  # PREF, TIE, SCORE (Gaussian) or ORDINAL
    target: Array  # the score for Gaussian score terms
    lo: Array  # the interval of an ordinal score term (lower, upper cutpoint)
    hi: Array


PREF, TIE, SCORE, ORDINAL = 0, 1, 2, 3


def score_levels(values: Array) -> IntArray:
    """Scores as ordinal levels 1..10, halves rounded up (6.5 -> 7, 9.5 -> 10)."""
    return np.floor(np.asarray(values, dtype=np.float64) + 0.5).astype(np.int64)


def n_offsets(fb: Feedback, hyp: Hyperparameters) -> int:
    """How many per-rater offset variables the latent vector carries (0 without offsets)."""
    return fb.n_raters if hyp.rater_offset_std is not None else 0


def _terms(fb: Feedback, hyp: Hyperparameters) -> _Terms:
    """One row per likelihood term. A rater's score sees f_k + o_r when offsets are on:
    the offsets o (n_raters,) are extra latent variables with prior N(0, σ_o² I)."""
    n = fb.n_points
    rows = fb.n_terms
    c = np.zeros((rows, n + n_offsets(fb, hyp)))
    kind = np.zeros(rows, dtype=np.int64)
    target = np.zeros(rows)
    lo = np.full(rows, -np.inf)
    hi = np.full(rows, np.inf)
    r = 0
    for a, b, k in ((fb.preferred, fb.other, PREF), (fb.tie_a, fb.tie_b, TIE)):
        idx = np.arange(r, r + len(a))
        c[idx, a] += 1.0
        c[idx, b] -= 1.0
        kind[idx] = k
        r += len(a)
    idx = np.arange(r, r + len(fb.score_index))
    c[idx, fb.score_index] = 1.0
    if hyp.rater_offset_std is not None:
        c[idx, n + np.asarray(fb.score_rater)] = 1.0
    if hyp.score_model == "gaussian":
        kind[idx] = SCORE
        target[idx] = fb.score_value
    else:
        if fb.score_range != (SCORE_MIN, SCORE_MAX):
            raise ValueError("the ordinal score model needs scores on the 1-10 scale")
        kind[idx] = ORDINAL
        level = score_levels(fb.score_value)
        edges = np.concatenate([[-np.inf], hyp.cutpoints, [np.inf]])
        lo[idx] = edges[level - 1]
        hi[idx] = edges[level]
    return _Terms(c=sparse.csr_matrix(c), kind=kind, target=target, lo=lo, hi=hi)


def term_log_likelihoods(u: Array, terms: _Terms, hyp: Hyperparameters
                         ) -> tuple[Array, Array, Array]:
    """(ℓ, dℓ/du, d²ℓ/du²), each (n_terms,), at the term values u = C f.

    Preferences: ℓ = log Φ(z), z = u/s, s = √2 σ_p; ℓ' = λ(z)/s, ℓ'' = −λ(z)(z + λ(z))/s²
    with λ = φ/Φ computed as exp(log φ − log Φ) (no overflow in the far tail).
    Ties: ℓ = log(Φ(h) − Φ(l)), h = (τ − u)/s, l = (−τ − u)/s, evaluated on the side of zero
    where both arguments are lower tails. Scores: ℓ = −(u − y)²/(2σ_a²) − log(σ_a √(2π)).
    """
    s = SQRT2 * hyp.preference_noise_std
    ell = np.zeros_like(u)
    d1 = np.zeros_like(u)
    d2 = np.zeros_like(u)

    pref = terms.kind == PREF
    if pref.any():
        z = u[pref] / s
        log_cdf = log_ndtr(z)
        lam = np.exp(_log_phi(z) - log_cdf)
        ell[pref] = log_cdf
        d1[pref] = lam / s
        d2[pref] = -lam * (z + lam) / s**2

    tie = terms.kind == TIE
    if tie.any():
        ell[tie], d1[tie], d2[tie] = interval_log_prob(
            u[tie], -hyp.tie_margin, hyp.tie_margin, s)

    ordinal = terms.kind == ORDINAL
    if ordinal.any():
        ell[ordinal], d1[ordinal], d2[ordinal] = interval_log_prob(
            u[ordinal], terms.lo[ordinal], terms.hi[ordinal], hyp.score_noise_std)

    score = terms.kind == SCORE
    if score.any():
        var = hyp.score_noise_std**2
        resid = u[score] - terms.target[score]
        ell[score] = -0.5 * resid**2 / var - math.log(hyp.score_noise_std) - LOG_SQRT_2PI
        d1[score] = -resid / var
        d2[score] = -1.0 / var
    return ell, d1, d2


def _density_ratios(z: Array, log_p: Array) -> tuple[Array, Array]:
    """(φ(z)/P, z φ(z)/P), both 0 where z is infinite (an open end of the interval)."""
    ratio = np.zeros_like(z)
    finite = np.isfinite(z)
    ratio[finite] = np.exp(_log_phi(z[finite]) - log_p[finite])
    z_ratio = np.zeros_like(z)
    z_ratio[finite] = z[finite] * ratio[finite]
    return ratio, z_ratio


def interval_log_prob(u: Array, lo: Array | float, hi: Array | float, s: float
                      ) -> tuple[Array, Array, Array]:
    """log P(lo < u + ε < hi), ε ~ N(0, s²), and its first two derivatives in u.

    P = Φ(b) − Φ(a), a = (lo − u)/s, b = (hi − u)/s (lo may be −∞, hi +∞). Evaluated on
    the side where both arguments are lower tails (Φ(b) − Φ(a) = Φ(−a) − Φ(−b)), so that
    neither the difference nor its logarithm loses precision far from the interval.
    dP/du = (φ(a) − φ(b))/s,  d²P/du² = (a φ(a) − b φ(b))/s²; both divided by P in log space.
    The log of an interval probability of a log-concave density is concave in u.
    """
    lo_arr = np.broadcast_to(np.asarray(lo, dtype=np.float64), u.shape)
    hi_arr = np.broadcast_to(np.asarray(hi, dtype=np.float64), u.shape)
    a = (lo_arr - u) / s
    b = (hi_arr - u) / s
    upper = a > 0
    big = np.where(upper, -a, b)
    small = np.where(upper, -b, a)
    log_big = log_ndtr(big)
    log_p = log_big + np.log1p(-np.exp(log_ndtr(small) - log_big))
    r_a, a_r_a = _density_ratios(a, log_p)
    r_b, b_r_b = _density_ratios(b, log_p)
    d1 = (r_a - r_b) / s
    d2 = (a_r_a - b_r_b) / s**2 - d1**2
    return log_p, d1, d2


def _curvature(terms: _Terms, d2: Array) -> Array:
    """W = Cᵀ diag(−ℓ'') C (dense, n x n), from the sparse term matrix."""
    return np.asarray((terms.c.T @ sparse.diags(-d2) @ terms.c).toarray())


def prior_covariance(x: Array, hyp: Hyperparameters, n_extra: int = 0) -> Array:
    """Prior covariance of (f, o): blockdiag(K + jitter·I, σ_o² I) (n + n_extra, n + n_extra)
    at normalised inputs x (n, D); n_extra per-rater offsets."""
    n = len(x)
    k = np.zeros((n + n_extra, n + n_extra))
    k[:n, :n] = kernels.se_ard(x, x, hyp.signal_std, hyp.lengthscales) + hyp.jitter * np.eye(n)
    if n_extra:
        k[n:, n:] = (hyp.rater_offset_std or 0.0) ** 2 * np.eye(n_extra)
    return k


@dataclass(frozen=True)
class LaplaceFit:
    """The MAP f̂ (n,), α = K⁻¹ f̂, W at f̂, and what prediction and the evidence need."""

    x: Array
    hyp: Hyperparameters
    f_map: Array
    alpha: Array
    w: Array
    k: Array
    objective: float  # S(f̂)
    log_evidence: float  # −S(f̂) − ½ log|I + K W|
    newton_iterations: int

    def predict(self, x_new: Array) -> tuple[Array, Array]:
        """Predictive mean (m,) and variance (m,) of the latent reward at x_new (m, D).

        mean = k*ᵀ α;  var = k** − k*ᵀ (I + W K)⁻¹ W k*  (= k** − k*ᵀ (K + W⁻¹)⁻¹ k*, written
        so that a singular W, as preferences alone give, needs no inverse).
        """
        k_star = np.zeros((len(self.k), len(x_new)))  # offsets are independent of f*
        k_star[:len(self.x)] = kernels.se_ard(self.x, x_new, self.hyp.signal_std,
                                              self.hyp.lengthscales)
        mean = k_star.T @ self.alpha
        b = np.linalg.solve(np.eye(len(self.k)) + self.w @ self.k, self.w @ k_star)
        var = self.hyp.signal_std**2 - np.sum(k_star * b, axis=0)
        return mean, np.maximum(var, 0.0)

    def posterior_covariance(self) -> Array:
        """(K⁻¹ + W)⁻¹ = (I + K W)⁻¹ K, symmetrised (n, n)."""
        cov = np.linalg.solve(np.eye(len(self.k)) + self.k @ self.w, self.k)
        return 0.5 * (cov + cov.T)


def negative_log_posterior(f: Array, alpha: Array, terms: _Terms, hyp: Hyperparameters
                           ) -> float:
    """S(f) = −Σ ℓ_t(c_tᵀ f) + ½ fᵀ α with α = K⁻¹ f."""
    ell, _, _ = term_log_likelihoods(terms.c @ f, terms, hyp)
    return float(-ell.sum() + 0.5 * f @ alpha)


def fit_map(x: Array, feedback: Feedback, hyp: Hyperparameters, *, f0: Array | None = None,
            tol: float = 1e-6, max_iterations: int = 100) -> LaplaceFit:
    """MAP of the latent rewards by damped Newton, and the Laplace approximation there.

    Stops when the Newton step moves f by less than tol (max norm). Raises ValueError for
    non-finite inputs or a feedback set that does not match x.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) != feedback.n_points:
        raise ValueError(f"x must have shape ({feedback.n_points}, D), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("inputs must be finite")
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    n = len(k)
    chol = np.linalg.cholesky(k)

    def alpha_of(f: Array) -> Array:
        return np.asarray(np.linalg.solve(chol.T, np.linalg.solve(chol, f)))

    f = np.zeros(n) if f0 is None else np.asarray(f0, dtype=np.float64).copy()
    alpha = alpha_of(f)
    objective = negative_log_posterior(f, alpha, terms, hyp)
    eye = np.eye(n)
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 - reported below
        _, d1, d2 = term_log_likelihoods(terms.c @ f, terms, hyp)
        w = _curvature(terms, d2)
        grad_ll = terms.c.T @ d1
        alpha_new = np.linalg.solve(eye + w @ k, w @ f + grad_ll)
        f_new = k @ alpha_new
        step = 1.0
        while True:
            f_try = f + step * (f_new - f)
            alpha_try = alpha + step * (alpha_new - alpha)
            objective_try = negative_log_posterior(f_try, alpha_try, terms, hyp)
            if objective_try <= objective + 1e-12 or step < 1e-8:
                break
            step *= 0.5
        moved = float(np.max(np.abs(f_try - f))) if n else 0.0
        f, alpha, objective = f_try, alpha_try, objective_try
        if moved < tol:
            break
    _, _, d2 = term_log_likelihoods(terms.c @ f, terms, hyp)
    w = _curvature(terms, d2)
    _, logdet = np.linalg.slogdet(eye + k @ w)
    return LaplaceFit(x=x, hyp=hyp, f_map=f, alpha=alpha, w=w, k=k, objective=objective,
                      log_evidence=-objective - 0.5 * float(logdet),
                      newton_iterations=iterations)


def objective_gradient(f: Array, x: Array, feedback: Feedback, hyp: Hyperparameters) -> Array:
    """∇S(f) (n,) = −Cᵀ ℓ' + K⁻¹ f, for checking the MAP and its derivatives."""
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    _, d1, _ = term_log_likelihoods(terms.c @ f, terms, hyp)
    return np.asarray(-terms.c.T @ d1 + np.linalg.solve(k, f))


def objective_value(f: Array, x: Array, feedback: Feedback, hyp: Hyperparameters) -> float:
    """S(f) computed directly (with K⁻¹ f by a linear solve)."""
    terms = _terms(feedback, hyp)
    k = prior_covariance(x, hyp, n_offsets(feedback, hyp))
    alpha = np.asarray(np.linalg.solve(k, f), dtype=np.float64)
    return negative_log_posterior(f, alpha, terms, hyp)


def _third_derivatives(u: Array, terms: _Terms, hyp: Hyperparameters) -> Array:
    """d³ℓ/du³ (n_terms,): analytic for preferences (0 for Gaussian scores); ties and ordinal
    scores by a central difference of the analytic ℓ'' (the interval's closed form is long
    and this is exact to ~1e-6 relative, far below what the evidence's gradient needs)."""
    d3 = np.zeros_like(u)
    s = SQRT2 * hyp.preference_noise_std
    pref = terms.kind == PREF
    if pref.any():
        z = u[pref] / s
        lam = np.exp(_log_phi(z) - log_ndtr(z))
        dlam = -lam * (z + lam)
        d3[pref] = -(dlam * (z + 2.0 * lam) + lam) / s**3
    tie = (terms.kind == TIE) | (terms.kind == ORDINAL)
    if tie.any():
        h = 1e-4 * max(1.0, s)
        sub = _Terms(c=sparse.csr_matrix((int(tie.sum()), 0)), kind=terms.kind[tie],
                     target=terms.target[tie], lo=terms.lo[tie], hi=terms.hi[tie])
        _, _, up = term_log_likelihoods(u[tie] + h, sub, hyp)
        _, _, down = term_log_likelihoods(u[tie] - h, sub, hyp)
        d3[tie] = (up - down) / (2.0 * h)
    return d3


def log_evidence_gradient(x: Array, feedback: Feedback, hyp: Hyperparameters,
                          fit: LaplaceFit | None = None) -> Array:
    """∂ log Z / ∂(log σ_f, log ℓ_1..D) (1 + D,) of the Laplace evidence, σ_p, σ_a held.

    log Z = Σ ℓ_t(c_tᵀ f̂) − ½ f̂ᵀK⁻¹f̂ − ½ log|I + K W(f̂)|; with K_j = ∂K/∂θ_j
    (Rasmussen & Williams eqs. 5.22-5.24, generalised to a W that is not diagonal):
      explicit  ½ α̂ᵀ K_j α̂ − ½ tr((I + K W)⁻¹ K_j W)
      implicit  sᵀ (I + K W)⁻¹ K_j Cᵀ ℓ',  s = ½ Cᵀ (ℓ''' ⊙ diag(C Σ Cᵀ)),  Σ = (I + K W)⁻¹ K.
    """
    fit = fit or fit_map(x, feedback, hyp)
    terms = _terms(feedback, hyp)
    u = terms.c @ fit.f_map
    _, d1, _ = term_log_likelihoods(u, terms, hyp)
    d3 = _third_derivatives(u, terms, hyp)
    n = len(fit.k)
    _, k_small = kernels.se_ard_gradients(fit.x, hyp.signal_std, hyp.lengthscales)
    k_grads = np.zeros((len(k_small), n, n))  # the offsets' prior does not depend on these
    k_grads[:, :len(fit.x), :len(fit.x)] = k_small
    b_inv = np.linalg.inv(np.eye(n) + fit.k @ fit.w)  # (I + K W)⁻¹
    sigma = b_inv @ fit.k
    v = np.asarray(terms.c.multiply(terms.c @ sigma).sum(axis=1)).ravel()  # c_tᵀ Σ c_t
    s_vec = 0.5 * terms.c.T @ (d3 * v)
    grad_ll = terms.c.T @ d1
    # tr((I + KW)⁻¹ K_j W) = Σ K_j ⊙ (W (I + KW)⁻¹)ᵀ and sᵀ (I + KW)⁻¹ K_j g = rᵀ K_j g with
    # r = (I + KW)⁻ᵀ s: one n³ product for all hyperparameters, then O(n²) each.
    w_b_inv_t = (fit.w @ b_inv).T
    r = b_inv.T @ s_vec
    out = np.empty(len(k_grads))
    for j, k_j in enumerate(k_grads):
        explicit = 0.5 * fit.alpha @ k_j @ fit.alpha - 0.5 * float(np.sum(k_j * w_b_inv_t))
        out[j] = explicit + float(r @ (k_j @ grad_ll))
    return out


@dataclass(frozen=True)
class HyperparameterFit:
    hyp: Hyperparameters
    fit: LaplaceFit
    restarts: int
    log_evidence: float


# L-BFGS-B stops when the evidence improves by less than this fraction (|log Z| is a few
# hundred at study size, so about 1e-4 nats): scipy's default (2.2e-9) spent the last third
# of the evaluations on changes of 1e-6.
EVIDENCE_FTOL = 1e-6
LOG_BOUNDS_SIGNAL = (math.log(0.05), math.log(20.0))
LOG_BOUNDS_LENGTHSCALE = (math.log(0.02), math.log(50.0))


def fit_hyperparameters(x: Array, feedback: Feedback, initial: Hyperparameters, *,
                        rng: np.random.Generator, restarts: int = 3,
                        max_iterations: int = 50) -> HyperparameterFit:
    """Maximise the Laplace evidence over (log σ_f, log ℓ) by L-BFGS-B with the analytic
    gradient, from `initial` (the warm start: pass the previous fit) and `restarts` random
    starts drawn inside the bounds. Everything else (σ_p, σ_a, τ, jitter, score model,
    cutpoints, rater offsets) stays as in `initial`.
    """
    from scipy.optimize import minimize

    dim = len(initial.lengthscales)
    bounds = [LOG_BOUNDS_SIGNAL] + [LOG_BOUNDS_LENGTHSCALE] * dim

    def unpack(theta: Array) -> Hyperparameters:
        return Hyperparameters(
            signal_std=float(np.exp(theta[0])), lengthscales=np.exp(theta[1:]),
            preference_noise_std=initial.preference_noise_std,
            score_noise_std=initial.score_noise_std, tie_margin=initial.tie_margin,
            jitter=initial.jitter, score_model=initial.score_model, cutpoints=initial.cutpoints,
            rater_offset_std=initial.rater_offset_std)

    last_f: list[Array] = []  # the previous evaluation's MAP: Newton starts next to it

    def negative(theta: Array) -> tuple[float, Array]:
        hyp = unpack(theta)
        fit = fit_map(x, feedback, hyp, f0=last_f[-1] if last_f else None)
        last_f[:] = [fit.f_map]
        return -fit.log_evidence, -log_evidence_gradient(x, feedback, hyp, fit)

    starts = [np.concatenate([[math.log(initial.signal_std)], np.log(initial.lengthscales)])]
    for _ in range(restarts):
        starts.append(np.array([rng.uniform(*b) for b in bounds]))
    best: tuple[float, Array] | None = None
    for theta0 in starts:
        result = minimize(negative, np.clip(theta0, [b[0] for b in bounds],
                                            [b[1] for b in bounds]),
                          jac=True, method="L-BFGS-B", bounds=bounds,
                          options={"maxiter": max_iterations, "ftol": EVIDENCE_FTOL})
        if np.isfinite(result.fun) and (best is None or result.fun < best[0]):
            best = (float(result.fun), np.asarray(result.x))
    if best is None:
        raise RuntimeError("the evidence could not be evaluated at any start")
    hyp = unpack(best[1])
    fit = fit_map(x, feedback, hyp)
    return HyperparameterFit(hyp=hyp, fit=fit, restarts=restarts, log_evidence=fit.log_evidence)
