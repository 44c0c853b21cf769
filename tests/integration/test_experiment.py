"""The headless study on the real simulator: jobs replay, and `handover experiment` runs
end to end (a tiny oracle study) with a pluggable utility, writing JSON and a plot."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.learning.jobs import plan_batch, policy_callable
from app.learning.protocol import ProtocolConfig
from bench.experiment import parameter_space, simulate_trial

SPACE = parameter_space()


def test_a_job_replays_identically_on_the_simulator() -> None:
    policy = SPACE.initial_policy()
    job = plan_batch(policy, 1, np.random.default_rng(11), ProtocolConfig())[0]
    fn = policy_callable(policy, SPACE, job.z)
    first = simulate_trial(job.context_m_per_s, fn, job.seed)
    again = simulate_trial(job.context_m_per_s, policy_callable(policy, SPACE, job.z), job.seed)
    assert first.metrics == again.metrics
    assert first.omega is not None and again.omega is not None
    np.testing.assert_array_equal(first.omega, again.omega)
    # the robot acted on its estimate: ω is the job's policy sample there, inside the box
    assert first.context_estimated_m_per_s is not None
    np.testing.assert_allclose(first.omega, fn(first.context_estimated_m_per_s))
    assert np.all((first.omega >= SPACE.low) & (first.omega <= SPACE.high))


UTILITY = """
def success_only(outcome):
    return 10.0 if outcome["success"] else 1.0
"""


def test_experiment_cli_writes_the_figures(tmp_path: Path) -> None:
    utility = tmp_path / "mine.py"
    utility.write_text(UTILITY)
    out, png = tmp_path / "experiment.json", tmp_path / "experiment.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "experiment",
            "--trials",
            "8",
            "--seeds",
            "1",
            "--initial-trials",
            "4",
            "--batch-size",
            "4",
            "--eval-seeds",
            "1",
            "--workers",
            "2",
            "--utility",
            f"{utility}:success_only",
            "--json",
            str(out),
            "--plot",
            str(png),
            "--score-model",
            "ordinal",
            "--query",
            "random",
            "--comparisons",
            "2",
            "--oracle",
            "--artificial",
            "12",
            "--reward-hyperparameters",
            "fixed",
            "--reward-lengthscale",
            "5",
            "--reward-signal-std",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("trials")  # the table, no banner, on stdout
    assert "experiment" in proc.stderr  # the progress bar went to stderr
    result = json.loads(out.read_text())
    for key in (
        "trials",
        "true_utility_mean",
        "true_utility_std",
        "latent_reward_mean",
        "success_rate",
        "true_utility_static_mean",
        "true_utility_dynamic_mean",
        "policy_mean_static",
        "policy_mean_dynamic",
    ):
        assert key in result
    assert result["trials"] == [4, 8]
    assert result["utility"].endswith("mine.py:success_only")
    assert result["config"]["score_model"] == "ordinal"
    assert result["config"]["query_strategy"] == "random"
    assert result["config"]["comparisons_per_trial"] == 2
    assert result["config"]["reward_hyperparameters"] == "fixed"
    assert (result["config"]["reward_lengthscale"], result["config"]["reward_signal_std"]) == (
        5.0,
        1.0,
    )
    # each trial after the first is compared with 2 earlier ones (1 for the second trial)
    assert result["per_seed"][0][0]["n_preferences"] + result["per_seed"][0][0]["n_ties"] == 5
    # the update weighed 12 simulated handovers by the true utility (the oracle)
    assert result["oracle"] is True and result["config"]["n_artificial"] == 12
    assert "ORACLE" in proc.stdout
    # the plugged-in utility is the ground truth: 10 for a success, 1 for a failure
    for u, ok in zip(result["true_utility_mean"], result["eval_success_rate_mean"], strict=True):
        assert math.isclose(u, 1.0 + 9.0 * ok)
    assert math.isfinite(result["latent_reward_mean"][1])
    assert all(0.0 <= v <= 1.0 for v in result["success_rate"])
    assert set(result["policy_mean_static"]) == set(SPACE.names)
    record = result["per_seed"][0][1]
    assert record["update_success"] and record["kl"] <= 0.5 * 1.01
    assert png.stat().st_size > 0


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [
        ("--reward-lengthscale", "0", "--reward-lengthscale must be positive"),
        ("--reward-hyperparameters", "guess", "--reward-hyperparameters must be one of"),
        ("--rater-noise", "everyone", "--rater-noise must be one of"),
        ("--raters", '[{"name": "a", "noise": 1}]', "unknown field"),
    ],
)
def test_experiment_cli_refuses_a_bad_option_by_name(option: str, value: str, message: str) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "experiment", option, value],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and message in proc.stderr


def test_experiment_cli_takes_ray_without_an_address_and_refuses_it_through_the_server() -> None:
    """`--ray` alone is a local Ray (its value "local"); the in-process server cannot run
    on Ray, and says so by name."""
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "experiment", "--through-server", "--ray"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2 and "no --ray" in proc.stderr
