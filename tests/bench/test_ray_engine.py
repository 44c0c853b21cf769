"""The headless study and the benchmarks on a real local Ray (bench/ray_engine.py) give the
figures of the local process pool for the same seeds (issue 17). One Ray per test module,
started by the fixture and shut down after it: loopback only, this machine's cores; the
runs join it as a Ray already connected to."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest

from app.learning.evaluation import EvaluationConfig
from app.learning.protocol import ProtocolConfig
from bench import experiment, sweep, toy_cannon
from bench.ray_engine import LOCAL, ray_session

SMALL = ProtocolConfig(n_initial_trials=4, batch_size=2, n_artificial=50, restarts=0)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[int]:
    with ray_session(LOCAL) as cpus:
        yield cpus


def _without(result: Any, keys: set[str]) -> Any:
    """`result` with the keys in `keys` dropped at every depth (wall times, worker counts)."""
    if isinstance(result, dict):
        return {k: _without(v, keys) for k, v in result.items() if k not in keys}
    if isinstance(result, list):
        return [_without(v, keys) for v in result]
    return result


def _same(a: dict[str, Any], b: dict[str, Any], keys: set[str]) -> bool:
    dump = lambda r: json.dumps(_without(r, keys), sort_keys=True, default=str)  # noqa: E731
    return dump(a) == dump(b)


def test_a_study_on_ray_gives_the_local_runs_figures_for_the_same_seeds(local_ray: int) -> None:
    settings: dict[str, Any] = {
        "config": SMALL,
        "evaluation": EvaluationConfig(
            static_contexts_m_per_s=(0.2,), dynamic_contexts_m_per_s=(0.5,), seeds=(1,)
        ),
        "progress": False,
        "first_seed": 3,
    }
    local = experiment.run_benchmark(6, 2, workers=2, **settings)
    on_ray = experiment.run_benchmark(6, 2, ray_address=LOCAL, **settings)
    assert [len(records) for records in on_ray["per_seed"]] == [2, 2]  # initial + 1 update
    assert on_ray["study_seeds"] == [3, 4]
    assert on_ray["workers"] == local_ray
    assert _same(on_ray, local, {"workers", "refit_seconds"})


def test_the_toy_task_and_a_sweep_on_ray_give_the_local_figures(local_ray: int) -> None:
    toy = {"settings": ["consecutive", "random1+abs5"], "seeds": 2, "max_updates": 1}
    local = toy_cannon.run_benchmark(**toy, workers=2)  # type: ignore[arg-type]
    on_ray = toy_cannon.run_benchmark(**toy, ray_address=LOCAL)  # type: ignore[arg-type]
    assert [len(s["per_seed"]) for s in on_ray["settings"]] == [2, 2]
    timing = {"workers", "wall_seconds", "seconds", "phase_seconds"}
    assert _same(on_ray, local, timing)
    swept = ("finger_slope_counts_per_n", [2.0, 4.0], [0.3], 1)
    local_sweep = sweep.run_sweep(*swept, workers=2)
    ray_sweep = sweep.run_sweep(*swept, ray_address=LOCAL)
    assert len(ray_sweep["rows"]) == 2 and _same(ray_sweep, local_sweep, set())


def test_without_ray_nothing_imports_it() -> None:
    """The local process pool stays the default: the CLI and the benchmarks load no Ray."""
    code = (
        "import sys, app.cli, app.main, bench.experiment, bench.ray_engine, bench.toy_cannon, "
        "bench.sweep, bench.reward_models; assert 'ray' not in sys.modules, 'ray was imported'"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_a_cluster_that_is_not_there_is_named_in_the_error() -> None:
    """Not "auto": another test's local Ray on this machine would be found by it."""
    command = ["bench", "toy-cannon", "--seeds", "1", "--settings", "consecutive"]
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", *command, "--ray-address", "ray://127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RAY_ADDRESS": ""},
    )
    message = " ".join(line.strip("│ ") for line in proc.stderr.splitlines())
    assert proc.returncode == 2
    assert "cannot join the Ray cluster at 'ray://127.0.0.1:1'" in message
