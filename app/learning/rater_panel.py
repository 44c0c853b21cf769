"""A panel of synthetic raters for the headless study: people who differ (ours; issue 16).

Every panel rater judges the same ground truth, the study's utility of the outcome
(`raters.SyntheticRater.utility`), and differs from the others in how it answers:
- noise: its comparison noise and score noise (as `SyntheticRater`'s);
- tie habit: how wide a difference it still calls "equal" (`tie_threshold`);
- scale use: a constant offset on its scores, and the part of the 1-10 scale it uses (a
  score s is mapped linearly from 1-10 onto [low, high] and rounded: (5, 8) is a rater who
  gives 5-8 only);
- attention: a random clicker answers every comparison with a fair coin ("a" or "b") and
  scores uniformly on its scale, whatever it was shown.

A study with a panel gives trial i's feedback to panel rater i mod k (each its share, in
turn), and every answer names its rater, so that the reward model can fit each rater's own
noise (`ProtocolConfig.rater_noise`). `parse_panel` reads a panel from JSON. Pure numpy.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.learning.raters import Outcome, SyntheticRater


@dataclass(frozen=True)
class PanelRater:
    """One rater of a panel (module docstring); the defaults are `SyntheticRater`'s."""

    name: str
    compare_noise: float = 0.4
    score_noise: float = 0.7
    tie_threshold: float = 0.3
    score_offset: float = 0.0
    scale: tuple[int, int] = (1, 10)
    random: bool = False

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("a panel rater needs a name")
        for field in ("compare_noise", "score_noise", "tie_threshold"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"rater {self.name!r}: {field} must be >= 0, got {value!r}")
        if not math.isfinite(self.score_offset):
            raise ValueError(f"rater {self.name!r}: score_offset must be finite")
        low, high = self.scale
        if not (1 <= low <= high <= 10):
            raise ValueError(f"rater {self.name!r}: scale must be 1 <= low <= high <= 10")

    def _person(self, truth: SyntheticRater) -> SyntheticRater:
        return dataclasses.replace(
            truth,
            compare_noise=self.compare_noise,
            score_noise=self.score_noise,
            tie_threshold=self.tie_threshold,
        )

    def compare(
        self, truth: SyntheticRater, a: Outcome, b: Outcome, rng: np.random.Generator
    ) -> str:
        """ "a", "b" or "equal" about outcomes a and b under the ground truth `truth`."""
        if self.random:
            return "a" if rng.uniform() < 0.5 else "b"
        return self._person(truth).compare(a, b, rng)

    def score(
        self, truth: SyntheticRater, outcome: Outcome, rng: np.random.Generator
    ) -> int | None:
        """A score on its part of the scale, or None when it does not bother."""
        low, high = self.scale
        if self.random:
            return int(rng.integers(low, high + 1))
        given = self._person(truth).score(outcome, rng)
        if given is None:
            return None
        moved = low + (given - 1) * (high - low) / 9.0 + self.score_offset
        return int(min(high, max(low, round(moved))))


def parse_panel(spec: str) -> list[PanelRater]:
    """A panel from JSON: a list of objects with `PanelRater`'s fields (`name` required),
    given inline or as the path of a file holding it. ValueError naming what is wrong."""
    text = spec
    if not spec.lstrip().startswith("["):
        try:
            text = Path(spec).read_text()
        except OSError as exc:
            raise ValueError(
                f"--raters must be a JSON list of raters or a file of one: cannot read "
                f"{spec[:80]!r} ({exc.strerror})"
            ) from exc
    try:
        items = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(
            f"--raters must be a JSON list of raters (or a file of one): {exc}"
        ) from exc
    if not isinstance(items, list) or not items:
        raise ValueError("--raters must be a non-empty JSON list of raters")
    fields = {f.name for f in dataclasses.fields(PanelRater)}
    panel = []
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise ValueError(f"rater {k} must be a JSON object, got {item!r}")
        unknown = sorted(set(item) - fields)
        if unknown:
            raise ValueError(f"rater {k}: unknown field(s) {unknown}; known: {sorted(fields)}")
        values: dict[str, Any] = dict(item)
        if "scale" in values:
            values["scale"] = tuple(values["scale"])
        panel.append(PanelRater(**values))
    names = [r.name for r in panel]
    if len(set(names)) != len(names):
        raise ValueError(f"the panel's rater names must differ, got {names}")
    return panel


def raters_of(panel: Sequence[PanelRater], trial_index: int, k: int) -> list[PanelRater]:
    """The k panel raters who each give trial `trial_index` feedback: panel[(i·k + r) mod n]
    for r = 0..k−1, so that k consecutive raters take each trial, the next trial the next
    k, and over n trials every rater answers k of them (k = 1: each its share in turn).

    Raises ValueError unless 1 <= k <= n (k raters must differ)."""
    n = len(panel)
    if not 1 <= k <= n:
        raise ValueError(f"raters_per_trial must be between 1 and the panel's {n} raters, got {k}")
    return [panel[(trial_index * k + r) % n] for r in range(k)]
