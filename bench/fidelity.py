"""`handover bench fidelity`: the simulated world beside the paper's figures.

Four parts, all on the `authors` contexts (app/learning/contexts.py), seeds 0..n-1 of the
simulated person, every parameter not named at the initial policy mean:

1. contact times and outcomes of the initial mean, static and dynamic (and at a runner's
   1.2 m/s, ours), beside the paper's (dynamic contact 0.3-0.6 s) and the real robot's
   (trials 151-196, not split by speed: contact 0.16-0.46 s, peak force 24-74 N;
   docs/sources.md); contact runs from the person's grip closing to the release;
2. the controller the paper's people disliked in static handovers: low translational
   stiffness (every axis at its lower bound) with a stiff finger (slope 0.5): it released
   late, taking 1-2 s, which counted as a failure;
3. one-parameter sweeps of x stiffness (50, 275, 500 N/m) and finger slope (0.5, 2.75, 5
   counts/N; the middle values are the initial mean's) at a static and a dynamic context:
   each outcome's change from the lowest value to the highest, and the synthetic rater's
   utility change (the paper: in dynamic handovers lower x stiffness and a firmer finger,
   i.e. a smaller slope, were preferred; in static ones compliance mattered less);
4. with `--oracle F`, the adaptation an `handover experiment --oracle --json F` study
   learned: its final policy mean at the dynamic report context minus the static one.

The utility is the synthetic rater's with the weights in the code, or, with
`refit_rater`, with weights refitted on the same world first (`handover bench rater-fit`),
as a change of world asks (docs/world.md#the-synthetic-rater).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from app.learning.contexts import AUTHORS
from app.learning.raters import WEIGHTS, UtilityWeights, handover_utility
from sim.params import INITIAL_MEAN, LOW, PARAM_NAMES
from sim.trial import TrialConfig, run_trial

OUTCOMES = (
    "contact_to_release_s",
    "handover_duration_s",
    "peak_human_force_n",
    "peak_bottle_jerk_m_per_s3",
    "taker_speed_kept_ratio",
    "bottle_slip_in_grip_m",
    "bottle_max_tilt_rad",
    "grasp_offset_m",
)
SHORT = {
    "contact_to_release_s": "contact s",
    "handover_duration_s": "time s",
    "peak_human_force_n": "force N",
    "peak_bottle_jerk_m_per_s3": "jerk",
    "taker_speed_kept_ratio": "kept",
    "bottle_slip_in_grip_m": "slip cm",
    "bottle_max_tilt_rad": "tilt deg",
    "grasp_offset_m": "miss cm",
}
SCALE = {
    "bottle_slip_in_grip_m": 100.0,
    "bottle_max_tilt_rad": 180.0 / np.pi,
    "grasp_offset_m": 100.0,
}
PAPER_CONTACT_S = {
    "static": "0.16-0.46 s (the real robot's trials 151-196, not split by speed)",
    "dynamic": "0.3-0.6 s (the paper)",
}
RUNNER_M_PER_S = 1.2  # the `runner` preset's fastest evaluation context (ours)
DISLIKED = {
    "trans_stiffness_x_n_per_m": float(LOW[1]),
    "trans_stiffness_y_n_per_m": float(LOW[2]),
    "trans_stiffness_z_n_per_m": float(LOW[3]),
    "finger_slope_counts_per_n": 0.5,
}
SWEEPS = {
    "trans_stiffness_x_n_per_m": (50.0, 275.0, 500.0),
    "finger_slope_counts_per_n": (0.5, 2.75, 5.0),
}
PAPER_DIRECTION = {  # sign of d(utility)/d(value) the paper's people showed when dynamic
    "trans_stiffness_x_n_per_m": "lower preferred",
    "finger_slope_counts_per_n": "smaller (firmer) preferred",
}


def omega_with(**values: float) -> list[float]:
    """The initial mean with the named parameters set: ω (7,) as a list."""
    omega = INITIAL_MEAN.copy()
    for name, value in values.items():
        omega[PARAM_NAMES.index(name)] = value
    return [float(v) for v in omega]


def _run(job: tuple[float, tuple[float, ...], int, bool]) -> dict[str, Any]:
    context, omega, seed, finger_gear = job
    return run_trial(
        context, np.array(omega), seed, config=TrialConfig(finger_gear=finger_gear)
    ).metrics.as_dict()


def _summary(trials: list[dict[str, Any]], weights: UtilityWeights) -> dict[str, Any]:
    """Success, failure kinds, the true utility's mean, and each outcome's median (successes)."""
    done = [t for t in trials if t["success"]]
    out: dict[str, Any] = {
        "n": len(trials),
        "success_rate": len(done) / len(trials),
        "failures": sorted(str(t["failure_kind"]) for t in trials if not t["success"]),
        "true_utility": statistics.fmean(handover_utility(t, weights) for t in trials),
    }
    for key in OUTCOMES:
        values = [t[key] for t in done if t.get(key) is not None]
        out[key] = statistics.median(values) if values else None
    return out


def run_fidelity(
    seeds: int,
    *,
    workers: int = 2,
    oracle: Path | None = None,
    finger_gear: bool = False,
    refit_rater: bool = False,
) -> dict[str, Any]:
    """The figures of the module docstring; ValueError names a bad argument.

    `finger_gear` runs every trial with fingers a pull cannot push open (TrialConfig);
    `refit_rater` scores them with the rater refitted on that world."""
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    static, dynamic = AUTHORS.report_static_m_per_s, AUTHORS.report_dynamic_m_per_s
    groups: dict[str, tuple[list[float], list[float]]] = {
        "initial static": (list(AUTHORS.eval_static_m_per_s), omega_with()),
        "initial dynamic": (list(AUTHORS.eval_dynamic_m_per_s), omega_with()),
        "disliked static": ([static], omega_with(**DISLIKED)),
        "initial runner 1.2 m/s": ([RUNNER_M_PER_S], omega_with()),
    }
    for name, values in SWEEPS.items():
        for label, context in (("static", static), ("dynamic", dynamic)):
            for value in values:
                groups[f"{name}={value:g} {label}"] = ([context], omega_with(**{name: value}))
    jobs = [
        (c, tuple(omega), seed, finger_gear)
        for contexts, omega in groups.values()
        for c in contexts
        for seed in range(seeds)
    ]
    weights, rater_fit = WEIGHTS, None
    if refit_rater:
        from bench.rater_fit import run_rater_fit

        rater_fit = run_rater_fit(workers=workers, finger_gear=finger_gear)
        weights = UtilityWeights(**rater_fit["fitted"])
    with ProcessPoolExecutor(max_workers=workers) as pool:
        results = list(pool.map(_run, jobs))
    figures: dict[str, Any] = {
        "seeds": seeds,
        "finger_gear": finger_gear,
        "weights": dataclasses.asdict(weights),
        "rater_fit": rater_fit,
        "groups": {},
    }
    k = 0
    for name, (contexts, omega) in groups.items():
        n = len(contexts) * seeds
        figures["groups"][name] = {
            "contexts_m_per_s": contexts,
            "omega": omega,
            **_summary(results[k : k + n], weights),
        }
        k += n
    if oracle is not None:
        figures["oracle"] = oracle_adaptation(oracle)
    return figures


def oracle_adaptation(path: Path) -> dict[str, Any]:
    """Per study seed of an `experiment --json` file: the final policy mean at the dynamic
    report context minus the static one, (d,) per seed, and their mean over seeds."""
    try:
        study = json.loads(path.read_text())
        finals = [records[-1] for records in study["per_seed"]]
        deltas = [np.subtract(r["policy_mean_dynamic"], r["policy_mean_static"]) for r in finals]
        trials = finals[0]["trials"]
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"{path} is not an `handover experiment --json` file: {exc}") from exc
    return {
        "file": str(path),
        "oracle": bool(study.get("oracle", False)),
        "seeds": len(deltas),
        "trials": trials,
        "dynamic_minus_static": [d.tolist() for d in deltas],
        "mean": np.mean(deltas, axis=0).tolist(),
    }


def _cell(key: str, value: float | None) -> str:
    if value is None:
        return f"{'-':>9}"
    return f"{value * SCALE.get(key, 1.0):>9.2f}"


def format_fidelity(figures: dict[str, Any]) -> str:
    g = figures["groups"]
    head = f"{'':<40}{'success':>8}{'utility':>9}" + "".join(f"{SHORT[k]:>9}" for k in OUTCOMES)

    def row(name: str) -> str:
        r = g[name]
        return (
            f"{name:<40}{100 * r['success_rate']:>7.0f}%{r['true_utility']:>9.2f}"
            + "".join(_cell(k, r[k]) for k in OUTCOMES)
            + (f"  failures: {', '.join(r['failures'])}" if r["failures"] else "")
        )

    refit = figures.get("rater_fit") is not None
    lines = [
        f"Seeds 0-{figures['seeds'] - 1} per context; medians over successful trials; "
        "utility: the synthetic rater's mean ("
        + ("refitted on this world first, --refit-rater" if refit else "app/learning/raters.py")
        + ")"
        + ("; fingers a pull cannot open (--finger-gear)" if figures.get("finger_gear") else ""),
    ]
    if refit:
        fitted = ", ".join(f"{k} {v:.3g}" for k, v in figures["weights"].items())
        check = figures["rater_fit"]["check_with_fitted"]
        lines.append(
            f"refitted weights: {fitted}; on the check trials mean {check['mean']:.2f}, "
            "rank correlations with force, time, jerk "
            + ", ".join(f"{check[k]:.2f}" for k in figures["rater_fit"]["people"])
        )
    lines += [
        "",
        "1. The initial policy mean (contact time: static "
        f"{PAPER_CONTACT_S['static']}, dynamic {PAPER_CONTACT_S['dynamic']})",
        head,
        row("initial static"),
        row("initial dynamic"),
        row("initial runner 1.2 m/s"),
        "",
        "2. Low translational stiffness with a stiff finger, static (the paper: released "
        "late, 1-2 s, a failure)",
        head,
        row("disliked static"),
        "",
        "3. One parameter at a time",
    ]
    for name, values in SWEEPS.items():
        low, high = values[0], values[-1]
        lines += [
            "",
            f"{name}: {' -> '.join(f'{v:g}' for v in values)} (paper, dynamic: "
            f"{PAPER_DIRECTION[name]})",
            head,
        ]
        for label in ("static", "dynamic"):
            a, b = g[f"{name}={low:g} {label}"], g[f"{name}={high:g} {label}"]
            lines += [row(f"{name}={v:g} {label}") for v in values]
            lines.append(
                f"{'  change ' + label:<40}{'':>8}"
                f"{b['true_utility'] - a['true_utility']:>+9.2f}"
                + "".join(
                    f"{'-':>9}"
                    if a[k] is None or b[k] is None
                    else f"{(b[k] - a[k]) * SCALE.get(k, 1.0):>+9.2f}"
                    for k in OUTCOMES
                )
            )
    if "oracle" in figures:
        o = figures["oracle"]
        lines += [
            "",
            f"4. Learned adaptation ({o['file']}, {o['seeds']} seeds, {o['trials']} "
            f"trials, {'oracle' if o['oracle'] else 'reward model'}): policy mean "
            "at the dynamic report context minus the static one",
        ]
        lines += [f"{n:<40}{m:>+10.2f}" for n, m in zip(PARAM_NAMES, o["mean"], strict=True)]
    return "\n".join(lines)
