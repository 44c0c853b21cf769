"""The `handover` command as a user runs it: a real subprocess, stdout carrying only JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim import trajectory

HANDOVER = [sys.executable, "-m", "app.cli"]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*HANDOVER, *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_simulate_prints_only_the_metrics_json_and_writes_files(tmp_path: Path) -> None:
    out = tmp_path / "trial"
    proc = run("simulate", "--speed", "0.3", "--seed", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads(proc.stdout)  # nothing but the JSON on stdout
    assert set(metrics) >= {
        "success",
        "failure_kind",
        "contact_to_release_s",
        "peak_human_force_n",
        "peak_bottle_jerk_m_per_s3",
    }
    assert "argv[0]" in proc.stderr or "pybullet" in proc.stderr  # banners went to stderr
    for name in ("trajectory.npz", "trajectory.json", "replay.viser"):
        assert (out / name).stat().st_size > 0
    loaded = trajectory.load(out / "trajectory.npz")
    assert loaded.meta["seed"] == 2
    assert loaded.meta["metrics"] == metrics
    assert np.isclose(loaded.meta["context_m_per_s"], 0.3)


def test_simulate_with_named_params_and_bad_params(tmp_path: Path) -> None:
    bad = run("simulate", "--speed", "0.3", "--params", "[1, 2, 3]", "--out", str(tmp_path))
    assert bad.returncode != 0
    assert "shape (7,)" in bad.stderr
    out_of_box = run(
        "simulate",
        "--speed",
        "0.3",
        "--out",
        str(tmp_path),
        "--params",
        json.dumps([9.0, 275, 450, 275, 2.75, 0.2, 0.55]),
    )
    assert out_of_box.returncode != 0
    assert "rot_stiffness_nm_per_rad = 9 is outside its bounds [0.5, 5]" in out_of_box.stderr
    too_fast = run("simulate", "--speed", "9", "--out", str(tmp_path))
    assert too_fast.returncode != 0 and "context speed 9.0 m/s is outside" in too_fast.stderr
    assert not (tmp_path / "trajectory.npz").exists()  # nothing half-written
