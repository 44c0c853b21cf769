"""One joint sample of the Laplace posterior's latent rewards at new inputs.

The authors' toy-task code scores the policy update's artificial samples with ONE draw
f* ~ N(μ*, Σ*) of the latent rewards at all of them jointly, not with the posterior mean
(Kupcsik, Hsu, Lee 2015; docs/sources.md). μ*, Σ* are `LaplaceFit.predict_joint`'s:
Σ* = K** − K*ᵀ (I + W K)⁻¹ W K*. Pure numpy.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.learning.reward.laplace import LaplaceFit

FloatArray = npt.NDArray[np.float64]


def joint_posterior_sample(
    fit: LaplaceFit, x: FloatArray, rng: np.random.Generator, max_jitter_steps: int = 6
) -> FloatArray:
    """One draw f* ~ N(μ*, Σ*) of the latent rewards at x (m, D), jointly over the m points.

    f* = μ* + L z with z ~ N(0, I_m) and L the Cholesky factor of Σ* + δ I; δ starts at the
    GP's jitter and grows tenfold while the factorisation fails (Σ* is PSD only up to
    rounding). After `max_jitter_steps` failures the factor comes from the eigendecomposition
    with negative eigenvalues set to 0. Exactly m standard normals are drawn from rng
    either way.
    """
    mean, cov = fit.predict_joint(x)
    z = rng.standard_normal(len(mean))
    jitter = fit.hyp.jitter
    for _ in range(max_jitter_steps):
        try:
            chol = np.linalg.cholesky(cov + jitter * np.eye(len(mean)))
        except np.linalg.LinAlgError:
            jitter *= 10.0
            continue
        return np.asarray(mean + chol @ z)
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    return np.asarray(mean + eigenvectors @ (np.sqrt(np.maximum(eigenvalues, 0.0)) * z))
