"""The headless study's table and plot (`handover experiment`, `experiment-pool`): the
figures of `bench.experiment.run_benchmark`'s result (or `pool`'s) as text and as a PNG,
with the paper's curve beside ours.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.experiment import GOAL_SUCCESS, GOAL_UTILITY, PAPER_CURVE


def _pm(mean: float, std: float) -> str:
    return "-" if not math.isfinite(mean) else f"{mean:.2f} ± {std:.2f}"


def _kl_ess(result: dict[str, Any], k: int) -> str:
    """The achieved KL and the effective sample size of the update that made record k's
    policy, means over seeds ("-" for the initial policy, or a file without them)."""
    kl = result.get("kl_mean", [math.nan] * (k + 1))[k]
    ess = result.get("ess_mean", [math.nan] * (k + 1))[k]
    return "-" if not (math.isfinite(kl) and math.isfinite(ess)) else f"{kl:.2f} / {ess:.0f}"


def format_table(result: dict[str, Any]) -> str:
    """Curve table (true utility of the policy mean and of the exploring policy, static /
    dynamic, the model's estimate, success, feedback), then the policy's adaptation."""
    header = (
        "trials",
        "mean policy",
        "static",
        "dynamic",
        "exploring",
        "expl. static",
        "expl. dynamic",
        "latent (mean)",
        "KL / ESS",
        "batch succ.",
        "pref/tie/score",
        "paper",
    )
    rows: list[tuple[str, ...]] = [header]
    for k, n in enumerate(result["trials"]):

        def cell(key: str, k: int = k) -> str:
            return _pm(result[f"{key}_mean"][k], result[f"{key}_std"][k])

        paper = PAPER_CURVE.get(n)
        rows.append(
            (
                str(n),
                cell("true_utility"),
                cell("true_utility_static"),
                cell("true_utility_dynamic"),
                cell("true_utility_exploring"),
                cell("true_utility_exploring_static"),
                cell("true_utility_exploring_dynamic"),
                cell("latent_reward"),
                _kl_ess(result, k),
                f"{result['batch_success_rate_mean'][k]:.0%}",
                f"{result['n_preferences'][k]}/{result['n_ties'][k]}/{result['n_scores'][k]}",
                "-" if paper is None else f"{paper[0]:.2f} ± {paper[1]:.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(
        f"true utility 1-10 (the rater's ground truth), mean ± std over "
        f"{result['seeds']} seed(s); KL: the update's achieved KL (bound "
        f"{result.get('config', {}).get('kl_bound', '?')}), ESS: its effective "
        f"sample size of {result.get('config', {}).get('n_artificial', '?')}; "
        f"feedback counts summed over seeds; "
        f"failed updates {result['failed_updates']}; utility {result['utility']}"
        + (
            "; ORACLE: updates weigh the true utility, not the model"
            if result.get("oracle")
            else ""
        )
        + (
            "; THROUGH THE SERVER: each seed ran as a session of an in-process server "
            "(bench/experiment_server.py; no latent estimate)"
            if result.get("through_server")
            else ""
        )
    )
    if result.get("oracle"):
        rho = [
            f"{n}: {_pm(m, sd)}"
            for n, m, sd in zip(
                result["trials"],
                result["model_rank_correlation_mean"],
                result["model_rank_correlation_std"],
                strict=True,
            )
            if math.isfinite(m)
        ]
        lines.append(
            "Spearman ρ of the GP's posterior mean against the true utility on "
            "the artificial samples of the update that made each row's policy: " + ", ".join(rho)
        )
    lines.append("")
    names = result["parameter_names"]
    first, last = result["trials"][0], result["trials"][-1]
    width = max(len(n) for n in names)
    lines.append(
        f"{'policy mean':<{width}}  {'initial':>9}  {'static@' + str(last):>11}  "
        f"{'dynamic@' + str(last):>12}  dynamic − static"
    )
    for name in names:
        s = result["policy_mean_static"][name]
        d = result["policy_mean_dynamic"][name]
        lines.append(
            f"{name:<{width}}  {s[0]:>9.3g}  {s[-1]:>11.3g}  {d[-1]:>12.3g}  {d[-1] - s[-1]:+.3g}"
        )
    g = result["goals"]
    lines.append(
        f"(static {result.get('report_static', 0.2)} m/s, dynamic "
        f"{result.get('report_dynamic', 1.2)} m/s; means over seeds; initial at "
        f"{first} trials)"
    )
    lines.append("")
    lines.append(
        f"goals: utility at 70 trials {g['utility_at_70_mean_policy']:.2f} (mean policy), "
        f"{g['utility_at_70_exploring']:.2f} (exploring) vs 8.0; first ≥ 8.0 at "
        f"{g['first_trials_at_8_mean_policy']} / {g['first_trials_at_8_exploring']} trials; "
        f"batch success after learning {g['batch_success_after_learning']:.0%} vs 95%; "
        f"x stiffness lower when dynamic: {g['x_stiffness_lower_when_dynamic']}; "
        f"finger firmer when dynamic: {g['finger_firmer_when_dynamic']}"
    )
    lines.extend(_panel_lines(result.get("panel"), int(result.get("raters_per_trial", 1))))
    return "\n".join(lines)


def _panel_lines(panel: list[dict[str, Any]] | None, raters_per_trial: int = 1) -> list[str]:
    """The panel's raters (in turn, `raters_per_trial` a trial), how each answers, its
    fitted noise scale after the last refit (mean over seeds; "-" without per-rater noise;
    with one per kind, its comparisons' and its scores'), and per seed its answers when the
    reward model first fitted it a noise scale of 3 or more (the dashboard's flag; "-":
    never)."""
    if not panel:
        return []
    who = "raters (in turn)" if raters_per_trial == 1 else f"raters ({raters_per_trial} a trial)"
    lines = [
        "",
        f"{who:<26}compare noise  score noise  offset  scale  fitted κ"
        "  (scores')  flagged at (answers, per seed)",
    ]

    def mean_of(values: list[float | None]) -> str:
        known = [k for k in values if k is not None]
        return f"{sum(known) / len(known):.2f}" if known else "-"

    for r in panel:
        how = "random" if r["random"] else f"{r['compare_noise']:.2f}"
        scale = f"{r['scale'][0]}-{r['scale'][1]}"
        lines.append(
            f"{r['name']:<26}{how:>13}{r['score_noise']:>13.2f}{r['score_offset']:>8.1f}"
            f"{scale:>7}"
            f"{mean_of(r['noise_scale']):>10}{mean_of(r.get('score_noise_scale', [])):>11}"
            f"  {', '.join('-' if n is None else str(n) for n in r.get('flagged_at_answers', []))}"
        )
    return lines


def write_plot(result: dict[str, Any], path: Path) -> None:
    """True utility over trials (mean ± std over seeds) for the mean and exploring policy,
    static and dynamic, with the paper's curve; and the batches' success rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = np.asarray(result["trials"])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for key, label in (
        ("true_utility", "mean policy"),
        ("true_utility_static", "mean policy, static"),
        ("true_utility_dynamic", "mean policy, dynamic"),
        ("true_utility_exploring", "exploring policy"),
        ("latent_reward", "model's estimate (mean policy)"),
    ):
        m = np.asarray(result[f"{key}_mean"], dtype=np.float64)
        s = np.asarray(result[f"{key}_std"], dtype=np.float64)
        ax.plot(trials, m, marker="o", label=label)
        ax.fill_between(trials, m - s, m + s, alpha=0.15)
    paper = sorted(PAPER_CURVE.items())
    ax.errorbar(
        [n for n, _ in paper],
        [v[0] for _, v in paper],
        yerr=[v[1] for _, v in paper],
        color="k",
        ls="--",
        label="paper",
    )
    ax.axhline(GOAL_UTILITY, color="grey", lw=0.8)
    ax.set_xlabel("trials")
    ax.set_ylabel("true utility (1-10)")
    ax.legend(fontsize=8)
    ax2.plot(trials, result["batch_success_rate_mean"], marker="o", label="batch trials")
    ax2.plot(trials, result["eval_success_rate_mean"], marker="s", label="mean policy (eval)")
    ax2.axhline(GOAL_SUCCESS, color="grey", lw=0.8)
    ax2.set_xlabel("trials")
    ax2.set_ylabel("success rate")
    ax2.set_ylim(0, 1.05)
    ax2.legend(fontsize=8)
    fig.suptitle(f"headless handover study, {result['seeds']} seed(s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
