"""Which reward model ranks the policy's samples best: a bake-off on the headless study.

C-REPS weighs its artificial samples (s, ω) ~ π by the reward model's posterior mean, so
what matters is how well that mean ranks samples it was not fitted on, at one context.
Per study seed, the paper's 40 initial trials with the synthetic rater's feedback are run
once; every model variant is fitted to that same feedback. A held-out set of (s, ω) drawn
from the initial policy (the samples the first update weighs) is simulated `people` times
each, with ω fixed, and the target is the mean of the rater's TRUE utility over those
people. Per variant and seed:

- ρ: Spearman's rank correlation of the posterior mean with the target;
- ρ within context: the same after removing from both the least-squares fit on C-REPS's
  value features ψ(s) = [1, s, s²] (what C-REPS subtracts: its weights are
  exp((R − V(s)) / η) with V(s) = θᵀψ(s)), so a model is not credited for knowing that
  static handovers score higher than fast ones.

For scale, `ceiling` estimates what a perfect model (the true expected utility) would
score against this noisy target: with r the rank correlation between the means of two
halves of the people, the target's reliability is ρ_tt = 2r / (1 + r) (Spearman-Brown) and
a perfect model correlates with it by about √ρ_tt. It is an estimate (exact for Pearson
correlations of Gaussian noise), so a seed's model can land above it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from contextlib import nullcontext
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from app.learning import creps, raters
from app.learning.blas import single_threaded_blas
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import Simulate
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.refit import fit_reward_model, reward_data
from app.learning.reward import LaplaceFit
from app.learning.study import HandoverStudy

# The authors' evidence-fitted handover hyperparameters (docs/sources.md): lengthscales
# (0.88, 328, 5866, 235, 5.74, 191 mm, 293 mm, 18.8) for (ω1..ω7, s) in their units, here
# divided by the width of each input's box (sim.params) to be lengthscales over our
# normalised inputs. Their context was a level 1-4 (width 3), taken to span our context
# range: 18.8 levels is 18.8 / 3 of it.
AUTHORS_SIGNAL_STD = 4.87
AUTHORS_LENGTHSCALES = (
    0.88 / 4.5,
    328.0 / 450.0,
    5866.0 / 700.0,
    235.0 / 450.0,
    5.74 / 4.5,
    0.191 / 0.2,
    0.293 / 0.5,
    18.8 / 3.0,
)

# name -> ProtocolConfig fields changed from the paper's protocol
VARIANTS: dict[str, dict[str, Any]] = {
    "evidence": {},
    "evidence+prior": {"lengthscale_prior": (4.0, 0.5)},
    "fixed-0.5": {"reward_hyperparameters": "fixed"},
    "fixed-2": {
        "reward_hyperparameters": "fixed",
        "reward_lengthscale": 2.0,
        "reward_signal_std": 1.0,
    },
    "smooth": {
        "reward_hyperparameters": "fixed",
        "reward_lengthscale": 5.0,
        "reward_signal_std": 1.0,
    },
    "authors": {
        "reward_hyperparameters": "fixed",
        "reward_lengthscales": AUTHORS_LENGTHSCALES,
        "reward_signal_std": AUTHORS_SIGNAL_STD,
    },
}
DESCRIPTIONS = {
    "evidence": "the paper's: σ_f, ℓ fitted on the evidence (ARD)",
    "evidence+prior": "evidence + log-normal prior on ℓ (median 4, log-std 0.5)",
    "fixed-0.5": "held at the paper's start: ℓ 0.5, σ_f 2",
    "fixed-2": "held at ℓ 2, σ_f 1",
    "smooth": "held at ℓ 5, σ_f 1 (ours)",
    "authors": "held at the authors' fitted σ_f 4.87 and ARD lengthscales",
}
HELD_OUT_SEED = 777_001  # the held-out set's own study seed (its oracle stream)


def within_context(values: np.ndarray, contexts_m_per_s: np.ndarray) -> np.ndarray:
    """values (n,) minus their least-squares fit on ψ(s) = [1, s, s²] (n,)."""
    psi = creps.value_features(np.asarray(contexts_m_per_s, dtype=np.float64).reshape(-1, 1))
    coef, *_ = np.linalg.lstsq(psi, values, rcond=None)
    return np.asarray(values - psi @ coef)


def rank_correlations(
    predicted: np.ndarray, target: np.ndarray, contexts_m_per_s: np.ndarray
) -> tuple[float, float]:
    """(ρ, ρ within context) of predicted (n,) against target (n,) at contexts (n,)."""
    overall = float(spearmanr(predicted, target)[0])
    within = float(
        spearmanr(
            within_context(predicted, contexts_m_per_s), within_context(target, contexts_m_per_s)
        )[0]
    )
    return overall, within


def split_half_ceiling(utilities: np.ndarray, contexts_m_per_s: np.ndarray) -> tuple[float, float]:
    """(overall, within context) √(2r / (1 + r)) for utilities (people, n): r is the rank
    correlation of the mean of the first ⌊people / 2⌋ people with the mean of the rest."""
    half = len(utilities) // 2
    if half < 1:
        raise ValueError("the ceiling needs at least 2 people")
    first, second = utilities[:half].mean(axis=0), utilities[half:].mean(axis=0)
    overall, within = rank_correlations(first, second, contexts_m_per_s)

    def spearman_brown_root(r: float) -> float:
        return math.sqrt(max(0.0, 2.0 * r / (1.0 + r)))

    return spearman_brown_root(overall), spearman_brown_root(within)


def _fit(study: HandoverStudy, config: ProtocolConfig) -> LaplaceFit:
    keep = study.success > 0.5 if config.drop_failed_trials else None
    x, feedback, _ = reward_data(
        study.omega, study.contexts, study.scores, study.preferences, study.space, keep=keep
    )
    return fit_reward_model(x, feedback, None, config, np.random.default_rng(0)).fit


def run_benchmark(
    seeds: int = 5,
    *,
    held_out: int = 150,
    people: int = 4,
    variants: list[str] | None = None,
    workers: int = 2,
    simulate: Simulate | None = None,
    space: ParameterSpace | None = None,
    rater: raters.SyntheticRater | None = None,
    config: ProtocolConfig | None = None,
    map_fn: Callable[..., Any] | None = None,
    progress: bool = True,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """The bake-off (module docstring); JSON-able figures.

    Keys: "variants" [{"name", "description", "rho", "rho_within" (per seed), "rho_mean",
    "rho_within_mean", "lengthscales" (per seed, one per input)}], "ceiling" {"rho",
    "rho_within"}, "held_out_contexts_m_per_s" (held_out,), "held_out_utilities" (people,
    held_out), "seeds", "held_out", "people", "n_initial_trials", "inputs" (the GP's input
    names). simulate, space, rater and map_fn default to the handover simulator, its 7
    parameters, the default rater and a pool of `workers` processes (or, with
    `ray_address`, Ray tasks: bench/ray_engine.py).
    """
    from tqdm import tqdm

    from bench.experiment import parameter_space, simulate_trial
    from bench.ray_engine import engine_map

    names = list(VARIANTS) if variants is None else variants
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variant(s) {unknown}; known: {list(VARIANTS)}")
    if seeds < 1 or held_out < 3 or people < 2:
        raise ValueError(
            f"need seeds >= 1, held_out >= 3 and people >= 2, got {seeds}, {held_out}, {people}"
        )
    base = (config or ProtocolConfig()).validate()
    space = space or parameter_space()
    rater = rater or raters.SyntheticRater()
    sim = simulate or simulate_trial
    evaluation = EvaluationConfig(seeds=(1,))
    single_threaded_blas()

    def study(seed: int, mapper: Callable[..., Any]) -> HandoverStudy:
        return HandoverStudy(
            space, sim, seed=seed, rater=rater, config=base, evaluation=evaluation, map_fn=mapper
        )

    configs = {n: dataclasses.replace(base, **VARIANTS[n]).validate() for n in names}
    scores: dict[str, list[tuple[float, float]]] = {n: [] for n in names}
    lengthscales: dict[str, list[list[float]]] = {n: [] for n in names}
    with (
        engine_map(workers, ray_address) if map_fn is None else nullcontext((map_fn, 0)) as (
            mapper,
            _,
        ),
        tqdm(total=seeds + people, unit="step", disable=not progress, desc="reward models") as bar,
    ):
        rng = np.random.default_rng(HELD_OUT_SEED)
        contexts = base.draw_contexts(held_out, rng)
        omega = space.initial_policy().sample(contexts, rng, space.low, space.high)
        judge = study(HELD_OUT_SEED, mapper)
        utilities = []
        for _ in range(people):
            utilities.append(judge.oracle_rewards(contexts, omega))
            bar.update(1)
        target = np.mean(utilities, axis=0)
        x_held = space.gp_inputs(omega, contexts)
        for seed in range(seeds):
            trials = study(seed, mapper)
            trials.initial_trials()
            for n in names:
                fit = _fit(trials, configs[n])
                mean, _ = fit.predict(x_held)
                scores[n].append(rank_correlations(mean, target, contexts))
                lengthscales[n].append([float(v) for v in fit.hyp.lengthscales])
            bar.update(1)
    ceiling = split_half_ceiling(np.asarray(utilities), contexts)
    rows = []
    for n in names:
        rho = [r for r, _ in scores[n]]
        within = [w for _, w in scores[n]]
        rows.append(
            {
                "name": n,
                "description": DESCRIPTIONS[n],
                "rho": rho,
                "rho_within": within,
                "rho_mean": float(np.mean(rho)),
                "rho_within_mean": float(np.mean(within)),
                "lengthscales": lengthscales[n],
            }
        )
    return {
        "variants": rows,
        "ceiling": {"rho": ceiling[0], "rho_within": ceiling[1]},
        "held_out_contexts_m_per_s": [float(v) for v in contexts],
        "held_out_utilities": [[float(v) for v in u] for u in utilities],
        "seeds": seeds,
        "held_out": held_out,
        "people": people,
        "n_initial_trials": base.n_initial_trials,
        "inputs": [*space.names, "context_m_per_s"],
    }


def format_table(result: dict[str, Any]) -> str:
    """One row per variant: mean ρ and ρ within context, and the per-seed values."""
    width = max(len(r["name"]) for r in result["variants"])
    lines = [f"{'model':<{width}}  {'rho':>5}  {'within':>6}  per seed (rho / within)  description"]
    for r in result["variants"]:
        per_seed = " ".join(
            f"{a:.2f}/{b:.2f}" for a, b in zip(r["rho"], r["rho_within"], strict=True)
        )
        lines.append(
            f"{r['name']:<{width}}  {r['rho_mean']:>5.2f}  "
            f"{r['rho_within_mean']:>6.2f}  {per_seed}  {r['description']}"
        )
    for r in result["variants"]:
        if r["name"].startswith("evidence"):
            short = "; ".join(
                f"seed {k}: "
                + (
                    ", ".join(
                        f"{name} {v:.2f}"
                        for name, v in zip(result["inputs"], ls, strict=True)
                        if v < 1.0
                    )
                    or "none"
                )
                for k, ls in enumerate(r["lengthscales"])
            )
            lines.append(f"{r['name']}: fitted lengthscales below 1 (normalised inputs): {short}")
    ceiling = result["ceiling"]
    lines.append(
        f"Spearman ρ of each model's posterior mean (fitted to a seed's "
        f"{result['n_initial_trials']} initial trials "
        f"and their feedback) against the true utility, averaged over {result['people']} "
        f"simulated people, of {result['held_out']} held-out samples of the initial "
        f"policy; {result['seeds']} seed(s). A perfect model would reach about ρ "
        f"{ceiling['rho']:.2f}, within context {ceiling['rho_within']:.2f} (split-half "
        f"reliability of the target, Spearman-Brown)."
    )
    return "\n".join(lines)
