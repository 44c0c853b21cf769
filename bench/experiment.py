"""The headless handover study (issue 3): the paper's protocol on the simulator with a
synthetic rater, over several seeds, as JSON-able figures (the table and the plot:
bench/experiment_table.py).

Each seed runs `app.learning.study.HandoverStudy` with `simulate_trial` (an adapter around
sim.trial.run_trial) and a process pool's map, so a batch's trials (and the evaluation
trials) run in parallel; refits run in this process. Per record (trial counts 40, 50, ...),
figures are the mean and the sample standard deviation (ddof = 1; 0 for one seed) over seeds.
The paper's curve (docs/sources.md: expected latent reward of newly drawn trials, 20 offline
replays) is printed beside ours: compare it with the *exploring* policy's true utility.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.learning import raters
from app.learning.agreement import NOISE_SCALE_TO_FLAG
from app.learning.blas import single_threaded_blas
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import MapFn, SimulatedTrial
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.rater_panel import PanelRater, raters_of
from app.learning.study import HandoverStudy
from app.learning.study_record import study_records_as_dicts
from sim import params as sim_params
from sim.trial import run_trial
from sim.world import stdout_to_stderr

PAPER_CURVE: dict[int, tuple[float, float]] = {
    40: (6.81, 0.23),
    50: (7.28, 0.45),
    60: (7.60, 0.36),
    70: (7.93, 0.26),
    80: (8.02, 0.21),
    90: (8.04, 0.23),
}
GOAL_UTILITY, GOAL_TRIALS, GOAL_SUCCESS = 8.0, 70, 0.95
SERIES = (
    "true_utility",
    "true_utility_static",
    "true_utility_dynamic",
    "true_utility_exploring",
    "true_utility_exploring_static",
    "true_utility_exploring_dynamic",
    "latent_reward",
    "latent_reward_static",
    "latent_reward_dynamic",
    "eval_success_rate",
    "eval_success_rate_exploring",
    "batch_success_rate",
    "model_rank_correlation",
    "kl",
    "ess",
)


def parameter_space() -> ParameterSpace:
    """The 7-D ω of sim.params.PARAMS with the simulator's context range."""
    from sim.taker import CONTEXT_MAX_M_PER_S, CONTEXT_MIN_M_PER_S

    return ParameterSpace(
        names=sim_params.PARAM_NAMES,
        low=sim_params.LOW,
        high=sim_params.HIGH,
        initial_mean=sim_params.INITIAL_MEAN,
        initial_std=sim_params.INITIAL_STD,
        context_low_m_per_s=CONTEXT_MIN_M_PER_S,
        context_high_m_per_s=CONTEXT_MAX_M_PER_S,
    )


def simulate_trial(
    context_m_per_s: float, policy: Callable[[float], np.ndarray], seed: int
) -> SimulatedTrial:
    """One handover (sim.trial.run_trial with the policy evaluated at the robot's estimated
    context); PyBullet's banner goes to stderr. Top-level, so worker processes can run it."""
    with stdout_to_stderr():
        result = run_trial(context_m_per_s, policy, seed)
    omega = None if result.params is None else result.params.as_array()
    return SimulatedTrial(
        omega=omega,
        context_estimated_m_per_s=result.context_estimated_m_per_s,
        metrics=result.metrics.as_dict(),
    )


@contextmanager
def worker_map(workers: int) -> Iterator[MapFn]:
    """A map over `workers` processes with one BLAS thread each (the builtin map for 1)."""
    if workers <= 1:
        yield map
        return
    with ProcessPoolExecutor(max_workers=workers, initializer=single_threaded_blas) as pool:
        yield pool.map


def _std(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.std(finite, ddof=1)) if len(finite) > 1 else 0.0


def _mean(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def summarise(per_seed: list[list[dict[str, Any]]], names: tuple[str, ...]) -> dict[str, Any]:
    """Mean and std over seeds of every series, per record; policy means per parameter."""
    n_records = min(len(r) for r in per_seed)
    out: dict[str, Any] = {"trials": [per_seed[0][k]["trials"] for k in range(n_records)]}
    for key in SERIES:
        # records of files from before a series existed, and the initial record's update
        # figures (there was no update), count as not measured
        rows = [[_measured(r[k].get(key)) for r in per_seed] for k in range(n_records)]
        out[f"{key}_mean"] = [_mean(v) for v in rows]
        out[f"{key}_std"] = [_std(v) for v in rows]
    out["success_rate"] = out["batch_success_rate_mean"]
    for key in ("n_preferences", "n_ties", "n_scores"):
        out[key] = [int(sum(r[k][key] for r in per_seed)) for k in range(n_records)]
    for which in ("policy_mean_static", "policy_mean_dynamic"):
        arr = np.array([[r[k][which] for k in range(n_records)] for r in per_seed])
        out[which] = {
            name: [float(v) for v in arr[:, :, i].mean(axis=0)] for i, name in enumerate(names)
        }
    out["failed_updates"] = int(
        sum(1 for r in per_seed for rec in r if rec["update_success"] is False)
    )
    return out


def goals(summary: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    """The issue's goals measured on the summary (see the module docstring)."""
    trials = summary["trials"]

    def first_reaching(key: str) -> int | None:
        for n, v in zip(trials, summary[key], strict=True):
            if v >= GOAL_UTILITY:
                return int(n)
        return None

    def at(key: str, n: int) -> float:
        return float(summary[key][trials.index(n)]) if n in trials else math.nan

    learned = [
        v for n, v in zip(trials, summary["batch_success_rate_mean"], strict=True) if n > trials[0]
    ]
    static, dynamic = summary["policy_mean_static"], summary["policy_mean_dynamic"]
    final = {
        name: {"static": static[name][-1], "dynamic": dynamic[name][-1], "initial": static[name][0]}
        for name in names
    }
    return {
        "utility_at_70_mean_policy": at("true_utility_mean", GOAL_TRIALS),
        "utility_at_70_exploring": at("true_utility_exploring_mean", GOAL_TRIALS),
        "first_trials_at_8_mean_policy": first_reaching("true_utility_mean"),
        "first_trials_at_8_exploring": first_reaching("true_utility_exploring_mean"),
        "batch_success_after_learning": _mean(learned),
        "final_policy_means": final,
        "x_stiffness_lower_when_dynamic": bool(
            final["trans_stiffness_x_n_per_m"]["dynamic"]
            < final["trans_stiffness_x_n_per_m"]["static"]
        ),
        "finger_firmer_when_dynamic": bool(
            final["finger_slope_counts_per_n"]["dynamic"]
            < final["finger_slope_counts_per_n"]["static"]
        ),
    }


def run_benchmark(
    trials: int = 150,
    seeds: int = 5,
    *,
    utility: str | None = None,
    workers: int = 2,
    config: ProtocolConfig | None = None,
    evaluation: EvaluationConfig | None = None,
    progress: bool = True,
    oracle: bool = False,
    first_seed: int = 0,
    panel: list[PanelRater] | None = None,
    raters_per_trial: int = 1,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Run the study for seeds first_seed .. first_seed + seeds − 1 up to `trials` trials
    each; JSON-able figures. With a `panel` (app/learning/rater_panel.py) its raters give
    the feedback in turn, `raters_per_trial` of them on each trial (to the same queries),
    and "panel" reports each one's settings, its fitted noise scale
    after the last refit, per seed ("noise_scale", None without per-rater noise), and per
    seed the answers it had given at the first refit that fitted it a noise scale of
    NOISE_SCALE_TO_FLAG or more, the dashboard's flag ("flagged_at_answers", None: never).

    Keys: "trials", "<series>_mean" / "<series>_std" for every name in SERIES (with
    "true_utility_mean", "true_utility_std", "latent_reward_mean"), "success_rate" (the
    batches' success, mean over seeds), feedback counts, "policy_mean_static" /
    "policy_mean_dynamic" ({name: [per record]}), "per_seed" (every record), "goals",
    "config", "seeds", "workers", "raters_per_trial", "oracle" (the artificial samples
    scored by the true utility of simulated handovers instead of the GP: `HandoverStudy`'s
    oracle).

    ray_address: run on Ray instead of a local process pool (bench/ray_engine.py): "local"
    starts a Ray of this machine's cores, "auto" or "ray://host:port" joins a cluster;
    the seeds run in parallel, each study's simulations as Ray tasks, with the same
    figures as the local run of the same seeds.
    """
    from tqdm import tqdm

    cfg = (config or ProtocolConfig()).validate()
    if seeds < 1:
        raise ValueError(f"need at least 1 seed, got {seeds}")
    if trials < cfg.n_initial_trials:
        raise ValueError(
            f"need at least n_initial_trials = {cfg.n_initial_trials} trials, got {trials}"
        )
    if workers < 1:
        raise ValueError(f"need at least 1 worker, got {workers}")
    if first_seed < 0:
        raise ValueError(f"first_seed must be >= 0, got {first_seed}")
    rater = (
        raters.SyntheticRater()
        if utility is None
        else raters.SyntheticRater(utility=raters.load_utility(utility))
    )
    ev = evaluation or EvaluationConfig()
    space = parameter_space()
    n_records = 1 + math.ceil((trials - cfg.n_initial_trials) / cfg.batch_size)
    single_threaded_blas()
    study_seeds = list(range(first_seed, first_seed + seeds))
    if panel is None and raters_per_trial != 1:
        raise ValueError(f"raters_per_trial {raters_per_trial} needs a panel (--raters)")
    if panel is not None:
        raters_of(panel, 0, raters_per_trial)  # checks k against the panel, naming both
    study = SeedStudy(trials, rater, cfg, ev, oracle, panel, raters_per_trial)
    outcomes: list[SeedOutcome]
    if ray_address is not None:
        from bench.ray_engine import run_seeds_on_ray

        outcomes, workers = run_seeds_on_ray(study, study_seeds, ray_address, progress=progress)
    else:
        outcomes = []
        with (
            worker_map(workers) as map_fn,
            tqdm(
                total=seeds * n_records, unit="batch", disable=not progress, desc="experiment"
            ) as bar,
        ):
            for seed in study_seeds:
                outcomes.append(study.run(seed, map_fn, lambda: bar.update(1)))
    per_seed = [o.records for o in outcomes]
    fitted = [o.noise_by_rater for o in outcomes]
    fitted_scores = [o.score_noise_by_rater for o in outcomes]
    result = study_result(
        per_seed,
        space,
        cfg,
        ev,
        study_seeds,
        workers=workers,
        utility=utility or "default",
        oracle=oracle,
        panel=None
        if panel is None
        else [
            {
                **dataclasses.asdict(r),
                "noise_scale": [f.get(r.name) for f in fitted],
                "score_noise_scale": [f.get(r.name) for f in fitted_scores],
                "flagged_at_answers": [flagged_at(records, r.name) for records in per_seed],
            }
            for r in panel
        ],
    )
    result["raters_per_trial"] = raters_per_trial
    return result


def flagged_at(records: list[dict[str, Any]], name: str) -> int | None:
    """The answers rater `name` had given at the first refit whose noise scale for it (any
    of its kinds' when the fit has one per kind) reaches the dashboard's flag
    (app.learning.agreement.NOISE_SCALE_TO_FLAG), or None."""
    for record in records:
        kappas = [
            record.get(key, {}).get(name)
            for key in ("rater_noise_scales", "rater_score_noise_scales")
        ]
        if any(k is not None and k >= NOISE_SCALE_TO_FLAG for k in kappas):
            return int(record["rater_answers"][name])
    return None


@dataclass(frozen=True)
class SeedOutcome:
    """One seed's study: its records (`study_records_as_dicts`) and the last refit's noise
    scale by rater name (empty without one), its scores' too when it fitted one per kind."""

    records: list[dict[str, Any]]
    noise_by_rater: dict[str, float | None]
    score_noise_by_rater: dict[str, float | None]


@dataclass(frozen=True)
class SeedStudy:
    """What every seed of a run shares; `run` runs one seed (here, or in a Ray task)."""

    trials: int
    rater: raters.SyntheticRater
    config: ProtocolConfig
    evaluation: EvaluationConfig
    oracle: bool
    panel: list[PanelRater] | None
    raters_per_trial: int = 1

    def run(self, seed: int, map_fn: MapFn, on_record: Callable[[], None]) -> SeedOutcome:
        """The study of `seed`, its simulations through `map_fn`; `on_record()` after each
        record (the initial trials, then every update)."""
        study = HandoverStudy(
            parameter_space(),
            simulate_trial,
            seed=seed,
            rater=self.rater,
            config=self.config,
            evaluation=self.evaluation,
            map_fn=map_fn,
            oracle=self.oracle,
            panel=self.panel,
            raters_per_trial=self.raters_per_trial,
        )
        for _ in study.run(self.trials):
            on_record()
        last = study.last_refit
        return SeedOutcome(
            study_records_as_dicts(study.records),
            {} if last is None else {str(r): k for r, k in last.noise_by_rater.items()},
            {} if last is None else {str(r): k for r, k in last.score_noise_by_rater.items()},
        )


def study_result(
    per_seed: list[list[dict[str, Any]]],
    space: ParameterSpace,
    config: ProtocolConfig,
    evaluation: EvaluationConfig,
    study_seeds: list[int],
    **settings: Any,
) -> dict[str, Any]:
    """The JSON-able result of a study's seeds: the summary, goals, every record, and the
    settings it ran with (`settings`: workers, utility, oracle, ...)."""
    summary = summarise(per_seed, space.names)
    return {
        **summary,
        "goals": goals(summary, space.names),
        "per_seed": per_seed,
        "parameter_names": list(space.names),
        "seeds": len(study_seeds),
        "study_seeds": study_seeds,
        **settings,
        "config": jsonable(vars(config)),
        "report_static": evaluation.report_static_m_per_s,
        "report_dynamic": evaluation.report_dynamic_m_per_s,
    }


_POOL_MUST_AGREE = (
    "utility",
    "oracle",
    "config",
    "parameter_names",
    "report_static",
    "report_dynamic",
)


def pool(results: list[dict[str, Any]]) -> dict[str, Any]:
    """One result over the seeds of several `run_benchmark` results (JSON as written by
    `handover experiment --json`) run with the same settings on disjoint seeds: their
    per-seed records concatenated and summarised again, cut to the shortest run.

    Raises ValueError naming the setting that differs, or the seed that repeats.
    """
    if not results:
        raise ValueError("nothing to pool: give at least one result")
    first = results[0]

    defaults = jsonable(vars(ProtocolConfig()))

    def setting(result: dict[str, Any], key: str) -> Any:
        # files from before the oracle existed ran without it, and files from before a
        # protocol field existed ran with its default
        if key == "config" and "config" in result:
            return {**defaults, **result["config"]}
        return result.get(key, False if key == "oracle" else None)

    for k, other in enumerate(results[1:], start=2):
        for key in _POOL_MUST_AGREE:
            if setting(other, key) != setting(first, key):
                raise ValueError(
                    f"result {k} differs from result 1 in {key!r}: "
                    f"{setting(other, key)!r} against {setting(first, key)!r}"
                )
    seeds: list[int] = []
    for k, result in enumerate(results, start=1):
        # files written before study_seeds was recorded ran seeds 0 .. seeds - 1
        ran = result.get("study_seeds") or list(range(int(result["seeds"])))
        if len(ran) != len(result["per_seed"]):
            raise ValueError(
                f"result {k} lists {len(ran)} study seeds but holds "
                f"{len(result['per_seed'])} studies"
            )
        repeated = set(seeds) & set(ran)
        if repeated:
            raise ValueError(f"result {k} repeats study seed {min(repeated)}")
        seeds += ran
    per_seed = [records for result in results for records in result["per_seed"]]
    names = tuple(first["parameter_names"])
    summary = summarise(per_seed, names)
    keep = {key: setting(first, key) for key in _POOL_MUST_AGREE}
    return {
        **summary,
        "goals": goals(summary, names),
        "per_seed": per_seed,
        "seeds": len(seeds),
        "study_seeds": seeds,
        **keep,
    }


def jsonable(values: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def _measured(value: Any) -> float:
    """A record's figure as a float; None (not measured) as NaN."""
    return math.nan if value is None else float(value)
