"""The headless study on a real local Ray (bench/ray_engine.py) gives the figures of the
local process pool for the same seeds (issue 17). The Ray is started by the run and shut
down after it: loopback only, this machine's cores."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

from app.learning.protocol import ProtocolConfig
from app.learning.study import EvaluationConfig
from bench.experiment import run_benchmark

SMALL = ProtocolConfig(n_initial_trials=4, batch_size=2, n_artificial=50, restarts=0)


def _comparable(result: dict[str, Any]) -> str:
    """The result without what may differ between engines: the workers' count and the
    refits' wall time."""
    kept = {k: v for k, v in result.items() if k != "workers"}
    kept["per_seed"] = [
        [{k: v for k, v in record.items() if k != "refit_seconds"} for record in records]
        for records in result["per_seed"]
    ]
    return json.dumps(kept, sort_keys=True, default=str)


def test_a_study_on_ray_gives_the_local_runs_figures_for_the_same_seeds() -> None:
    settings: dict[str, Any] = {
        "config": SMALL,
        "evaluation": EvaluationConfig(seeds=(1,)),
        "progress": False,
        "first_seed": 3,
    }
    local = run_benchmark(6, 2, workers=2, **settings)
    on_ray = run_benchmark(6, 2, ray_address="local", **settings)
    assert [len(records) for records in on_ray["per_seed"]] == [2, 2]  # initial + 1 update
    assert on_ray["study_seeds"] == [3, 4]
    assert on_ray["workers"] >= 1
    assert _comparable(on_ray) == _comparable(local)


def test_without_ray_nothing_imports_it() -> None:
    """The local process pool stays the default: the CLI and the study load no Ray."""
    code = (
        "import sys, app.cli, app.main, bench.experiment, bench.ray_engine; "
        "assert 'ray' not in sys.modules, 'ray was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
