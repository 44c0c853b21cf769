"""Latent reward from preferences, ties and 1-10 scores: a GP with a Laplace posterior.

The paper's model (Kupcsik, Hsu, Lee 2015, section "Learning the latent reward"; Chu &
Ghahramani 2005 for preferences): latent rewards f (n,) at the trial inputs X (n, D) with
prior f ~ N(0, K), likelihood terms ℓ_t(c_tᵀ f) for preferences, "equal" answers and
scores, the MAP f̂ and the Laplace posterior there, and hyperparameters maximising the
Laplace evidence. One job a module, each importing only the ones before it (the earlier
ones name `Hyperparameters` as a type only):

- `feedback`: `Feedback` on n trials (preferences, ties, scores and their raters), the
  1-10 scale's ordinal levels and the cutpoints' parametrisation b(β);
- `interval`: log P(lo < u + ε < hi) for Gaussian noise ε ~ N(0, s²) (ties and ordinal
  scores) and its derivatives in u, lo, hi and log s;
- `likelihood`: the terms C (n_terms, n + offsets), (ℓ, ℓ', ℓ'') at u = C f, ℓ''' and the
  derivatives in the likelihood parameters;
- `laplace`: the prior covariance, the damped-Newton MAP of S(f) = −Σ ℓ_t + ½ fᵀK⁻¹f and
  `LaplaceFit` (prediction, posterior covariance, log Z);
- `evidence`: the analytic gradient of log Z in the hyperparameters;
- `evidence_search`: the objective the hyperparameter search calls (log Z and the log
  priors, their gradient in the searched parameters, the warm starts);
- `hyperparameters`: `Hyperparameters` and `fit_hyperparameters` (L-BFGS-B on the evidence,
  with restarts and optional priors), and the authors' σ_p start;
- `posterior_sample`: one joint draw of the posterior's latent rewards at new inputs.

The names below are the package's interface: import them from here.
"""

from app.learning.reward.evidence import log_evidence_gradient
from app.learning.reward.feedback import (
    DEFAULT_CUTPOINTS,
    N_SCORE_LEVELS,
    SCORE_MAX,
    SCORE_MIN,
    Feedback,
    cutpoint_params,
    cutpoints_from_params,
    score_levels,
)
from app.learning.reward.hyperparameters import (
    BOUNDS_FIRST_CUTPOINT,
    EVIDENCE_FTOL,
    LOG_BOUNDS_CUTPOINT_GAP,
    LOG_BOUNDS_LENGTHSCALE,
    LOG_BOUNDS_NOISE,
    LOG_BOUNDS_SIGNAL,
    SCORE_MODELS,
    HyperparameterFit,
    Hyperparameters,
    ScoreModel,
    authors_preference_noise_start,
    fit_hyperparameters,
)
from app.learning.reward.interval import IntervalPartials, interval_log_prob, interval_partials
from app.learning.reward.laplace import (
    LaplaceFit,
    fit_map,
    negative_log_posterior,
    objective_gradient,
    objective_value,
    prior_covariance,
)
from app.learning.reward.likelihood import (
    ORDINAL,
    PREF,
    SCORE,
    TIE,
    n_offsets,
    term_log_likelihoods,
)
from app.learning.reward.posterior_sample import joint_posterior_sample

__all__ = [
    "BOUNDS_FIRST_CUTPOINT",
    "DEFAULT_CUTPOINTS",
    "EVIDENCE_FTOL",
    "LOG_BOUNDS_CUTPOINT_GAP",
    "LOG_BOUNDS_LENGTHSCALE",
    "LOG_BOUNDS_NOISE",
    "LOG_BOUNDS_SIGNAL",
    "N_SCORE_LEVELS",
    "ORDINAL",
    "PREF",
    "SCORE",
    "SCORE_MAX",
    "SCORE_MIN",
    "SCORE_MODELS",
    "TIE",
    "Feedback",
    "HyperparameterFit",
    "Hyperparameters",
    "IntervalPartials",
    "LaplaceFit",
    "ScoreModel",
    "authors_preference_noise_start",
    "cutpoint_params",
    "cutpoints_from_params",
    "fit_hyperparameters",
    "fit_map",
    "interval_log_prob",
    "interval_partials",
    "joint_posterior_sample",
    "log_evidence_gradient",
    "n_offsets",
    "negative_log_posterior",
    "objective_gradient",
    "objective_value",
    "prior_covariance",
    "score_levels",
    "term_log_likelihoods",
]
