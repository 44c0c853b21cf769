"""The likelihood terms of the latent reward, and their derivatives.

The paper's model (Kupcsik, Hsu, Lee 2015, section "Learning the latent reward"; Chu &
Ghahramani 2005 for preferences): latent rewards f (n,) at the trial inputs X (n, D) and
the likelihood terms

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
e_k for a score): `_terms` builds C (n_terms, n + offsets) and what each term needs,
`term_log_likelihoods` gives (ℓ, ℓ', ℓ'') at u = C f, `_third_derivatives` ℓ''' and
`_likelihood_partials` the derivatives of ℓ, ℓ', ℓ'' in the likelihood parameters (the
cutpoints, log σ_p, log σ_a), which the evidence's gradient needs. The interval
probabilities of ties and ordinal scores, log P(lo < u + ε < hi), and their derivatives are
:mod:`app.learning.reward.interval`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.special import log_ndtr

from app.learning.reward.feedback import (
    N_SCORE_LEVELS,
    SCORE_MAX,
    SCORE_MIN,
    Array,
    Feedback,
    IntArray,
    score_levels,
)
from app.learning.reward.interval import (
    LOG_SQRT_2PI,
    _log_phi,
    interval_log_prob,
    interval_partials,
)

if TYPE_CHECKING:  # a type only: hyperparameters.py imports this module
    from app.learning.reward.hyperparameters import Hyperparameters

SQRT2 = math.sqrt(2.0)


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
    rater: IntArray | None = None  # who gave each term's answer (0 when not given)
    scale: Array | None = None  # each term's rater noise scale κ (None: 1 for every term)
    # which of the fit's κ each term's noise takes (`noise_groups`); its rater by default
    noise_group: IntArray | None = None

    def __post_init__(self) -> None:
        if self.level is None:
            object.__setattr__(self, "level", np.zeros(len(self.kind), dtype=np.int64))
        if self.rater is None:
            object.__setattr__(self, "rater", np.zeros(len(self.kind), dtype=np.int64))
        if self.noise_group is None:
            object.__setattr__(self, "noise_group", np.asarray(self.rater))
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
        return np.asarray(
            np.bincount(idx.ravel(), weights=(coef * v[:, None]).ravel(), minlength=self.n_latent),
            dtype=np.float64,
        )

    def curvature(self, weights: Array) -> Array:
        """W = Cᵀ diag(weights) C, dense (n, n)."""
        idx, coef = np.asarray(self.index), np.asarray(self.coef)
        n = self.n_latent
        flat = np.zeros(n * n)
        for p in (0, 1):
            for q in (0, 1):
                flat += np.bincount(
                    idx[:, p] * n + idx[:, q],
                    weights=weights * coef[:, p] * coef[:, q],
                    minlength=n * n,
                )
        return flat.reshape(n, n)


PREF, TIE, SCORE, ORDINAL = 0, 1, 2, 3


def n_offsets(fb: Feedback, hyp: Hyperparameters) -> int:
    """How many per-rater offset variables the latent vector carries (0 without offsets)."""
    return fb.n_raters if hyp.rater_offset_std is not None else 0


def n_noise_scales(fb: Feedback, hyp: Hyperparameters) -> int:
    """How many noise scales κ the raters' terms take: one per answering rater, or two
    (`hyp.rater_noise_by_kind`: its comparisons', then its scores')."""
    return fb.n_answering_raters * (2 if hyp.rater_noise_by_kind else 1)


def answered_noise_groups(fb: Feedback, hyp: Hyperparameters) -> IntArray:
    """The noise scales some term takes, in order (a rater who gave only scores has no
    comparisons' κ to fit: by kind, it is held at 1)."""
    counts = np.bincount(noise_groups(fb, hyp), minlength=n_noise_scales(fb, hyp))
    return np.nonzero(counts)[0]


def noise_groups(fb: Feedback, hyp: Hyperparameters) -> IntArray:
    """Which κ each term's noise takes (n_terms,), terms in `_terms`' order (preferences,
    ties, scores): its rater r, or with `hyp.rater_noise_by_kind` r for a comparison and
    n_answering_raters + r for a score."""
    rater = np.concatenate(
        [np.asarray(fb.preference_rater), np.asarray(fb.tie_rater), np.asarray(fb.score_rater)]
    ).astype(np.int64)
    if hyp.rater_noise_by_kind:
        rater[len(rater) - len(fb.score_index) :] += fb.n_answering_raters
    return rater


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
    rater = np.concatenate(
        [np.asarray(fb.preference_rater), np.asarray(fb.tie_rater), np.asarray(fb.score_rater)]
    ).astype(np.int64)
    group = noise_groups(fb, hyp)
    scale = None
    if hyp.rater_noise_scales is not None:
        kappa = np.asarray(hyp.rater_noise_scales)
        if len(kappa) != n_noise_scales(fb, hyp):
            per = " (by kind: comparisons', then scores')" if hyp.rater_noise_by_kind else ""
            raise ValueError(
                f"rater_noise_scales has {len(kappa)} values for {fb.n_answering_raters} "
                f"raters{per}"
            )
        scale = kappa[group]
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
    c = sparse.csr_matrix((coef[used], (np.nonzero(used)[0], index[used])), shape=(rows, n_latent))
    return _Terms(
        c=c,
        kind=kind,
        target=target,
        lo=lo,
        hi=hi,
        level=level,
        index=index,
        coef=coef,
        rater=rater,
        scale=scale,
        noise_group=group,
    )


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


def term_log_likelihoods(
    u: Array, terms: _Terms, hyp: Hyperparameters
) -> tuple[Array, Array, Array]:
    """(ℓ, dℓ/du, d²ℓ/du²), each (n_terms,), at the term values u = C f.

    Preferences: ℓ = log Φ(z), z = u/s, s = √2 σ_p; ℓ' = λ(z)/s, ℓ'' = −λ(z)(z + λ(z))/s²
    with λ = φ/Φ computed as exp(log φ − log Φ) (no overflow in the far tail).
    Ties: ℓ = log(Φ(h) − Φ(l)), h = (τ − u)/s, l = (−τ − u)/s, evaluated on the side of zero
    where both arguments are lower tails. Scores: ℓ = −(u − y)²/(2σ_a²) − log(σ_a √(2π)).
    Each term's noise is scaled by its rater's κ (`_Terms.scale`): s = √2 σ_p κ, σ_a κ.
    """
    noise = _Noise(terms, hyp)
    ell = np.zeros_like(u)
    d1 = np.zeros_like(u)
    d2 = np.zeros_like(u)

    pref = terms.kind == PREF
    if pref.any():
        s = noise.comparison_at(pref)
        z = u[pref] / s
        log_cdf = log_ndtr(z)
        lam = np.exp(_log_phi(z) - log_cdf)
        ell[pref] = log_cdf
        d1[pref] = lam / s
        d2[pref] = -lam * (z + lam) / s**2

    tie = terms.kind == TIE
    if tie.any():
        ell[tie], d1[tie], d2[tie] = interval_log_prob(
            u[tie], -hyp.tie_margin, hyp.tie_margin, noise.comparison_at(tie)
        )

    ordinal = terms.kind == ORDINAL
    if ordinal.any():
        ell[ordinal], d1[ordinal], d2[ordinal] = interval_log_prob(
            u[ordinal], terms.lo[ordinal], terms.hi[ordinal], noise.score_at(ordinal)
        )

    score = terms.kind == SCORE
    if score.any():
        sa = noise.score_at(score)
        var = sa**2
        resid = u[score] - terms.target[score]
        log_sa = math.log(sa) if isinstance(sa, float) else np.log(sa)
        ell[score] = -0.5 * resid**2 / var - log_sa - LOG_SQRT_2PI
        d1[score] = -resid / var
        d2[score] = -1.0 / var
    return ell, d1, d2


class _Noise:
    """Each term's comparison noise √2 σ_p κ and score noise σ_a κ: scalars when every κ is
    1 (the paper's model, computed exactly as before the scales existed), else (n_terms,)."""

    def __init__(self, terms: _Terms, hyp: Hyperparameters) -> None:
        self.scale = terms.scale
        self.comparison = SQRT2 * hyp.preference_noise_std
        self.score = hyp.score_noise_std

    def comparison_at(self, sel: npt.NDArray[np.bool_] | IntArray) -> Array | float:
        return self.comparison if self.scale is None else self.comparison * self.scale[sel]

    def score_at(self, sel: npt.NDArray[np.bool_] | IntArray) -> Array | float:
        return self.score if self.scale is None else self.score * self.scale[sel]


def _third_derivatives(u: Array, terms: _Terms, hyp: Hyperparameters) -> Array:
    """d³ℓ/du³ (n_terms,), analytic: preferences by λ' = −λ(z + λ), ties and ordinal scores
    by :func:`interval_partials`, 0 for Gaussian scores."""
    d3 = np.zeros_like(u)
    noise = _Noise(terms, hyp)
    pref = terms.kind == PREF
    if pref.any():
        s = noise.comparison_at(pref)
        z = u[pref] / s
        lam = np.exp(_log_phi(z) - log_ndtr(z))
        dlam = -lam * (z + lam)
        d3[pref] = -(dlam * (z + 2.0 * lam) + lam) / s**3
    tie = terms.kind == TIE
    if tie.any():
        d3[tie] = interval_partials(
            u[tie], -hyp.tie_margin, hyp.tie_margin, noise.comparison_at(tie)
        ).d3
    ordinal = terms.kind == ORDINAL
    if ordinal.any():
        d3[ordinal] = interval_partials(
            u[ordinal], terms.lo[ordinal], terms.hi[ordinal], noise.score_at(ordinal)
        ).d3
    return d3


def _likelihood_partials(
    u: Array,
    terms: _Terms,
    hyp: Hyperparameters,
    *,
    cutpoints: bool,
    preference_noise: bool,
    score_noise: bool,
    rater_noise: bool = False,
) -> list[tuple[Array, Array, Array]]:
    """Per likelihood parameter, (∂ℓ, ∂ℓ', ∂ℓ'') over the terms, each (n_terms,), in the order
    b_1..b_9 (the cutpoints themselves), log σ_p, log σ_a, then (`rater_noise`) one triple
    of every term's derivatives in the log of its own noise, log(κ_g σ): the caller sums it
    over each noise group's terms (`_Terms.noise_group`) for ∂/∂ log κ_g."""
    m = len(u)
    out: list[tuple[Array, Array, Array]] = []
    noise = _Noise(terms, hyp)
    ordinal = np.nonzero(terms.kind == ORDINAL)[0]
    if cutpoints:
        per = np.zeros((3, N_SCORE_LEVELS - 1, m))
        if len(ordinal):
            p = interval_partials(
                u[ordinal], terms.lo[ordinal], terms.hi[ordinal], noise.score_at(ordinal)
            )
            level = np.asarray(terms.level)[ordinal]
            has_lo, has_hi = level > 1, level < N_SCORE_LEVELS
            for row, (lo_v, hi_v) in enumerate(((p.lo, p.hi), (p.lo1, p.hi1), (p.lo2, p.hi2))):
                per[row, level[has_lo] - 2, ordinal[has_lo]] = lo_v[has_lo]
                per[row, level[has_hi] - 1, ordinal[has_hi]] = hi_v[has_hi]
        out.extend((per[0, k], per[1, k], per[2, k]) for k in range(N_SCORE_LEVELS - 1))
    pref_parts = [np.zeros(m) for _ in range(3)]
    if preference_noise or rater_noise:
        for kind, lo, hi in ((PREF, 0.0, np.inf), (TIE, -hyp.tie_margin, hyp.tie_margin)):
            sel = terms.kind == kind
            if sel.any():
                p = interval_partials(u[sel], lo, hi, noise.comparison_at(sel))
                pref_parts[0][sel], pref_parts[1][sel], pref_parts[2][sel] = (
                    p.log_s,
                    p.log_s1,
                    p.log_s2,
                )
    if preference_noise:
        out.append((pref_parts[0], pref_parts[1], pref_parts[2]))
    score_parts = [np.zeros(m) for _ in range(3)]
    if score_noise or rater_noise:
        if len(ordinal):
            p = interval_partials(
                u[ordinal], terms.lo[ordinal], terms.hi[ordinal], noise.score_at(ordinal)
            )
            score_parts[0][ordinal], score_parts[1][ordinal], score_parts[2][ordinal] = (
                p.log_s,
                p.log_s1,
                p.log_s2,
            )
        score = terms.kind == SCORE
        if score.any():  # ℓ = −r²/(2σ²) − log σ − ½ log 2π, r = u − y
            var = noise.score_at(score) ** 2
            resid = u[score] - terms.target[score]
            score_parts[0][score] = resid**2 / var - 1.0
            score_parts[1][score] = 2.0 * resid / var
            score_parts[2][score] = 2.0 / var
    if score_noise:
        out.append((score_parts[0], score_parts[1], score_parts[2]))
    if rater_noise:  # the two sets of terms are disjoint
        out.append(
            (
                pref_parts[0] + score_parts[0],
                pref_parts[1] + score_parts[1],
                pref_parts[2] + score_parts[2],
            )
        )
    return out
