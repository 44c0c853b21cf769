"""Squared-exponential ARD kernel over normalised inputs.

k(x, x') = σ_f² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²)   (Rasmussen & Williams 2006, eq. 5.1)

Inputs are normalised to [0, 1] per dimension by :func:`normalise` with the box they live in,
so one set of lengthscales means the same thing for every parameter of ω and the context.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def normalise(x: npt.ArrayLike, low: npt.ArrayLike, high: npt.ArrayLike) -> Array:
    """Map points (n, D) from the box [low, high] (D,) to [0, 1]^D."""
    x_arr = np.atleast_2d(np.asarray(x, dtype=np.float64))
    low_arr = np.asarray(low, dtype=np.float64)
    span = np.asarray(high, dtype=np.float64) - low_arr
    if x_arr.shape[1] != span.shape[0]:
        raise ValueError(f"points have {x_arr.shape[1]} dimensions, the box {span.shape[0]}")
    if np.any(span <= 0):
        raise ValueError("every box dimension needs high > low")
    return (x_arr - low_arr) / span


def squared_distances(a: Array, b: Array, lengthscales: Array) -> Array:
    """Σ_d (a_d − b_d)² / ℓ_d² for a (n, D), b (m, D): shape (n, m)."""
    sa = a / lengthscales
    sb = b / lengthscales
    d2 = np.sum(sa**2, axis=1)[:, None] + np.sum(sb**2, axis=1)[None, :] - 2.0 * sa @ sb.T
    return np.maximum(d2, 0.0)


def se_ard(a: Array, b: Array, signal_std: float, lengthscales: Array) -> Array:
    """Kernel matrix (n, m) of the squared-exponential ARD kernel."""
    return signal_std**2 * np.exp(-0.5 * squared_distances(a, b, lengthscales))


def se_ard_gradients(x: Array, signal_std: float, lengthscales: Array) -> tuple[Array, Array]:
    """K (n, n) and ∂K/∂(log σ_f, log ℓ_1..D) as an array (1 + D, n, n).

    ∂K/∂log σ_f = 2K;  ∂K/∂log ℓ_d = K ⊙ (x_d − x_d')² / ℓ_d².
    """
    k = se_ard(x, x, signal_std, lengthscales)
    grads = np.empty((1 + x.shape[1], *k.shape))
    grads[0] = 2.0 * k
    for d in range(x.shape[1]):
        diff = (x[:, d][:, None] - x[:, d][None, :]) / lengthscales[d]
        grads[1 + d] = k * diff**2
    return k, grads
