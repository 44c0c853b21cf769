"""Pooling headless-study runs made on disjoint seeds (`bench.experiment.pool`, the
`handover experiment-pool` command): the pooled figures are those of all seeds together,
and runs that do not belong together are refused with the reason."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.learning import raters
from app.learning.evaluation import EvaluationConfig
from app.learning.jobs import SimulatedTrial
from app.learning.protocol import ProtocolConfig
from app.learning.study import HandoverStudy
from app.learning.study_record import study_records_as_dicts
from bench.experiment import parameter_space, pool
from bench.experiment_table import format_table

SPACE = parameter_space()  # the handover's 7 parameters: the goals read them by name
SMALL = ProtocolConfig(n_initial_trials=12, batch_size=6, n_artificial=200, restarts=0)
EVAL = EvaluationConfig(seeds=(1,))
N_TRIALS = SMALL.n_initial_trials + 2 * SMALL.batch_size


def _analytic(context_m_per_s: float, policy: Any, seed: int) -> SimulatedTrial:
    """A stand-in for the simulator: u = 10 − 10‖ω' − 0.7‖² in box units, at the true s."""
    omega = policy(context_m_per_s)
    x = (omega - SPACE.low) / (SPACE.high - SPACE.low)
    u = 10.0 - 10.0 * float(np.sum((x - 0.7) ** 2)) - 0.5 * context_m_per_s
    return SimulatedTrial(
        omega=omega, context_estimated_m_per_s=None, metrics={"success": True, "u": u}
    )


def _study(seed: int) -> HandoverStudy:
    rater = raters.SyntheticRater(utility=lambda outcome: float(outcome["u"]))
    return HandoverStudy(SPACE, _analytic, seed=seed, rater=rater, config=SMALL, evaluation=EVAL)


def _result(seeds: list[int], **overrides: Any) -> dict[str, Any]:
    """What `handover experiment --json` writes, for studies of the analytic stand-in."""
    per_seed = []
    for seed in seeds:
        study = _study(seed)
        list(study.run(N_TRIALS))
        per_seed.append(study_records_as_dicts(study.records))
    result: dict[str, Any] = {
        "per_seed": per_seed,
        "study_seeds": seeds,
        "utility": "default",
        "oracle": False,
        "config": {"kl_bound": SMALL.kl_bound, "n_artificial": SMALL.n_artificial},
        "parameter_names": list(SPACE.names),
        "report_static": 0.2,
        "report_dynamic": 1.2,
    }
    result.update(overrides)
    return result


@pytest.fixture(scope="module")
def runs() -> tuple[dict[str, Any], dict[str, Any]]:
    return _result([0, 1]), _result([2])


def test_the_pool_summarises_every_seed_of_every_run(runs: Any) -> None:
    first, second = runs
    pooled = pool([first, second])
    assert pooled["seeds"] == 3 and pooled["study_seeds"] == [0, 1, 2]
    records = first["per_seed"] + second["per_seed"]
    for k in range(len(pooled["trials"])):
        values = [r[k]["true_utility"] for r in records]
        assert pooled["true_utility_mean"][k] == pytest.approx(np.mean(values))
        assert pooled["true_utility_std"][k] == pytest.approx(np.std(values, ddof=1))
    assert pooled["trials"] == [r["trials"] for r in records[0]]
    assert pooled["goals"]["batch_success_after_learning"] == pytest.approx(
        np.mean(pooled["batch_success_rate_mean"][1:])
    )
    # every update reports its achieved KL (within the bound) and ESS; the initial policy none
    assert records[0][0]["kl"] is None and np.isnan(pooled["kl_mean"][0])
    for k in range(1, len(pooled["trials"])):
        kl = [r[k]["kl"] for r in records]
        assert pooled["kl_mean"][k] == pytest.approx(np.mean(kl))
        assert 0 < pooled["kl_mean"][k] <= first["config"]["kl_bound"] * 1.01
        assert 1 <= pooled["ess_mean"][k] <= first["config"]["n_artificial"]
    table = format_table(pooled).splitlines()
    assert "KL / ESS" in table[0]
    last = f"{pooled['kl_mean'][-1]:.2f} / {pooled['ess_mean'][-1]:.0f}"
    assert last in table[1 + len(pooled["trials"])]


def test_runs_that_do_not_belong_together_are_refused(runs: Any) -> None:
    first, second = runs
    with pytest.raises(ValueError, match="repeats study seed 1"):
        pool([first, {**second, "study_seeds": [1]}])
    with pytest.raises(ValueError, match="result 2 differs from result 1 in 'oracle'"):
        pool([first, {**second, "oracle": True}])
    with pytest.raises(ValueError, match="'config'"):
        pool([first, {**second, "config": {"kl_bound": 1.5}}])
    with pytest.raises(ValueError, match="lists 2 study seeds but holds 1"):
        pool([first, {**second, "study_seeds": [5, 6]}])
    # a file from before study_seeds were recorded ran seeds 0 .. seeds - 1
    old = {k: v for k, v in first.items() if k != "study_seeds"} | {"seeds": 2}
    assert pool([old, second])["study_seeds"] == [0, 1, 2]
    older = {k: v for k, v in old.items() if k != "oracle"}  # from before the oracle
    assert pool([older, second])["oracle"] is False
    # a file from before a protocol field existed ran with its default
    held = {**second, "config": {**second["config"], "reward_hyperparameters": "fixed"}}
    learned = {**second, "config": {**second["config"], "reward_hyperparameters": "evidence"}}
    assert pool([first, learned])["seeds"] == 3
    with pytest.raises(ValueError, match="'config'"):
        pool([first, held])
    with pytest.raises(ValueError, match="repeats study seed 0"):
        pool([old, {**second, "study_seeds": [0]}])
    with pytest.raises(ValueError, match="at least one"):
        pool([])


def test_the_command_prints_the_pooled_table(runs: Any, tmp_path: Path) -> None:
    paths = [tmp_path / "a.json", tmp_path / "b.json", tmp_path / "pooled.json"]
    for path, result in zip(paths, runs, strict=False):
        path.write_text(json.dumps(result))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "experiment-pool",
            str(paths[0]),
            str(paths[1]),
            "--json",
            str(paths[2]),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("trials") and "over 3 seed(s)" in proc.stdout
    written = json.loads(paths[2].read_text())
    assert written["study_seeds"] == [0, 1, 2]
    assert written["kl_mean"][0] is None  # not measured: standard JSON's null, not NaN
    bad = subprocess.run(
        [sys.executable, "-m", "app.cli", "experiment-pool", str(paths[0]), str(paths[0])],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert bad.returncode == 2 and "repeats study seed 0" in bad.stderr
