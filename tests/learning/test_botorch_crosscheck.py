"""Our preference GP against an independent implementation: BoTorch's PairwiseGP.

Preference-only data, held hyperparameters, the same kernel and the same noise convention:

- BoTorch's PairwiseProbitLikelihood is P(v ≻ u) = Φ((f_v − f_u)/√2) ("the noise term is
  fixed at 1"), which is ours, Φ((f_i − f_j)/(√2 σ_p)), with σ_p = 1;
- its kernel is ScaleKernel(RBFKernel): σ_f² exp(−½ Σ_d (x_d − x'_d)²/ℓ_d²), ours;
- it adds jitter only when K is not positive definite: ours gets a negligible 1e-10;
- its prior mean is a constant 0 that is not optimised, as ours;
- it clamps z = (f_v − f_u)/√2 to ±3 inside the likelihood's gradient and Hessian, so the
  data here keep every |z| at the MAP below 3, where both likelihoods are the same function.

BoTorch finds the MAP with scipy's fsolve on the gradient; ours by damped Newton. The test
skips when botorch (and torch) are not installed, as in CI.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.learning import reward
from app.learning.reward import Feedback, Hyperparameters

torch = pytest.importorskip("torch")
pytest.importorskip("botorch")

from botorch.models.pairwise_gp import PairwiseGP  # noqa: E402
from gpytorch.kernels import RBFKernel, ScaleKernel  # noqa: E402

SIGNAL_STD = 1.3
LENGTHSCALES = np.array([0.35, 0.6])
BOTORCH_Z_CLAMP = 3.0


def _data(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x (n, 2) in [0, 1]², and m comparisons (winner, loser) from a noisy hidden utility."""
    rng = np.random.default_rng(seed)
    n, m = 14, 30
    x = rng.uniform(size=(n, 2))
    utility = np.sin(3.0 * x[:, 0]) + 0.5 * x[:, 1]
    pairs = rng.choice(n, size=(3 * m, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]][:m]
    noisy = utility[:, None] + rng.normal(0, 0.3, size=(n, 1))
    better = noisy[pairs[:, 0], 0] > noisy[pairs[:, 1], 0]
    winners = np.where(better, pairs[:, 0], pairs[:, 1])
    losers = np.where(better, pairs[:, 1], pairs[:, 0])
    return x, winners, losers


def _botorch_model(x: np.ndarray, winners: np.ndarray, losers: np.ndarray) -> PairwiseGP:
    kernel = ScaleKernel(RBFKernel(ard_num_dims=x.shape[1]))
    kernel.base_kernel.lengthscale = torch.tensor(LENGTHSCALES, dtype=torch.float64)
    kernel.outputscale = torch.tensor(SIGNAL_STD**2, dtype=torch.float64)
    kernel = kernel.to(torch.float64)
    comparisons = torch.tensor(np.stack([winners, losers], axis=1), dtype=torch.long)
    # Building the model runs its MAP (fsolve) at the kernel's hyperparameters; no fitting.
    model = PairwiseGP(
        torch.tensor(x, dtype=torch.float64), comparisons, covar_module=kernel, xtol=1e-12
    )
    model.eval()
    return model


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_map_and_predictions_match_botorch_pairwise_gp(seed: int) -> None:
    x, winners, losers = _data(seed)
    ours = reward.fit_map(
        x,
        Feedback(n_points=len(x), preferred=winners, other=losers),
        Hyperparameters(
            signal_std=SIGNAL_STD, lengthscales=LENGTHSCALES, preference_noise_std=1.0, jitter=1e-10
        ),
        tol=1e-12,
    )
    z = (ours.f_map[winners] - ours.f_map[losers]) / np.sqrt(2.0)
    assert np.max(np.abs(z)) < BOTORCH_Z_CLAMP  # inside BoTorch's clamp: same likelihood

    model = _botorch_model(x, winners, losers)
    with torch.no_grad():
        at_data = model.posterior(torch.tensor(x, dtype=torch.float64))
        theirs = at_data.mean.squeeze(-1).numpy()
    np.testing.assert_allclose(ours.f_map, theirs, atol=1e-6)

    x_new = np.random.default_rng(100 + seed).uniform(size=(7, 2))
    mean, var = ours.predict(x_new)
    with torch.no_grad():
        post = model.posterior(torch.tensor(x_new, dtype=torch.float64))
        their_mean = post.mean.squeeze(-1).numpy()
        their_var = post.variance.squeeze(-1).numpy()
    np.testing.assert_allclose(mean, their_mean, atol=1e-6)
    np.testing.assert_allclose(var, their_var, rtol=1e-5, atol=1e-7)
