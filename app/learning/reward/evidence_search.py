"""The objective of the hyperparameter search (`hyperparameters.fit_hyperparameters`):
`_EvidenceObjective` is the function L-BFGS-B calls, the Laplace evidence and the log priors
asked for with their gradient in the searched parameters θ, and what one evaluation leaves
for the next (the MAP as Newton's warm start, the best fit seen). Split from
`hyperparameters` so that each module has one job: that one holds the hyperparameters and
drives the search (bounds, starts, restarts).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from app.learning.reward.evidence import _evidence_gradient
from app.learning.reward.feedback import N_SCORE_LEVELS, Array, Feedback, cutpoints_from_params
from app.learning.reward.laplace import LaplaceFit, _laplace, _predict_map, prior_covariance
from app.learning.reward.likelihood import (
    _Terms,
    _terms,
    _with_cutpoints,
    answered_noise_groups,
    n_noise_scales,
    n_offsets,
)

if TYPE_CHECKING:  # a type only: hyperparameters.py imports this module
    from app.learning.reward.hyperparameters import Hyperparameters


class _EvidenceObjective:
    """The objective of the hyperparameter search over θ, as L-BFGS-B calls it
    (:meth:`negative`): the evidence log Z plus the log priors asked for, and its gradient.

    θ = (log σ_f, log ℓ_1..D) (1 + D,), then β (9,) with `learn_cutpoints`, log σ_p with
    `learn_preference_noise`, log σ_a with `learn_score_noise` and, with
    `learn_rater_noise`, c (`n_noise_scales`,) with log κ = c − mean(c) (the raters' noise
    relative to one another: the shared σ_p and σ_a carry the scale, which the latent
    reward's own scale could otherwise trade against every κ at once; by kind, each kind's
    c is centred on its own, as σ_p carries the comparisons' scale and σ_a the scores'),
    under the prior c_g ~ N(0, τ_κ²) (`rater_noise_prior_std`). A κ no term takes (a rater
    who gave only scores has no comparisons' κ) is held at 1, its c at 0 (equal bounds),
    and left out of its block's mean: otherwise the others of its kind could shift
    together, like a new σ_p, and leave it the reciprocal. Kept from one evaluation
    to the next, across the restarts too: `f_start`, where the next Newton starts (the last
    MAP, or the caller's f0 before the first evaluation); `previous`, the last (θ, fit), from
    which the next MAP is also predicted; `best`, the (θ, fit, objective) at the highest
    finite objective seen, so that the optimum needs no refit.
    """

    def __init__(
        self,
        x: Array,
        feedback: Feedback,
        initial: Hyperparameters,
        *,
        learn_cutpoints: bool,
        learn_preference_noise: bool,
        learn_score_noise: bool,
        cutpoint_gap_prior_std: float | None,
        lengthscale_prior: tuple[float, float] | None,
        f0: Array | None,
        learn_rater_noise: bool = False,
        rater_noise_prior_std: float = 1.0,
        learn_kernel: bool = True,
    ) -> None:
        self.x = x
        self.learn_kernel = learn_kernel  # False: θ's kernel part is held (equal bounds)
        self.initial = initial
        self.learn_cutpoints = learn_cutpoints
        self.learn_preference_noise = learn_preference_noise
        self.learn_score_noise = learn_score_noise
        self.n_noise = n_noise_scales(feedback, initial)
        self.learn_rater_noise = learn_rater_noise and self.n_noise > 0
        # the blocks of c centred on their own (one, or by kind the comparisons' and the
        # scores'), each over its answered κ only (`answered_noise_groups`); a kind nobody
        # answered has none
        n_raters = max(feedback.n_answering_raters, 1)
        answered = answered_noise_groups(feedback, initial)
        blocks = [
            answered[(answered >= start) & (answered < start + n_raters)]
            for start in range(0, self.n_noise, n_raters)
        ]
        self.noise_blocks = [block for block in blocks if len(block)]
        self.rater_noise_prior_std = rater_noise_prior_std
        self.cutpoint_gap_prior_std = cutpoint_gap_prior_std
        self.lengthscale_prior = lengthscale_prior
        self.dim = len(initial.lengthscales)
        self.gap_slice = slice(2 + self.dim, 1 + self.dim + N_SCORE_LEVELS - 1)  # log gaps in θ
        self.n_off = n_offsets(feedback, initial)
        self.base_terms = _terms(feedback, initial)
        self.f_start: Array | None = None if f0 is None else np.asarray(f0, dtype=np.float64)
        self.previous: tuple[Array, LaplaceFit] | None = None  # the last evaluation's (θ, fit)
        self.best: tuple[Array, LaplaceFit, float] | None = None  # (θ, fit, objective)

    def unpack(self, theta: Array) -> Hyperparameters:
        """The hyperparameters at θ: `initial` with the searched ones replaced."""
        initial, dim = self.initial, self.dim
        rest = list(theta[1 + dim :])
        cuts = initial.cutpoints
        if self.learn_cutpoints:
            cuts = cutpoints_from_params(np.asarray(rest[: N_SCORE_LEVELS - 1]))
            rest = rest[N_SCORE_LEVELS - 1 :]
        sp = math.exp(rest.pop(0)) if self.learn_preference_noise else initial.preference_noise_std
        sa = math.exp(rest.pop(0)) if self.learn_score_noise else initial.score_noise_std
        kappa = initial.rater_noise_scales
        if self.learn_rater_noise:  # relative: each block's geometric mean is 1
            free = np.asarray(rest)
            logs = np.zeros(self.n_noise)  # κ = 1 where no term takes it
            for block in self.noise_blocks:
                logs[block] = free[block] - free[block].mean()
            kappa = np.exp(logs)
        held = not self.learn_kernel  # exactly initial's (exp(log v) may differ from v)
        return replace(
            initial,
            signal_std=initial.signal_std if held else float(np.exp(theta[0])),
            lengthscales=initial.lengthscales if held else np.exp(theta[1 : 1 + dim]),
            preference_noise_std=sp,
            score_noise_std=sa,
            cutpoints=cuts,
            rater_noise_scales=kappa,
        )

    def evaluate(self, theta: Array) -> tuple[LaplaceFit, _Terms]:
        """The MAP and the terms at θ, Newton warm-started from the state (not updated)."""
        dim = self.dim
        hyp = self.unpack(theta)
        terms = (
            _with_cutpoints(self.base_terms, hyp.cutpoints)
            if self.learn_cutpoints
            else self.base_terms
        )
        if self.learn_rater_noise:  # each term's noise follows its group's new κ
            kappa = np.asarray(hyp.rater_noise_scales)
            terms = replace(terms, scale=kappa[np.asarray(terms.noise_group)])
        k = prior_covariance(self.x, hyp, self.n_off)
        predicted = (
            _predict_map(self.previous[1], theta[: 1 + dim] - self.previous[0][: 1 + dim])
            if self.previous is not None
            else None
        )
        fit = _laplace(
            self.x,
            k,
            terms,
            hyp,
            f0=self.f_start,
            tol=1e-6,
            max_iterations=100,
            f0_alternative=predicted,
        )
        return fit, terms

    def negative(self, theta: Array) -> tuple[float, Array]:
        """(−objective, −gradient) at θ, what L-BFGS-B minimises; updates the state."""
        dim = self.dim
        fit, terms = self.evaluate(theta)
        self.f_start = fit.f_map  # the next evaluation's Newton starts next to it
        self.previous = (np.array(theta, copy=True), fit)
        grad = _evidence_gradient(
            fit,
            terms,
            cutpoints=self.learn_cutpoints,
            preference_noise=self.learn_preference_noise,
            score_noise=self.learn_score_noise,
            rater_noise=self.learn_rater_noise,
            n_noise=self.n_noise,
        )
        value = fit.log_evidence
        if self.learn_rater_noise:
            # θ's tail c (n_noise,) gives log κ = c − mean(c) per block: the evidence's
            # gradient in c is its gradient in log κ, centred per block; the prior is on c
            start = len(theta) - self.n_noise
            free = theta[start:]
            value -= 0.5 * float(np.sum(free**2)) / self.rater_noise_prior_std**2
            tail = grad[start:]
            for block in self.noise_blocks:
                tail[block] -= tail[block].mean()
            grad[start:] = tail - free / self.rater_noise_prior_std**2
        gap_std, lengthscale_prior = self.cutpoint_gap_prior_std, self.lengthscale_prior
        if self.learn_cutpoints and gap_std is not None:
            gaps = theta[self.gap_slice]
            value -= 0.5 * float(np.sum(gaps**2)) / gap_std**2
            grad[self.gap_slice] -= gaps / gap_std**2
        if lengthscale_prior is not None:
            centred = theta[1 : 1 + dim] - math.log(lengthscale_prior[0])
            value -= 0.5 * float(np.sum(centred**2)) / lengthscale_prior[1] ** 2
            grad[1 : 1 + dim] -= centred / lengthscale_prior[1] ** 2
        if np.isfinite(value) and (self.best is None or value > self.best[2]):
            self.best = (np.array(theta, copy=True), fit, value)
        return -value, -grad

    def fit_at(self, theta: Array) -> LaplaceFit:
        """The fit at θ: the best evaluation's when it was at θ, else a new one."""
        if self.best is not None and np.array_equal(self.best[0], theta):
            return self.best[1]  # the optimum was evaluated: no refit
        fit, _ = self.evaluate(theta)
        return fit
