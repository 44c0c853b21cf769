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
  cutpoints b (Chu & Ghahramani's ordinal regression), halves rounded up; b fixed (half-way
  between the levels) or learned on the evidence as b_1 = β_1, b_k = b_{k−1} + e^{β_k};
- optionally a per-rater offset o_r ~ N(0, σ_o²) added to f_k in that rater's scores (extra
  latent variables; with one rater it is the scores' unknown mean, which a zero-mean prior
  on raw 1-10 scores otherwise lacks).

"Can't tell" answers carry no information and are not terms at all.

Every term is a function of one linear functional u_t = c_tᵀ f (c_t = e_i − e_j for a pair,
e_k for a score), so the negative log posterior

    S(f) = −Σ_t ℓ_t(c_tᵀ f) + ½ fᵀ K⁻¹ f

has gradient ∇S = −Cᵀ ℓ' + K⁻¹ f and Hessian K⁻¹ + W with W = Cᵀ diag(−ℓ'') C ⪰ 0
(the paper's Λ). The MAP is found by Newton's method written without K⁻¹ (f = K α):
f_new = K (I + W K)⁻¹ (W f + Cᵀ ℓ'), with backtracking on S so every step decreases it;
computed as L B⁻¹ Lᵀ (W f + Cᵀ ℓ') with K = L Lᵀ and B = I + Lᵀ W L ⪰ I (one Cholesky a
step), whose factors the fit keeps for prediction and the evidence's gradient.

Hyperparameters maximise the Laplace evidence log Z = −S(f̂) − ½ log|I + K W| (each score
term's normaliser included) over σ_f and ℓ, and optionally the cutpoints, σ_p and σ_a, with
an analytic gradient (`log_evidence_gradient`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.linalg import cho_solve, lapack, solve_triangular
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
        if (len(cuts) != N_SCORE_LEVELS - 1 or not np.all(np.isfinite(cuts))
                or not np.all(np.diff(cuts) > 0)):
            raise ValueError(f"cutpoints must be {N_SCORE_LEVELS - 1} increasing values")
        if self.rater_offset_std is not None and not (
                math.isfinite(self.rater_offset_std) and self.rater_offset_std > 0):
            raise ValueError("rater_offset_std must be positive and finite (or None for no "
                             f"offsets), got {self.rater_offset_std}")
        for name in ("signal_std", "preference_noise_std", "score_noise_std", "tie_margin",
                     "jitter"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (np.all(np.isfinite(ls)) and np.all(ls > 0)):
            raise ValueError("lengthscales must be positive and finite")


@dataclass(frozen=True)
class _Terms:
    """All likelihood terms: C (n_terms, n) and what each term needs.

    Every row of C has at most two entries; `index` (n_terms, 2) and `coef` (n_terms, 2)
    hold them (column and coefficient, a zero coefficient pads a row with one entry), so
    C f, Cᵀ v, C M and W = Cᵀ diag(w) C need no sparse products. Both are derived from c
    when not given.
    """

    c: sparse.csr_matrix  # (n_terms, n_points + n_offsets); one or two entries a row
    kind: IntArray  # PREF, TIE, SCORE (Gaussian) or ORDINAL
    target: Array  # the score for Gaussian score terms
    lo: Array  # the interval of an ordinal score term (lower, upper cutpoint)
    hi: Array
    level: IntArray | None = None  # ordinal level 1..10 of an ORDINAL term, 0 otherwise
    index: IntArray | None = None
    coef: Array | None = None

    def __post_init__(self) -> None:
        if self.level is None:
            object.__setattr__(self, "level", np.zeros(len(self.kind), dtype=np.int64))
        if self.index is not None and self.coef is not None:
            return
        coo = sparse.coo_matrix(self.c)
        m = coo.shape[0]
        order = np.lexsort((coo.col, coo.row))
        rows, cols, vals = coo.row[order], coo.col[order], coo.data[order]
        if len(rows) and np.bincount(rows, minlength=m).max() > 2:
            raise ValueError("a likelihood term may involve at most two latent values")
        first = np.ones(len(rows), dtype=bool)
        first[1:] = rows[1:] != rows[:-1]
        slot = np.where(first, 0, 1)
        index = np.zeros((m, 2), dtype=np.int64)
        coef = np.zeros((m, 2))
        index[rows, slot] = cols
        coef[rows, slot] = vals
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "coef", coef)

    @property
    def n_latent(self) -> int:
        return int(self.c.shape[1])

    def apply(self, f: Array) -> Array:
        """u = C f (n_terms,) for f (n,), or C M (n_terms, k) for M (n, k)."""
        idx, coef = np.asarray(self.index), np.asarray(self.coef)
        if f.ndim == 1:
            return np.asarray(coef[:, 0] * f[idx[:, 0]] + coef[:, 1] * f[idx[:, 1]])
        return np.asarray(coef[:, 0, None] * f[idx[:, 0]] + coef[:, 1, None] * f[idx[:, 1]])

    def apply_t(self, v: Array) -> Array:
        """Cᵀ v (n,) for v (n_terms,)."""
        idx, coef = np.asarray(self.index), np.asarray(self.coef)
        return np.asarray(np.bincount(idx.ravel(), weights=(coef * v[:, None]).ravel(),
                                      minlength=self.n_latent), dtype=np.float64)

    def curvature(self, weights: Array) -> Array:
        """W = Cᵀ diag(weights) C, dense (n, n)."""
        idx, coef = np.asarray(self.index), np.asarray(self.coef)
        n = self.n_latent
        flat = np.zeros(n * n)
        for p in (0, 1):
            for q in (0, 1):
                flat += np.bincount(idx[:, p] * n + idx[:, q],
                                    weights=weights * coef[:, p] * coef[:, q], minlength=n * n)
        return flat.reshape(n, n)


PREF, TIE, SCORE, ORDINAL = 0, 1, 2, 3


def score_levels(values: Array) -> IntArray:
    """Scores as ordinal levels 1..10, halves rounded up (6.5 -> 7, 9.5 -> 10)."""
    return np.floor(np.asarray(values, dtype=np.float64) + 0.5).astype(np.int64)


def n_offsets(fb: Feedback, hyp: Hyperparameters) -> int:
    """How many per-rater offset variables the latent vector carries (0 without offsets)."""
    return fb.n_raters if hyp.rater_offset_std is not None else 0


def cutpoints_from_params(params: Array) -> Array:
    """Ordered cutpoints b (9,) from unconstrained β (9,): b_1 = β_1, b_k = b_{k−1} + e^{β_k}.

    Any β gives strictly increasing cutpoints, so an optimiser over β needs no constraint.
    """
    beta = np.asarray(params, dtype=np.float64).reshape(-1)
    if len(beta) != N_SCORE_LEVELS - 1 or not np.all(np.isfinite(beta)):
        raise ValueError(f"cutpoint parameters must be {N_SCORE_LEVELS - 1} finite values")
    return np.asarray(beta[0] + np.concatenate([[0.0], np.cumsum(np.exp(beta[1:]))]))


def cutpoint_params(cutpoints: Array) -> Array:
    """The inverse of :func:`cutpoints_from_params`: β = (b_1, log(b_2 − b_1), ...)."""
    b = np.asarray(cutpoints, dtype=np.float64).reshape(-1)
    if len(b) != N_SCORE_LEVELS - 1 or not np.all(np.diff(b) > 0):
        raise ValueError(f"cutpoints must be {N_SCORE_LEVELS - 1} increasing values")
    return np.concatenate([[b[0]], np.log(np.diff(b))])


def _cutpoint_jacobian(params: Array) -> Array:
    """∂b_k/∂β_j (9, 9): 1 in column 0, e^{β_j} for k ≥ j ≥ 1, 0 above the diagonal."""
    m = N_SCORE_LEVELS - 1
    jac = np.tril(np.ones((m, m))) * np.concatenate([[1.0], np.exp(params[1:])])[None, :]
    jac[:, 0] = 1.0
    return jac


def _terms(fb: Feedback, hyp: Hyperparameters) -> _Terms:
    """One row per likelihood term. A rater's score sees f_k + o_r when offsets are on:
    the offsets o (n_raters,) are extra latent variables with prior N(0, σ_o² I)."""
    n = fb.n_points
    n_latent = n + n_offsets(fb, hyp)
    rows = fb.n_terms
    index = np.zeros((rows, 2), dtype=np.int64)
    coef = np.zeros((rows, 2))
    kind = np.zeros(rows, dtype=np.int64)
    target = np.zeros(rows)
    lo = np.full(rows, -np.inf)
    hi = np.full(rows, np.inf)
    level = np.zeros(rows, dtype=np.int64)
    r = 0
    for a, b, k in ((fb.preferred, fb.other, PREF), (fb.tie_a, fb.tie_b, TIE)):
        idx = np.arange(r, r + len(a))
        index[idx, 0], index[idx, 1] = a, b
        coef[idx, 0], coef[idx, 1] = 1.0, -1.0
        kind[idx] = k
        r += len(a)
    idx = np.arange(r, r + len(fb.score_index))
    index[idx, 0] = fb.score_index
    coef[idx, 0] = 1.0
    if hyp.rater_offset_std is not None:
        index[idx, 1] = n + np.asarray(fb.score_rater)
        coef[idx, 1] = 1.0
    if hyp.score_model == "gaussian":
        kind[idx] = SCORE
        target[idx] = fb.score_value
    else:
        if fb.score_range != (SCORE_MIN, SCORE_MAX):
            raise ValueError("the ordinal score model needs scores on the 1-10 scale")
        kind[idx] = ORDINAL
        level[idx] = score_levels(fb.score_value)
        lo[idx], hi[idx] = _level_edges(level[idx], hyp.cutpoints)
    used = coef != 0
    c = sparse.csr_matrix((coef[used], (np.nonzero(used)[0], index[used])),
                          shape=(rows, n_latent))
    return _Terms(c=c, kind=kind, target=target, lo=lo, hi=hi, level=level, index=index,
                  coef=coef)


def _level_edges(level: IntArray, cutpoints: Array) -> tuple[Array, Array]:
    """(lower, upper) cutpoint of each ordinal level 1..10 (−∞ below 1, +∞ above 10)."""
    edges = np.concatenate([[-np.inf], cutpoints, [np.inf]])
    return edges[level - 1], edges[level]


def _with_cutpoints(terms: _Terms, cutpoints: Array) -> _Terms:
    """The same terms with the ordinal intervals moved to new cutpoints."""
    ordinal = terms.kind == ORDINAL
    lo, hi = terms.lo.copy(), terms.hi.copy()
    lo[ordinal], hi[ordinal] = _level_edges(np.asarray(terms.level)[ordinal], cutpoints)
    return replace(terms, lo=lo, hi=hi)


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


def _interval_log_p(u: Array, lo: Array | float, hi: Array | float, s: float
                    ) -> tuple[Array, Array, Array]:
    """(log P, a, b) of P = Φ(b) − Φ(a), a = (lo − u)/s, b = (hi − u)/s, in log space."""
    lo_arr = np.broadcast_to(np.asarray(lo, dtype=np.float64), u.shape)
    hi_arr = np.broadcast_to(np.asarray(hi, dtype=np.float64), u.shape)
    a = (lo_arr - u) / s
    b = (hi_arr - u) / s
    upper = a > 0
    big = np.where(upper, -a, b)
    small = np.where(upper, -b, a)
    log_big = log_ndtr(big)
    log_p = log_big + np.log1p(-np.exp(log_ndtr(small) - log_big))
    return log_p, a, b


def interval_log_prob(u: Array, lo: Array | float, hi: Array | float, s: float
                      ) -> tuple[Array, Array, Array]:
    """log P(lo < u + ε < hi), ε ~ N(0, s²), and its first two derivatives in u.

    P = Φ(b) − Φ(a), a = (lo − u)/s, b = (hi − u)/s (lo may be −∞, hi +∞). Evaluated on
    the side where both arguments are lower tails (Φ(b) − Φ(a) = Φ(−a) − Φ(−b)), so that
    neither the difference nor its logarithm loses precision far from the interval.
    dP/du = (φ(a) − φ(b))/s,  d²P/du² = (a φ(a) − b φ(b))/s²; both divided by P in log space.
    The log of an interval probability of a log-concave density is concave in u.
    """
    log_p, a, b = _interval_log_p(u, lo, hi, s)
    r_a, a_r_a = _density_ratios(a, log_p)
    r_b, b_r_b = _density_ratios(b, log_p)
    d1 = (r_a - r_b) / s
    d2 = (a_r_a - b_r_b) / s**2 - d1**2
    return log_p, d1, d2


@dataclass(frozen=True)
class IntervalPartials:
    """Derivatives of ℓ = log(Φ(b) − Φ(a)), a = (lo − u)/s, b = (hi − u)/s, each (k,).

    d3 = ∂³ℓ/∂u³; for p in (lo, hi, log s): p = ∂ℓ/∂p, p1 = ∂ℓ'/∂p, p2 = ∂ℓ''/∂p, with ′
    the derivative in u.
    """

    d3: Array
    lo: Array
    lo1: Array
    lo2: Array
    hi: Array
    hi1: Array
    hi2: Array
    log_s: Array
    log_s1: Array
    log_s2: Array


def interval_partials(u: Array, lo: Array | float, hi: Array | float, s: float
                      ) -> IntervalPartials:
    """Third derivative in u and the derivatives in (lo, hi, log s) of ℓ, ℓ', ℓ''.

    With ψ_a = φ(a)/P, ψ_b = φ(b)/P (log space) the partials in (a, b) are
      ℓ_a = −ψ_a, ℓ_b = ψ_b, ℓ_aa = aψ_a − ψ_a², ℓ_ab = ψ_aψ_b, ℓ_bb = −bψ_b − ψ_b²,
      ℓ_aaa = ψ_a(1 − a²) + 3aψ_a² − 2ψ_a³, ℓ_aab = ψ_aψ_b(2ψ_a − a),
      ℓ_abb = −ψ_aψ_b(2ψ_b + b), ℓ_bbb = ψ_b(b² − 1) + 3bψ_b² + 2ψ_b³,
    and the chain rule through ∂a/∂u = ∂b/∂u = −1/s, ∂a/∂lo = ∂b/∂hi = 1/s,
    ∂a/∂log s = −a, ∂b/∂log s = −b gives ℓ' = −(ℓ_a + ℓ_b)/s, ℓ'' = T/s² with
    T = ℓ_aa + 2ℓ_ab + ℓ_bb, ℓ''' = −(ℓ_aaa + 3ℓ_aab + 3ℓ_abb + ℓ_bbb)/s³, and so on.
    An infinite end contributes nothing (ψ and every power of a times ψ vanish there).
    """
    log_p, a, b = _interval_log_p(u, lo, hi, s)
    pa, _ = _density_ratios(a, log_p)
    pb, _ = _density_ratios(b, log_p)
    af = np.where(np.isfinite(a), a, 0.0)  # ψ = 0 at an infinite end: products vanish
    bf = np.where(np.isfinite(b), b, 0.0)
    la, lb = -pa, pb
    laa, lab, lbb = af * pa - pa**2, pa * pb, -bf * pb - pb**2
    laaa = pa * (1.0 - af**2) + 3.0 * af * pa**2 - 2.0 * pa**3
    laab = pa * pb * (2.0 * pa - af)
    labb = -pa * pb * (2.0 * pb + bf)
    lbbb = pb * (bf**2 - 1.0) + 3.0 * bf * pb**2 + 2.0 * pb**3
    t = laa + 2.0 * lab + lbb
    t_a = laaa + 2.0 * laab + labb
    t_b = laab + 2.0 * labb + lbbb
    return IntervalPartials(
        d3=-(laaa + 3.0 * laab + 3.0 * labb + lbbb) / s**3,
        lo=la / s, lo1=-(laa + lab) / s**2, lo2=t_a / s**3,
        hi=lb / s, hi1=-(lab + lbb) / s**2, hi2=t_b / s**3,
        log_s=-(af * la + bf * lb),
        log_s1=((la + lb) + af * (laa + lab) + bf * (lab + lbb)) / s,
        log_s2=-(2.0 * t + af * t_a + bf * t_b) / s**2)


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
        k_star[:len(self.x)] = kernels.se_ard(self.x, x_new, self.hyp.signal_std,
                                              self.hyp.lengthscales)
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


def negative_log_posterior(f: Array, alpha: Array, terms: _Terms, hyp: Hyperparameters
                           ) -> float:
    """S(f) = −Σ ℓ_t(c_tᵀ f) + ½ fᵀ α with α = K⁻¹ f."""
    ell, _, _ = term_log_likelihoods(terms.apply(f), terms, hyp)
    return float(-ell.sum() + 0.5 * f @ alpha)


def fit_map(x: Array, feedback: Feedback, hyp: Hyperparameters, *, f0: Array | None = None,
            tol: float = 1e-6, max_iterations: int = 100) -> LaplaceFit:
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


def _laplace(x: Array, k: Array, terms: _Terms, hyp: Hyperparameters, *,
             f0: Array | None, tol: float, max_iterations: int,
             f0_alternative: Array | None = None) -> LaplaceFit:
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
    return LaplaceFit(x=x, hyp=hyp, f_map=f, alpha=alpha, w=_curvature(terms, d2), k=k,
                      objective=objective, log_evidence=-objective - 0.5 * logdet,
                      newton_iterations=iterations, chol_k=chol_k, chol_b=chol_b)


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


def _third_derivatives(u: Array, terms: _Terms, hyp: Hyperparameters) -> Array:
    """d³ℓ/du³ (n_terms,), analytic: preferences by λ' = −λ(z + λ), ties and ordinal scores
    by :func:`interval_partials`, 0 for Gaussian scores."""
    d3 = np.zeros_like(u)
    s = SQRT2 * hyp.preference_noise_std
    pref = terms.kind == PREF
    if pref.any():
        z = u[pref] / s
        lam = np.exp(_log_phi(z) - log_ndtr(z))
        dlam = -lam * (z + lam)
        d3[pref] = -(dlam * (z + 2.0 * lam) + lam) / s**3
    tie = terms.kind == TIE
    if tie.any():
        d3[tie] = interval_partials(u[tie], -hyp.tie_margin, hyp.tie_margin, s).d3
    ordinal = terms.kind == ORDINAL
    if ordinal.any():
        d3[ordinal] = interval_partials(u[ordinal], terms.lo[ordinal], terms.hi[ordinal],
                                        hyp.score_noise_std).d3
    return d3


def _likelihood_partials(u: Array, terms: _Terms, hyp: Hyperparameters, *, cutpoints: bool,
                         preference_noise: bool, score_noise: bool
                         ) -> list[tuple[Array, Array, Array]]:
    """Per likelihood parameter, (∂ℓ, ∂ℓ', ∂ℓ'') over the terms, each (n_terms,), in the order
    b_1..b_9 (the cutpoints themselves), log σ_p, log σ_a."""
    m = len(u)
    out: list[tuple[Array, Array, Array]] = []
    ordinal = np.nonzero(terms.kind == ORDINAL)[0]
    if cutpoints:
        per = np.zeros((3, N_SCORE_LEVELS - 1, m))
        if len(ordinal):
            p = interval_partials(u[ordinal], terms.lo[ordinal], terms.hi[ordinal],
                                  hyp.score_noise_std)
            level = np.asarray(terms.level)[ordinal]
            has_lo, has_hi = level > 1, level < N_SCORE_LEVELS
            for row, (lo_v, hi_v) in enumerate(((p.lo, p.hi), (p.lo1, p.hi1),
                                                (p.lo2, p.hi2))):
                per[row, level[has_lo] - 2, ordinal[has_lo]] = lo_v[has_lo]
                per[row, level[has_hi] - 1, ordinal[has_hi]] = hi_v[has_hi]
        out.extend((per[0, k], per[1, k], per[2, k]) for k in range(N_SCORE_LEVELS - 1))
    if preference_noise:
        s = SQRT2 * hyp.preference_noise_std
        parts = [np.zeros(m) for _ in range(3)]
        for kind, lo, hi in ((PREF, 0.0, np.inf), (TIE, -hyp.tie_margin, hyp.tie_margin)):
            sel = terms.kind == kind
            if sel.any():
                p = interval_partials(u[sel], lo, hi, s)
                parts[0][sel], parts[1][sel], parts[2][sel] = p.log_s, p.log_s1, p.log_s2
        out.append((parts[0], parts[1], parts[2]))
    if score_noise:
        parts = [np.zeros(m) for _ in range(3)]
        if len(ordinal):
            p = interval_partials(u[ordinal], terms.lo[ordinal], terms.hi[ordinal],
                                  hyp.score_noise_std)
            parts[0][ordinal], parts[1][ordinal], parts[2][ordinal] = (
                p.log_s, p.log_s1, p.log_s2)
        score = terms.kind == SCORE
        if score.any():  # ℓ = −r²/(2σ²) − log σ − ½ log 2π, r = u − y
            var = hyp.score_noise_std**2
            resid = u[score] - terms.target[score]
            parts[0][score] = resid**2 / var - 1.0
            parts[1][score] = 2.0 * resid / var
            parts[2][score] = 2.0 / var
        out.append((parts[0], parts[1], parts[2]))
    return out


def log_evidence_gradient(x: Array, feedback: Feedback, hyp: Hyperparameters,
                          fit: LaplaceFit | None = None, *, cutpoints: bool = False,
                          preference_noise: bool = False, score_noise: bool = False
                          ) -> Array:
    """∂ log Z / ∂θ of the Laplace evidence: θ = (log σ_f, log ℓ_1..D) (1 + D,), followed by
    the cutpoint parameters β (9,) of :func:`cutpoints_from_params` when `cutpoints`, then
    log σ_p when `preference_noise`, then log σ_a when `score_noise` (each held otherwise).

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
    fit = fit or _laplace(np.asarray(x, dtype=np.float64),
                          prior_covariance(np.asarray(x, dtype=np.float64), hyp,
                                           n_offsets(feedback, hyp)),
                          terms, hyp, f0=None, tol=1e-6, max_iterations=100)
    return _evidence_gradient(fit, terms, cutpoints=cutpoints,
                              preference_noise=preference_noise, score_noise=score_noise)


def _evidence_gradient(fit: LaplaceFit, terms: _Terms, *, cutpoints: bool = False,
                       preference_noise: bool = False, score_noise: bool = False) -> Array:
    """:func:`log_evidence_gradient` on a fit and its terms."""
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
        return np.asarray(chol_k @ cho_solve((chol_b, True), chol_k.T @ vec,
                                             check_finite=False))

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
    if cutpoints or preference_noise or score_noise:
        w_vec = terms.apply(sigma_s)
        lik = [float(np.sum(p0 + 0.5 * v * p2 + w_vec * p1)) for p0, p1, p2 in
               _likelihood_partials(u, terms, hyp, cutpoints=cutpoints,
                                    preference_noise=preference_noise,
                                    score_noise=score_noise)]
        if cutpoints:
            beta = cutpoint_params(hyp.cutpoints)
            parts.append(_cutpoint_jacobian(beta).T @ np.asarray(lik[:N_SCORE_LEVELS - 1]))
            lik = lik[N_SCORE_LEVELS - 1:]
        parts.append(np.asarray(lik))
    return np.concatenate(parts)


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
    kg, kxg, kx2g = prods[:, 0], prods[:, 1:1 + dim], prods[:, 1 + dim:]
    weights = step[1:] / fit.hyp.lengthscales**2
    # (K ⊙ (x_a − x_b)²) g = x² ⊙ K g − 2 x ⊙ K (x ⊙ g) + K (x² ⊙ g), per dimension
    k_delta_g = np.zeros(len(fit.k))
    k_delta_g[:n] = 2.0 * step[0] * kg + (xc**2 * kg[:, None] - 2.0 * xc * kxg + kx2g) @ weights
    inner = solve_triangular(chol_k, k_delta_g, lower=True, check_finite=False)
    return np.asarray(fit.f_map + chol_k @ cho_solve((chol_b, True), inner, check_finite=False))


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
# Learned likelihood parameters (only when asked for): the first cutpoint, the log gaps
# between cutpoints (levels 0.05 .. 20 apart on the 1-10 scale), log σ_p and log σ_a.
BOUNDS_FIRST_CUTPOINT = (-30.0, 30.0)
LOG_BOUNDS_CUTPOINT_GAP = (math.log(0.05), math.log(20.0))
LOG_BOUNDS_NOISE = (math.log(1e-3), math.log(50.0))


def fit_hyperparameters(x: Array, feedback: Feedback, initial: Hyperparameters, *,
                        rng: np.random.Generator, restarts: int = 3,
                        max_iterations: int = 50, learn_cutpoints: bool = False,
                        learn_preference_noise: bool = False,
                        learn_score_noise: bool = False,
                        cutpoint_gap_prior_std: float | None = None,
                        lengthscale_prior: tuple[float, float] | None = None,
                        f0: Array | None = None) -> HyperparameterFit:
    """Maximise the Laplace evidence by L-BFGS-B with the analytic gradient.

    Always over (log σ_f, log ℓ); with `learn_cutpoints` also over the ordinal cutpoints
    (ordered by construction, :func:`cutpoints_from_params`; needs score_model "ordinal"),
    with `learn_preference_noise` over log σ_p, with `learn_score_noise` over log σ_a (the
    evidence then includes each score term's normaliser, as it always does here). Starts
    from `initial` (the warm start: pass the previous fit) and `restarts` random starts of
    (σ_f, ℓ) drawn inside the bounds, the learned likelihood parameters starting from
    `initial` in every start. Everything not learned (τ, jitter, score model, rater offsets,
    and by default σ_p, σ_a and the cutpoints) stays as in `initial`. f0 (n + offsets,)
    warm-starts the first MAP (for example the previous MAP, padded for new trials).

    cutpoint_gap_prior_std (with `learn_cutpoints`): a prior log(b_k − b_{k−1}) ~ N(0, σ²)
    on the gaps between cutpoints (median one level, as the fixed cutpoints), maximising
    log Z + log p(β) instead of log Z alone (type-II MAP). Levels nobody used otherwise
    let their gaps collapse or grow to the bounds. None: the evidence alone.

    lengthscale_prior (median m, log-std v): a prior log ℓ_d ~ N(log m, v²) on every
    lengthscale, maximising log Z + Σ_d log p(ℓ_d) (type-II MAP). With few trials in many
    dimensions the evidence alone tends to pick a few short lengthscales that fit the
    noise of individual trials (automatic relevance determination overfits); the prior
    keeps such a choice only where the evidence for it is strong. None: the evidence alone.
    """
    from scipy.optimize import minimize

    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) != feedback.n_points:
        raise ValueError(f"x must have shape ({feedback.n_points}, D), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("inputs must be finite")
    if learn_cutpoints and initial.score_model != "ordinal":
        raise ValueError("learn_cutpoints needs score_model 'ordinal'")
    if cutpoint_gap_prior_std is not None and not (
            math.isfinite(cutpoint_gap_prior_std) and cutpoint_gap_prior_std > 0):
        raise ValueError("cutpoint_gap_prior_std must be positive and finite (or None)")
    if lengthscale_prior is not None:
        median, log_std = lengthscale_prior
        if not (math.isfinite(median) and median > 0 and math.isfinite(log_std)
                and log_std > 0):
            raise ValueError("lengthscale_prior must be (median > 0, log-std > 0), finite, "
                             f"got {lengthscale_prior!r}")
    dim = len(initial.lengthscales)
    gap_slice = slice(2 + dim, 1 + dim + N_SCORE_LEVELS - 1)  # the log gaps inside θ
    bounds = [LOG_BOUNDS_SIGNAL] + [LOG_BOUNDS_LENGTHSCALE] * dim
    start_lik: list[float] = []
    if learn_cutpoints:
        beta0 = cutpoint_params(initial.cutpoints)
        bounds += [BOUNDS_FIRST_CUTPOINT] + [LOG_BOUNDS_CUTPOINT_GAP] * (N_SCORE_LEVELS - 2)
        start_lik += list(beta0)
    if learn_preference_noise:
        bounds.append(LOG_BOUNDS_NOISE)
        start_lik.append(math.log(initial.preference_noise_std))
    if learn_score_noise:
        bounds.append(LOG_BOUNDS_NOISE)
        start_lik.append(math.log(initial.score_noise_std))
    low = np.array([b[0] for b in bounds])
    high = np.array([b[1] for b in bounds])
    n_off = n_offsets(feedback, initial)
    base_terms = _terms(feedback, initial)

    def unpack(theta: Array) -> Hyperparameters:
        rest = list(theta[1 + dim:])
        cuts = initial.cutpoints
        if learn_cutpoints:
            cuts = cutpoints_from_params(np.asarray(rest[:N_SCORE_LEVELS - 1]))
            rest = rest[N_SCORE_LEVELS - 1:]
        sp = math.exp(rest.pop(0)) if learn_preference_noise else initial.preference_noise_std
        sa = math.exp(rest.pop(0)) if learn_score_noise else initial.score_noise_std
        return replace(initial, signal_std=float(np.exp(theta[0])),
                       lengthscales=np.exp(theta[1:1 + dim]), preference_noise_std=sp,
                       score_noise_std=sa, cutpoints=cuts)

    last_f: list[Array] = [] if f0 is None else [np.asarray(f0, dtype=np.float64)]
    last: list[tuple[Array, LaplaceFit]] = []  # the previous evaluation's (θ, fit)
    best_fit: list[tuple[Array, LaplaceFit, float]] = []  # (θ, fit, objective) at the best θ

    def evaluate(theta: Array) -> tuple[LaplaceFit, _Terms]:
        hyp = unpack(theta)
        terms = _with_cutpoints(base_terms, hyp.cutpoints) if learn_cutpoints else base_terms
        k = prior_covariance(x, hyp, n_off)
        predicted = (_predict_map(last[0][1], theta[:1 + dim] - last[0][0][:1 + dim])
                     if last else None)
        fit = _laplace(x, k, terms, hyp, f0=last_f[-1] if last_f else None, tol=1e-6,
                       max_iterations=100, f0_alternative=predicted)
        return fit, terms

    def negative(theta: Array) -> tuple[float, Array]:
        fit, terms = evaluate(theta)
        last_f[:] = [fit.f_map]  # the next evaluation's Newton starts next to it
        last[:] = [(np.array(theta, copy=True), fit)]
        grad = _evidence_gradient(fit, terms, cutpoints=learn_cutpoints,
                                  preference_noise=learn_preference_noise,
                                  score_noise=learn_score_noise)
        value = fit.log_evidence
        if learn_cutpoints and cutpoint_gap_prior_std is not None:
            gaps = theta[gap_slice]
            value -= 0.5 * float(np.sum(gaps**2)) / cutpoint_gap_prior_std**2
            grad[gap_slice] -= gaps / cutpoint_gap_prior_std**2
        if lengthscale_prior is not None:
            centred = theta[1:1 + dim] - math.log(lengthscale_prior[0])
            value -= 0.5 * float(np.sum(centred**2)) / lengthscale_prior[1]**2
            grad[1:1 + dim] -= centred / lengthscale_prior[1]**2
        if np.isfinite(value) and (not best_fit or value > best_fit[0][2]):
            best_fit[:] = [(np.array(theta, copy=True), fit, value)]
        return -value, -grad

    starts = [np.concatenate([[math.log(initial.signal_std)], np.log(initial.lengthscales),
                              start_lik])]
    for _ in range(restarts):
        kernel = [rng.uniform(*b) for b in bounds[:1 + dim]]
        starts.append(np.concatenate([kernel, start_lik]))
    best: tuple[float, Array] | None = None
    for theta0 in starts:
        result = minimize(negative, np.clip(theta0, low, high), jac=True, method="L-BFGS-B",
                          bounds=bounds,
                          options={"maxiter": max_iterations, "ftol": EVIDENCE_FTOL})
        if np.isfinite(result.fun) and (best is None or result.fun < best[0]):
            best = (float(result.fun), np.asarray(result.x))
    if best is None:
        raise RuntimeError("the evidence could not be evaluated at any start")
    hyp = unpack(best[1])
    if best_fit and np.array_equal(best_fit[0][0], best[1]):
        fit = best_fit[0][1]  # the optimum was evaluated: no refit
    else:
        fit, _ = evaluate(best[1])
    return HyperparameterFit(hyp=hyp, fit=fit, restarts=restarts, log_evidence=fit.log_evidence)
