"""Settings chosen on people they never saw (bench.human_feedback.held_out_selection)."""

from __future__ import annotations

import pytest

from bench.human_feedback import held_out_selection


def _row(subject: str, setting: str, rank: float, acc: float | None) -> dict[str, object]:
    return {
        "subject": subject,
        "setting": setting,
        "rank_correlation": rank,
        "neighbour_rank_correlation": 0.0,
        "direct_pair_accuracy": acc,
    }


def test_each_subject_gets_the_setting_best_on_the_others_and_is_scored_under_it() -> None:
    """A: gaussian 0.9, ordinal 0.1; B: 0.2, 0.6; C: 0.3, 0.5. Without A the others favour
    ordinal (0.55 against 0.25), so A scores 0.1; without B, gaussian (0.6 against 0.3): B
    scores 0.2; without C, gaussian (0.55 against 0.35): C scores 0.3. Held out: 0.2, where
    choosing gaussian on everybody (mean 0.47) would report 0.47."""
    table = {"A": (0.9, 0.1), "B": (0.2, 0.6), "C": (0.3, 0.5)}
    rows = [
        _row(s, setting, value, 0.5 + 0.1 * k)
        for k, (s, values) in enumerate(table.items())
        for setting, value in zip(("gaussian", "ordinal"), values, strict=True)
    ]
    held = held_out_selection(rows)
    assert [(r["subject"], r["setting"]) for r in held["rows"]] == [
        ("A", "ordinal"),
        ("B", "gaussian"),
        ("C", "gaussian"),
    ]
    assert held["mean_rank_correlation"] == pytest.approx((0.1 + 0.2 + 0.3) / 3)
    assert held["mean_direct_pair_accuracy"] == pytest.approx((0.5 + 0.6 + 0.7) / 3)


def test_a_selection_needs_two_subjects() -> None:
    with pytest.raises(ValueError, match="two subjects"):
        held_out_selection([_row("A", "gaussian", 0.5, None)])
