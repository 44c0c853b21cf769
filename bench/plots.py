"""Plots of the learning benchmarks' JSON results (matplotlib, written to PNG files)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def toy_cannon_plot(result: dict[str, Any], path: Path) -> None:
    """Per setting: the authors' evaluation of the policy mean over evaluations (mean over
    seeds), ours solid and the paper's curve dashed where the paper gives one; and the final
    mean ± std over seeds beside the paper's."""
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    settings = result["settings"]
    colours = plt.get_cmap("tab20")(np.linspace(0, 1, max(len(settings), 2)))
    for colour, s in zip(colours, settings, strict=False):
        ax.plot(s["evaluations"], s["curve_mean"], color=colour, label=s["name"])
        if s.get("paper_curve"):
            ax.plot(
                s["paper_curve"]["evaluations"],
                s["paper_curve"]["mean"],
                color=colour,
                ls="--",
                lw=0.9,
            )
    ax.set_xlabel("evaluations (trials)")
    ax.set_ylabel("reward of the policy mean (authors' evaluation)")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("learning curves (dashed: the paper's)")
    names = [s["name"] for s in settings]
    y = np.arange(len(names))
    ax2.errorbar(
        [s["mean"] for s in settings], y, xerr=[s["std"] for s in settings], fmt="o", label="ours"
    )
    paper = [(k, s["paper"]) for k, s in enumerate(settings) if s.get("paper")]
    if paper:
        ax2.errorbar(
            [p["mean"] for _, p in paper],
            [k + 0.25 for k, _ in paper],
            xerr=[p["std"] for _, p in paper],
            fmt="s",
            color="k",
            label="paper",
        )
    ax2.set_yticks(y, names, fontsize=8)
    ax2.invert_yaxis()
    ax2.set_xlabel("final reward, mean ± std over seeds")
    ax2.legend(fontsize=8)
    fig.suptitle(f"toy cannon, {result['seeds']} seed(s) per setting")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def human_feedback_plot(result: dict[str, Any], path: Path) -> None:
    """Per subject and score model: leave-one-trial-out rank correlation and direct-pair
    accuracy (chance 0.5 dashed)."""
    plt = _pyplot()
    rows = result["rows"]
    subjects = list(dict.fromkeys(r["subject"] for r in rows))
    models = list(dict.fromkeys(r["setting"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    width = 0.8 / (len(models) + 1)
    x = np.arange(len(subjects))
    for ax, key, label in (
        (axes[0], "rank_correlation", "rank correlation with held-out score"),
        (axes[1], "direct_pair_accuracy", "held-out direct-pair accuracy"),
    ):
        for k, model in enumerate(models):
            by_subject = {r["subject"]: r for r in rows if r["setting"] == model}
            values = [
                by_subject[s][key] if by_subject[s][key] is not None else np.nan for s in subjects
            ]
            ax.bar(x + k * width, values, width, label=model)
        if key == "rank_correlation":
            nn = {r["subject"]: r["neighbour_rank_correlation"] for r in rows}
            ax.bar(
                x + len(models) * width,
                [nn[s] for s in subjects],
                width,
                label="5-NN",
                color="grey",
            )
        else:
            ax.axhline(0.5, color="k", ls="--", lw=0.8)
        ax.set_xticks(x + width * len(models) / 2, subjects, rotation=30, fontsize=8)
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    fig.suptitle("the reward model on real people's feedback (2016 study)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def refit_plot(result: dict[str, Any], path: Path) -> None:
    """Median seconds per refit against the session's size (`handover bench refit`'s
    "scaling"), total and its two phases, with the issue's 1 s target."""
    plt = _pyplot()
    rows = sorted(result["scaling"], key=lambda r: r["trials"])
    n = [r["trials"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("median_total_s", "total"),
        ("median_hyperparameters_and_map_s", "hyperparameters + MAP"),
        ("median_policy_update_s", "policy update (C-REPS)"),
    ):
        ax.plot(n, [r[key] for r in rows], marker="o", label=label)
    ax.axhline(1.0, color="k", ls="--", lw=0.8, label="target (1 s)")
    ax.set_xlabel("trials in the session (n − 1 preferences, n / 3 scores)")
    ax.set_ylabel("median seconds per refit")
    ax.set_title(f"refit time, {result['restarts']} restart(s), median of {result['repeats']}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def reward_models_plot(result: dict[str, Any], path: Path) -> None:
    """Per reward model: ρ and ρ within context of every seed (dots) and their mean (bar),
    with the estimated score of a perfect model dashed (`handover bench reward-models`)."""
    plt = _pyplot()
    rows = result["variants"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, key, title in ((axes[0], "rho", "ρ"), (axes[1], "rho_within", "ρ within context")):
        x = np.arange(len(rows))
        ax.bar(x, [float(np.mean(r[key])) for r in rows], color="0.8")
        for k, r in enumerate(rows):
            ax.plot(np.full(len(r[key]), k), r[key], "o", color="C0", ms=4)
        ax.axhline(
            result["ceiling"][key], color="k", ls="--", lw=0.8, label="a perfect model (estimate)"
        )
        ax.set_xticks(x, [r["name"] for r in rows], rotation=20, fontsize=8)
        ax.set_title(title)
    axes[0].set_ylabel("Spearman ρ against the true utility (held out)")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"reward models on {result['held_out']} held-out samples, {result['seeds']} seed(s)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
