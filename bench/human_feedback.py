"""The reward model on real people: the 2016 follow-up study's ratings and preferences.

Per subject and score model (the paper's Gaussian, our ordinal with fixed or learned
cutpoints), leave one rated trial out:
drop its rating and every direct preference that names it, fit the GP (hyperparameters on
the evidence, in every fold, so nothing of the held-out trial leaks in), and predict its
latent reward. Report the rank correlation of the predictions with the held-out ratings
over all folds, and the accuracy on the held-out direct preferences.

The study's tool also derived a pair from every two ratings that differ by more than 1
(`direct: false`); those are a function of the ratings, so only ratings and direct pairs
are used. Scores with decimals (6.5, 8.55) enter the ordinal model rounded, halves up.

The scores' unknown mean is a latent offset (one rater, σ_o = 5): with a zero-mean prior on
raw 1-10 scores a flat fit predicts the mean of the other ratings, which under
leave-one-out is exactly anti-monotone in the held-out score (rank correlation −1).
Beside the GP the table shows a baseline: the mean rating of the 5 nearest rated trials in
parameter space.

Settings chosen on people they never saw (`held_out_selection`, leave one subject out): for
each person, the setting (`SETTINGS`: the score model and, for learned cutpoints, the width
of the prior on their gaps) with the best mean rank correlation over the other six people,
and that person's figures under it. The per-setting rows above it are in-sample for
whoever chose among them; the held-out selection is the figure to report.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from app.learning import kernels, reward
from app.learning.blas import single_threaded_blas

SCORE_MODELS = ("gaussian", "ordinal", "ordinal-learned")
"""The paper's Gaussian on raw scores; ordinal with the fixed half-way cutpoints; ordinal with
the cutpoints fitted on the evidence beside σ_f and ℓ (`learn_cutpoints`), with a weak prior
on the log gaps between cutpoints (N(0, 1²): without it the gaps of levels a person never
used collapse or run to their bounds, and the mean rank correlation here fell from 0.63 to
0.59; with σ = 0.25 / 0.5 / 1 it was 0.61 / 0.64 / 0.65, one run each)."""
CUTPOINT_GAP_PRIOR_STD = 1.0
SETTINGS: dict[str, tuple[str, float | None]] = {
    "gaussian": ("gaussian", None),
    "ordinal": ("ordinal", None),
    "ordinal-learned": ("ordinal-learned", CUTPOINT_GAP_PRIOR_STD),
    "ordinal-learned-gap0.5": ("ordinal-learned", 0.5),
    "ordinal-learned-gap0.25": ("ordinal-learned", 0.25),
}
"""Every setting the held-out selection chooses among: name -> (score model, prior std of
the learned cutpoints' log gaps, or None)."""


@dataclass(frozen=True)
class Subject:
    name: str
    x: np.ndarray  # (n, 4) normalised parameters
    rated: np.ndarray  # (r,) trial indices
    scores: np.ndarray  # (r,)
    preferred: np.ndarray  # (p,) direct pairs only
    other: np.ndarray


def load_subject(path: Path) -> Subject:
    data = json.loads(path.read_text())
    params = np.asarray(data["parameters"], dtype=np.float64)
    x = kernels.normalise(params, data["parameter_min"], data["parameter_max"])
    ratings = data["ratings"]
    direct = [p for p in data["preferences"] if p["direct"]]
    return Subject(
        name=str(data.get("subject", path.stem)),
        x=np.clip(x, 0.0, 1.0),
        rated=np.array([r["trial"] for r in ratings], dtype=np.int64),
        scores=np.array([r["score"] for r in ratings], dtype=np.float64),
        preferred=np.array([p["preferred"] for p in direct], dtype=np.int64),
        other=np.array([p["other"] for p in direct], dtype=np.int64),
    )


SCORE_MEAN_STD = 5.0
NEIGHBOURS = 5


def _initial(score_model: str, dim: int) -> reward.Hyperparameters:
    return reward.Hyperparameters(
        signal_std=3.0,
        lengthscales=np.full(dim, 0.5),
        preference_noise_std=1.0,
        score_noise_std=1.0,
        score_model="gaussian" if score_model == "gaussian" else "ordinal",
        rater_offset_std=SCORE_MEAN_STD,
    )


def nearest_neighbour_prediction(subject: Subject, held: int, keep: np.ndarray) -> float:
    """Mean rating of the NEIGHBOURS rated trials nearest to trial `held` (kept ones only)."""
    others = subject.rated[keep]
    distances = np.linalg.norm(subject.x[others] - subject.x[held], axis=1)
    nearest = np.argsort(distances)[:NEIGHBOURS]
    return float(subject.scores[keep][nearest].mean())


def leave_one_out(
    subject: Subject, setting: str, *, fold_every: int = 1, restarts: int = 0, seed: int = 0
) -> dict[str, Any]:
    """Rank correlation and held-out direct-pair accuracy for one subject and setting
    (`SETTINGS`: a score model, or learned cutpoints with a prior width).

    fold_every > 1 holds out only every k-th rated trial (a quicker estimate).
    """
    if setting not in SETTINGS:
        raise ValueError(f"setting must be one of {tuple(SETTINGS)}, got {setting!r}")
    score_model, gap_prior_std = SETTINGS[setting]
    single_threaded_blas()
    rng = np.random.default_rng(seed)
    scores = (
        subject.scores
        if score_model == "gaussian"
        else reward.score_levels(subject.scores).astype(np.float64)
    )
    predictions, baseline, truths, correct, asked = [], [], [], 0, 0
    for k in range(0, len(subject.rated), fold_every):
        held = int(subject.rated[k])
        keep = subject.rated != held
        pair_keep = (subject.preferred != held) & (subject.other != held)
        fb = reward.Feedback(
            n_points=len(subject.x),
            preferred=subject.preferred[pair_keep],
            other=subject.other[pair_keep],
            score_index=subject.rated[keep],
            score_value=scores[keep],
        )
        fitted = reward.fit_hyperparameters(
            subject.x,
            fb,
            _initial(score_model, subject.x.shape[1]),
            rng=rng,
            restarts=restarts,
            learn_cutpoints=score_model == "ordinal-learned",
            cutpoint_gap_prior_std=gap_prior_std,
        )
        mean, _ = fitted.fit.predict(subject.x)
        predictions.append(float(mean[held]))
        baseline.append(nearest_neighbour_prediction(subject, held, keep))
        truths.append(float(subject.scores[k]))
        for i, j in zip(subject.preferred[~pair_keep], subject.other[~pair_keep], strict=True):
            asked += 1
            correct += int(mean[i] > mean[j])

    def rank(pred: list[float]) -> float:
        return float(spearmanr(pred, truths)[0]) if len(set(truths)) > 1 else float("nan")

    return {
        "subject": subject.name,
        "setting": setting,
        "score_model": score_model,
        "folds": len(predictions),
        "rank_correlation": rank(predictions),
        "neighbour_rank_correlation": rank(baseline),
        "direct_pairs_held_out": asked,
        "direct_pair_accuracy": correct / asked if asked else None,
        "last_fold_cutpoints": [float(c) for c in fitted.hyp.cutpoints],
        "last_fold_signal_std": fitted.hyp.signal_std,
    }


def _job(args: tuple[str, str, int, int]) -> dict[str, Any]:
    path, model, fold_every, restarts = args
    return leave_one_out(load_subject(Path(path)), model, fold_every=fold_every, restarts=restarts)


def run_benchmark(
    data_dir: Path, *, fold_every: int = 1, restarts: int = 0, workers: int = 2
) -> dict[str, Any]:
    files = sorted(data_dir.glob("*.json"))
    if not files:
        raise ValueError(f"no subject files (*.json) in {data_dir}")
    jobs = [(str(f), setting, fold_every, restarts) for f in files for setting in SETTINGS]
    with ProcessPoolExecutor(max_workers=workers, initializer=single_threaded_blas) as pool:
        rows = list(pool.map(_job, jobs))
    summary = {}
    for setting in SETTINGS:
        mine = [r for r in rows if r["setting"] == setting]
        accs = [r["direct_pair_accuracy"] for r in mine if r["direct_pair_accuracy"] is not None]
        summary[setting] = {
            "mean_rank_correlation": float(np.nanmean([r["rank_correlation"] for r in mine])),
            "mean_neighbour_rank_correlation": float(
                np.nanmean([r["neighbour_rank_correlation"] for r in mine])
            ),
            "mean_direct_pair_accuracy": float(np.mean(accs)) if accs else None,
        }
    return {
        "rows": rows,
        "summary": summary,
        "held_out_selection": held_out_selection(rows),
        "fold_every": fold_every,
    }


def held_out_selection(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Leave one subject out: per subject, the setting with the best mean rank correlation
    over the other subjects (ties: the first in `SETTINGS`), and the subject's own figures
    under it; then their means. rows: `leave_one_out` results, one per subject and setting.
    """
    subjects = list(dict.fromkeys(r["subject"] for r in rows))
    if len(subjects) < 2:
        raise ValueError("choosing a setting without a subject needs two subjects or more")
    by = {(r["subject"], r["setting"]): r for r in rows}
    settings = [s for s in SETTINGS if any(r["setting"] == s for r in rows)]
    chosen_rows = []
    for subject in subjects:

        def score_without(setting: str, held: str = subject) -> float:
            values = [by[(o, setting)]["rank_correlation"] for o in subjects if o != held]
            finite = [v for v in values if np.isfinite(v)]
            return float(np.mean(finite)) if finite else -np.inf

        best = max(settings, key=score_without)  # max keeps the first of equal ones
        row = by[(subject, best)]
        chosen_rows.append(
            {
                "subject": subject,
                "setting": best,
                "rank_correlation": row["rank_correlation"],
                "neighbour_rank_correlation": row["neighbour_rank_correlation"],
                "direct_pair_accuracy": row["direct_pair_accuracy"],
            }
        )
    accs = [r["direct_pair_accuracy"] for r in chosen_rows if r["direct_pair_accuracy"] is not None]
    return {
        "rows": chosen_rows,
        "mean_rank_correlation": float(np.nanmean([r["rank_correlation"] for r in chosen_rows])),
        "mean_neighbour_rank_correlation": float(
            np.nanmean([r["neighbour_rank_correlation"] for r in chosen_rows])
        ),
        "mean_direct_pair_accuracy": float(np.mean(accs)) if accs else None,
    }


def format_table(result: dict[str, Any]) -> str:
    lines = [
        f"{'subject':<10}{'setting':<24}{'folds':>6}{'rank corr':>11}{'5-NN':>7}"
        f"{'pairs':>7}{'pair acc':>10}"
    ]
    for r in result["rows"]:
        acc = r["direct_pair_accuracy"]
        lines.append(
            f"{r['subject']:<10}{r['setting']:<24}{r['folds']:>6}"
            f"{r['rank_correlation']:>11.2f}{r['neighbour_rank_correlation']:>7.2f}"
            f"{r['direct_pairs_held_out']:>7}{'-' if acc is None else f'{acc:.2f}':>10}"
        )
    for setting, s in result["summary"].items():
        acc = s["mean_direct_pair_accuracy"]
        lines.append(
            f"mean {setting:<24} rank correlation {s['mean_rank_correlation']:.2f} "
            f"(5-NN {s['mean_neighbour_rank_correlation']:.2f}), direct-pair accuracy "
            f"{'-' if acc is None else f'{acc:.2f}'} (chance 0.5) [in-sample for a choice]"
        )
    held = result["held_out_selection"]
    lines.append("")
    lines.append("chosen without the subject (best mean rank correlation over the others):")
    for r in held["rows"]:
        acc = r["direct_pair_accuracy"]
        lines.append(
            f"{r['subject']:<10}{r['setting']:<24}{r['rank_correlation']:>11.2f}"
            f"{'-' if acc is None else f'{acc:.2f}':>10}"
        )
    acc = held["mean_direct_pair_accuracy"]
    lines.append(
        f"mean held out: rank correlation {held['mean_rank_correlation']:.2f} "
        f"(5-NN {held['mean_neighbour_rank_correlation']:.2f}), direct-pair accuracy "
        f"{'-' if acc is None else f'{acc:.2f}'}"
    )
    return "\n".join(lines)
