"""`handover bench refit`: a table, standard JSON and a scaling plot from real refits."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.refit import format_table, run_benchmark
from tests.bench.test_plots import _png_size


def test_the_command_times_real_refits_and_draws_the_scaling(tmp_path: Path) -> None:
    out, png = tmp_path / "refit.json", tmp_path / "refit.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "bench",
            "refit",
            "--trials",
            "40",
            "--repeats",
            "1",
            "--json",
            str(out),
            "--plot",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("refit at 40 trials, 39 preferences, 13 scores")
    figures = json.loads(out.read_text())
    assert [row["trials"] for row in figures["scaling"]] == [10, 20, 30, 40]
    assert figures["scaling"][-1]["median_total_s"] == figures["median_total_s"]
    for row in [figures, *figures["scaling"]]:
        assert row["median_hyperparameters_and_map_s"] > 0 and row["median_policy_update_s"] > 0
    assert _png_size(png) == (720, 480)  # 6 x 4 in at 120 dpi


def test_bad_sizes_are_refused_and_the_table_lists_each_size() -> None:
    with pytest.raises(ValueError, match="at least 3 trials"):
        run_benchmark(20, repeats=1, restarts=0, sizes=[2, 20])
    with pytest.raises(ValueError, match="trials >= 3"):
        run_benchmark(2, repeats=1, restarts=0)
    figures = run_benchmark(12, repeats=1, restarts=0, sizes=[6, 12])
    table = format_table(figures)
    assert "at    6 trials" in table and "at   12 trials" in table
