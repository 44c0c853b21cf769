"""`handover experiment`'s refusals, as a user meets them (a real subprocess)."""

from __future__ import annotations

import pytest

from tests.cli.test_simulate_cli import run


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--raters-per-trial", "2"], "raters_per_trial 2 needs a panel"),
        (
            ["--raters", '[{"name": "ann"}]', "--raters-per-trial", "2"],
            "between 1 and the panel's 1 raters, got 2",
        ),
        (["--through-server", "--raters-per-trial", "2"], "--raters-per-trial"),
    ],
)
def test_raters_per_trial_is_refused_where_it_cannot_be_met(args: list[str], message: str) -> None:
    result = run("experiment", "--trials", "40", "--seeds", "1", *args)
    assert result.returncode == 2
    assert message in " ".join(result.stderr.replace("│", " ").split())  # the box unwrapped
