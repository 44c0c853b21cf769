"""The raters' answers about trials, and their conversion into the reward GP's feedback.

`Score`: a 1-10 score with its rater's id (per-rater offsets in the GP, `reward`);
`Preference`: a comparison of two trials answered "a" / "b" / "equal" / "cant_tell" ("can't
tell" carries no information). `to_feedback` turns them, by trial index, into the GP's
`reward.Feedback` (a ≻ b terms, tie terms, scores and their raters), optionally over a
subset of the trials renumbered in order.

Not to be confused with `reward/feedback.py`, which holds `Feedback` itself (index arrays
over the GP's points): this module is the protocol's side, in trials and answers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from app.learning.choices import PREFERENCE_CHOICES
from app.learning.reward import Feedback


@dataclass(frozen=True)
class Score:
    """A 1-10 score of trial `trial` by rater `rater` (any hashable id)."""

    trial: int
    value: float
    rater: Any = 0


@dataclass(frozen=True)
class Preference:
    """A comparison of trials a and b: answer "a", "b", "equal" or "cant_tell"."""

    a: int
    b: int
    answer: str
    rater: Any = 0

    def __post_init__(self) -> None:
        if self.answer not in PREFERENCE_CHOICES:
            raise ValueError(f"answer must be one of {PREFERENCE_CHOICES}, got {self.answer!r}")


def to_feedback(
    n_trials: int,
    scores: Sequence[Score],
    preferences: Sequence[Preference],
    keep: npt.ArrayLike | None = None,
) -> tuple[Feedback, list[Any]]:
    """The GP's `Feedback` over n_trials points and the rater ids in their numbering: the
    raters who scored first, in offset order, then those who only compared.

    "a" makes a ≻ b, "b" makes b ≻ a, "equal" a tie term, "cant_tell" nothing. keep (n,)
    bool drops trials (and every answer about them) and renumbers the rest in order.
    """
    kept = np.ones(n_trials, dtype=bool) if keep is None else np.asarray(keep, dtype=bool)
    if kept.shape != (n_trials,):
        raise ValueError(f"keep must have shape ({n_trials},)")
    new_index = np.cumsum(kept) - 1

    def ok(i: int) -> bool:
        if not 0 <= i < n_trials:
            raise ValueError(f"feedback refers to trial {i}, but there are only {n_trials}")
        return bool(kept[i])

    preferred, other, tie_a, tie_b = [], [], [], []
    preference_by, tie_by = [], []
    for p in preferences:
        kept_pair = ok(p.a) & ok(p.b)  # raises for an unknown trial
        if p.a == p.b:
            raise ValueError(f"a preference compares trial {p.a} with itself")
        if not kept_pair or p.answer == "cant_tell":
            continue
        a, b = int(new_index[p.a]), int(new_index[p.b])
        if p.answer == "a":
            preferred.append(a)
            other.append(b)
            preference_by.append(p.rater)
        elif p.answer == "b":
            preferred.append(b)
            other.append(a)
            preference_by.append(p.rater)
        else:
            tie_a.append(a)
            tie_b.append(b)
            tie_by.append(p.rater)
    rated = [s for s in scores if ok(s.trial)]
    # raters who scored first (the offsets are theirs), then those who only compared
    rater_ids = list(dict.fromkeys([s.rater for s in rated] + preference_by + tie_by))
    number = {r: i for i, r in enumerate(rater_ids)}
    fb = Feedback(
        n_points=int(kept.sum()),
        preferred=np.asarray(preferred, dtype=np.int64),
        other=np.asarray(other, dtype=np.int64),
        tie_a=np.asarray(tie_a, dtype=np.int64),
        tie_b=np.asarray(tie_b, dtype=np.int64),
        score_index=np.asarray([new_index[s.trial] for s in rated], dtype=np.int64),
        score_value=np.asarray([s.value for s in rated], dtype=np.float64),
        score_rater=np.asarray([number[s.rater] for s in rated], dtype=np.int64),
        preference_rater=np.asarray([number[r] for r in preference_by], dtype=np.int64),
        tie_rater=np.asarray([number[r] for r in tie_by], dtype=np.int64),
    )
    return fb, rater_ids


def feedback_before(
    new: int, scores: Sequence[Score], preferences: Sequence[Preference]
) -> tuple[list[Score], list[Preference]] | None:
    """The feedback about trials before `new` only (scores of trials < new, comparisons of
    two such trials), or None when it holds no informative answer (no score, and no
    comparison other than "cant_tell"): what the information criteria ask with when they
    choose trial new's partner. Without an informative answer nothing tells the trials
    apart, and the choice falls back to the previous trial (`query_choice`)."""
    before = [s for s in scores if s.trial < new]
    compared = [p for p in preferences if p.a < new and p.b < new]
    if not before and all(p.answer == "cant_tell" for p in compared):
        return None
    return before, compared
