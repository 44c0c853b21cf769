"""The hyperparameters of the reward GP, and their fit on the Laplace evidence.

`Hyperparameters`: σ_f and the lengthscales ℓ (D,) of the SE-ARD prior, the likelihood's
σ_p, σ_a, tie margin τ, the score model and its cutpoints b (9,), the per-rater offsets'
σ_o, and the jitter. `fit_hyperparameters` maximises the Laplace evidence
log Z = −S(f̂) − ½ log|I + K W| (each score term's normaliser included) over σ_f and ℓ, and
optionally the cutpoints, σ_p and σ_a, by L-BFGS-B with the analytic gradient
(:func:`app.learning.reward.evidence.log_evidence_gradient`) and random restarts, optionally
under priors on the lengthscales and the cutpoint gaps (type-II MAP);
`authors_preference_noise_start` is the authors' starting σ_p for that search. The function
the optimiser calls is `evidence_search._EvidenceObjective`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np
from numpy.typing import ArrayLike

from app.learning.reward.evidence_search import _EvidenceObjective
from app.learning.reward.feedback import (
    DEFAULT_CUTPOINTS,
    N_SCORE_LEVELS,
    Array,
    Feedback,
    cutpoint_params,
)
from app.learning.reward.laplace import LaplaceFit
from app.learning.reward.likelihood import (
    answered_noise_groups,
    n_noise_scales,
)

ScoreModel = Literal["gaussian", "ordinal"]
"""How a 1-10 score is modelled: the paper's Gaussian on the latent reward, or ordinal
(the latent reward plus noise falls between two cutpoints)."""
SCORE_MODELS: tuple[ScoreModel, ...] = get_args(ScoreModel)


@dataclass(frozen=True)
class Hyperparameters:
    """σ_f, lengthscales ℓ (D,) over normalised inputs, σ_p, σ_a, tie margin τ, jitter.

    Defaults follow the paper where it gives them (σ_a = 1 on the raw 1-10 scale, jitter
    1e-4); τ = 0.5 is ours. rater_noise_scales κ (n_answering_raters,) (ours): rater r's
    answers see the noise κ_r σ_p (comparisons) and κ_r σ_a (scores), so a careless
    rater's answers weigh less; None: κ = 1 for everybody (the paper's model). With
    rater_noise_by_kind (ours) κ is (2 n_answering_raters,): κ_r for r's comparisons, then
    κ_{n+r} for r's scores, so a rater careless in one kind of answer only weighs less in
    that kind.
    """

    signal_std: float
    lengthscales: Array
    preference_noise_std: float = 1.0
    score_noise_std: float = 1.0
    tie_margin: float = 0.5
    jitter: float = 1e-4
    score_model: ScoreModel = "gaussian"
    cutpoints: Array = field(default_factory=lambda: DEFAULT_CUTPOINTS.copy())
    rater_offset_std: float | None = None  # None: no per-rater offsets
    rater_noise_scales: Array | None = None  # None: one noise for every rater
    rater_noise_by_kind: bool = False  # κ: comparisons' then scores' (2 per rater)

    def __post_init__(self) -> None:
        if self.rater_noise_scales is not None:
            kappa = np.asarray(self.rater_noise_scales, dtype=np.float64).reshape(-1)
            if not (np.all(np.isfinite(kappa)) and np.all(kappa > 0)):
                raise ValueError("rater_noise_scales must be positive and finite")
            object.__setattr__(self, "rater_noise_scales", kappa)
        ls = np.asarray(self.lengthscales, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "lengthscales", ls)
        cuts = np.asarray(self.cutpoints, dtype=np.float64).reshape(-1)
        object.__setattr__(self, "cutpoints", cuts)
        if self.score_model not in SCORE_MODELS:
            raise ValueError(f"score_model must be one of {SCORE_MODELS}, got {self.score_model!r}")
        if (
            len(cuts) != N_SCORE_LEVELS - 1
            or not np.all(np.isfinite(cuts))
            or not np.all(np.diff(cuts) > 0)
        ):
            raise ValueError(f"cutpoints must be {N_SCORE_LEVELS - 1} increasing values")
        if self.rater_offset_std is not None and not (
            math.isfinite(self.rater_offset_std) and self.rater_offset_std > 0
        ):
            raise ValueError(
                "rater_offset_std must be positive and finite (or None for no "
                f"offsets), got {self.rater_offset_std}"
            )
        for name in (
            "signal_std",
            "preference_noise_std",
            "score_noise_std",
            "tie_margin",
            "jitter",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (np.all(np.isfinite(ls)) and np.all(ls > 0)):
            raise ValueError("lengthscales must be positive and finite")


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
# The free log scales c of the raters' noise (ours; log κ = c − mean(c)): each within
# log(1/20) .. log(50), so κ stays within a few orders of magnitude of the shared noise.
LOG_BOUNDS_RATER_NOISE = (math.log(0.05), math.log(50.0))


def fit_hyperparameters(
    x: Array,
    feedback: Feedback,
    initial: Hyperparameters,
    *,
    rng: np.random.Generator,
    restarts: int = 3,
    max_iterations: int = 50,
    learn_cutpoints: bool = False,
    learn_preference_noise: bool = False,
    learn_score_noise: bool = False,
    cutpoint_gap_prior_std: float | None = None,
    lengthscale_prior: tuple[float, float] | None = None,
    f0: Array | None = None,
    learn_rater_noise: bool = False,
    rater_noise_prior_std: float = 1.0,
    learn_kernel: bool = True,
) -> HyperparameterFit:
    """Maximise the Laplace evidence by L-BFGS-B with the analytic gradient.

    Over (log σ_f, log ℓ) unless `learn_kernel` is False (they are then held at
    `initial`'s, as equal lower and upper bounds, and there are no random starts); with
    `learn_cutpoints` also over the ordinal cutpoints (ordered by construction,
    :func:`cutpoints_from_params`; needs score_model "ordinal"),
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

    learn_rater_noise (ours): also over each rater's noise scale κ_r
    (`Hyperparameters.rater_noise_scales`; every rater of `feedback.n_answering_raters`,
    or each rater's two, comparisons' and scores', with `initial.rater_noise_by_kind`),
    relative to the others' (their geometric mean is 1 in each kind, so one rater alone
    keeps κ = 1),
    under a N(0, rater_noise_prior_std²) prior on the log scales, so that a rater with few
    answers keeps about the shared noise and one whose answers the others' do not explain
    gets a larger κ and weighs less. Starts from `initial`'s scales (1 without them, or
    when their count differs).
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
        math.isfinite(cutpoint_gap_prior_std) and cutpoint_gap_prior_std > 0
    ):
        raise ValueError("cutpoint_gap_prior_std must be positive and finite (or None)")
    if lengthscale_prior is not None:
        median, log_std = lengthscale_prior
        if not (math.isfinite(median) and median > 0 and math.isfinite(log_std) and log_std > 0):
            raise ValueError(
                "lengthscale_prior must be (median > 0, log-std > 0), finite, "
                f"got {lengthscale_prior!r}"
            )
    dim = len(initial.lengthscales)
    bounds = [LOG_BOUNDS_SIGNAL] + [LOG_BOUNDS_LENGTHSCALE] * dim
    if not learn_kernel:
        held = [math.log(initial.signal_std), *np.log(initial.lengthscales)]
        bounds = [(float(v), float(v)) for v in held]
        restarts = 0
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
    n_noise = n_noise_scales(feedback, initial) if learn_rater_noise else 0
    if n_noise:
        if not (math.isfinite(rater_noise_prior_std) and rater_noise_prior_std > 0):
            raise ValueError(
                f"rater_noise_prior_std must be positive and finite, got {rater_noise_prior_std}"
            )
        if initial.rater_noise_scales is None or len(initial.rater_noise_scales) != n_noise:
            initial = replace(initial, rater_noise_scales=np.ones(n_noise))
        answered = set(answered_noise_groups(feedback, initial).tolist())
        bounds += [LOG_BOUNDS_RATER_NOISE if g in answered else (0.0, 0.0) for g in range(n_noise)]
        start_lik += list(np.log(np.asarray(initial.rater_noise_scales)))
    low = np.array([b[0] for b in bounds])
    high = np.array([b[1] for b in bounds])
    objective = _EvidenceObjective(
        x,
        feedback,
        initial,
        learn_cutpoints=learn_cutpoints,
        learn_preference_noise=learn_preference_noise,
        learn_score_noise=learn_score_noise,
        cutpoint_gap_prior_std=cutpoint_gap_prior_std,
        lengthscale_prior=lengthscale_prior,
        f0=f0,
        learn_rater_noise=learn_rater_noise,
        rater_noise_prior_std=rater_noise_prior_std,
        learn_kernel=learn_kernel,
    )
    starts = [
        np.concatenate([[math.log(initial.signal_std)], np.log(initial.lengthscales), start_lik])
    ]
    for _ in range(restarts):
        kernel = [rng.uniform(*b) for b in bounds[: 1 + dim]]
        starts.append(np.concatenate([kernel, start_lik]))
    best: tuple[float, Array] | None = None
    for theta0 in starts:
        result = minimize(
            objective.negative,
            np.clip(theta0, low, high),
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": max_iterations, "ftol": EVIDENCE_FTOL},
        )
        if np.isfinite(result.fun) and (best is None or result.fun < best[0]):
            best = (float(result.fun), np.asarray(result.x))
    if best is None:
        raise RuntimeError("the evidence could not be evaluated at any start")
    hyp = objective.unpack(best[1])
    fit = objective.fit_at(best[1])
    return HyperparameterFit(hyp=hyp, fit=fit, restarts=restarts, log_evidence=fit.log_evidence)


def authors_preference_noise_start(score_values: ArrayLike, without_scores: float = 2.0) -> float:
    """The authors' starting σ_p for the evidence search (their toy-task code): the
    interquartile range of the scores divided by √2, σ_p⁰ = (q₀.₇₅ − q₀.₂₅)/√2, or
    `without_scores` when there are no scores (or they have no spread).

    score_values (q,). Quartiles as MATLAB's `quantile` computes them (the "hazen" rule,
    plotting positions (k − ½)/q).
    """
    values = np.asarray(score_values, dtype=np.float64).reshape(-1)
    if len(values) == 0:
        return without_scores
    q25, q75 = np.quantile(values, [0.25, 0.75], method="hazen")
    start = float(q75 - q25) / math.sqrt(2.0)
    return start if start > 0.0 else without_scores
