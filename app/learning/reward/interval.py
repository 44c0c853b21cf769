"""log P(lo < u + ε < hi) for Gaussian noise ε ~ N(0, s²), and its partial derivatives.

The interval terms of :mod:`app.learning.reward.likelihood` ("equal" answers, lo = −τ,
hi = τ, s = √2 σ_p; ordinal scores, (lo, hi) the level's cutpoints, s = σ_a; and a
preference's derivative in log σ_p, the interval (0, ∞)) are one function of the term
values u (n,), the interval ends lo, hi ((n,) or scalars; lo may be −∞, hi +∞) and the
noise scale s > 0, all in the units of the latent reward (dimensionless, on the scores'
1-10 scale):

  ℓ(u) = log P = log(Φ(b) − Φ(a)),  a = (lo − u)/s,  b = (hi − u)/s,

with Φ, φ the standard normal distribution and density. `interval_log_prob` gives
(ℓ, ∂ℓ/∂u, ∂²ℓ/∂u²), each (n,); `interval_partials` gives ∂³ℓ/∂u³ and the derivatives of
ℓ, ℓ', ℓ'' in (lo, hi, log s) as an `IntervalPartials`, which the evidence's gradient in
the cutpoints and the noise scales needs. Everything is evaluated in log space, on the
side where both arguments are lower tails, so it stays accurate far from the interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr

from app.learning.reward.feedback import Array

LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _log_phi(z: Array) -> Array:
    """log of the standard normal density."""
    return -0.5 * z**2 - LOG_SQRT_2PI


def _density_ratios(z: Array, log_p: Array) -> tuple[Array, Array]:
    """(φ(z)/P, z φ(z)/P), both 0 where z is infinite (an open end of the interval)."""
    ratio = np.zeros_like(z)
    finite = np.isfinite(z)
    ratio[finite] = np.exp(_log_phi(z[finite]) - log_p[finite])
    z_ratio = np.zeros_like(z)
    z_ratio[finite] = z[finite] * ratio[finite]
    return ratio, z_ratio


def _interval_log_p(
    u: Array, lo: Array | float, hi: Array | float, s: Array | float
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


def interval_log_prob(
    u: Array, lo: Array | float, hi: Array | float, s: Array | float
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


def interval_partials(
    u: Array, lo: Array | float, hi: Array | float, s: Array | float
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
        lo=la / s,
        lo1=-(laa + lab) / s**2,
        lo2=t_a / s**3,
        hi=lb / s,
        hi1=-(lab + lbb) / s**2,
        hi2=t_b / s**3,
        log_s=-(af * la + bf * lb),
        log_s1=((la + lb) + af * (laa + lab) + bf * (lab + lbb)) / s,
        log_s2=-(2.0 * t + af * t_a + bf * t_b) / s**2,
    )
