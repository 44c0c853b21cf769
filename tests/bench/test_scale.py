"""`handover bench scale` (bench/scale.py): its count of a study's simulations is what the
study runs, and its figures hang together (no timing is asserted: they are measurements)."""

from __future__ import annotations

from typing import Any

import pytest

from app.learning.evaluation import EvaluationConfig
from app.learning.protocol import ProtocolConfig
from app.services.dispatcher import STORED_LOG
from bench.experiment import SeedStudy
from bench.scale import _simulations, pool_costs, run_scale, stored_timings

SMALL = ProtocolConfig(n_initial_trials=4, batch_size=2, n_artificial=50, restarts=0)
TWO_CONTEXTS = EvaluationConfig(
    static_contexts_m_per_s=(0.2,), dynamic_contexts_m_per_s=(0.5,), seeds=(1,)
)


def test_the_count_of_simulations_is_what_a_study_runs() -> None:
    from app.learning import raters

    calls: list[int] = []

    def counting_map(fn: Any, *iterables: Any) -> list[Any]:
        jobs = list(zip(*iterables, strict=True))
        calls.append(len(jobs))
        return [fn(*args) for args in jobs]

    study = SeedStudy(5, raters.SyntheticRater(), SMALL, TWO_CONTEXTS, False, None)
    study.run(0, counting_map, lambda: None)  # 4 initial, then a whole batch of 2: 6 trials
    assert sum(calls) == _simulations(5, 1, SMALL, TWO_CONTEXTS) == 6 + 2 * 4


def test_bench_scale_measures_both_rays_the_server_and_the_cost_per_task() -> None:
    figures = run_scale(
        6, 2, tasks=4, server_trials=2, server_rounds=1, config=SMALL, evaluation=TWO_CONTEXTS
    )
    study, costs = figures["study"], figures["tasks"]
    assert set(study) == {1, 2}
    for row in study.values():
        assert row["wall_s"] > 0
        assert row["simulations_per_s"] == pytest.approx(figures["simulations"] / row["wall_s"])
    assert figures["speedup"] == pytest.approx(study[1]["wall_s"] / study[2]["wall_s"])
    assert costs["n"] == 4 and costs["median_simulation_s"] > 0
    assert costs["overhead_share"] == pytest.approx(
        costs["overhead_per_task_s"] / costs["median_simulation_s"]
    )
    server = figures["server"]
    assert set(server) == {"local-1", "local-2", "ray-1", "ray-2"}
    for row in server.values():
        assert row["trials"] == 2 and row["trials_per_s"] == pytest.approx(2 / row["wall_s"])
        assert row["wall_s_rounds"] == [row["wall_s"]]  # one round: its median is itself
    assert figures["server_speedup"] == pytest.approx(
        server["ray-2"]["trials_per_s"] / server["ray-1"]["trials_per_s"]
    )
    for row in server.values():
        # a trial's result arrives after its worker finished it: the pool adds, never saves
        assert 0 < row["pool_cost_s"] < row["wall_s"] and row["worker_s"] > 0
        assert row["pool_cost_share"] == pytest.approx(row["pool_cost_s"] / row["worker_s"])
    assert figures["server_ray_cost_per_trial_s"] == server["ray-1"]["pool_cost_s"]


def test_the_timings_are_read_back_from_the_servers_log_lines() -> None:
    log = "\n".join(
        [
            "INFO handover.orchestrator " + STORED_LOG % (3, 1, 1.25, 1.5),
            "INFO handover.orchestrator " + STORED_LOG % (4, 1, 2.0, 9.0),  # its first attempt
            "INFO handover.orchestrator " + STORED_LOG % (4, 2, 1.0, 1.25),
            "INFO handover.orchestrator " + STORED_LOG % (5, 1, 7.0, 8.0),  # not asked for
        ]
    )
    timings = stored_timings(log, {3, 4})
    assert timings == [(1.25, 1.5), (1.0, 1.25)]
    assert pool_costs(timings) == {
        "worker_s": 1.125,
        "pool_cost_s": 0.25,
        "pool_cost_share": pytest.approx(0.25 / 1.125),
    }
    with pytest.raises(RuntimeError, match=r"no timing for trials \{6\}"):
        stored_timings(log, {3, 6})
