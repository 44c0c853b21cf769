"""What is measured is what ships: the study run through a real server (uvicorn on loopback,
its orchestrator, refits and synthetic rater on a SQLite file) makes the same trials,
answers and policies as the headless study for the same seed and config, because both draw
from the same keyed streams (app.learning.streams)."""

from __future__ import annotations

import numpy as np
import pytest

from app.learning.evaluation import EvaluationConfig
from app.learning.protocol import ProtocolConfig
from bench.experiment import run_benchmark
from bench.experiment_server import run_through_server, session_config_for

SMALL = ProtocolConfig(n_initial_trials=4, batch_size=2).validate()
TINY_EVALUATION = EvaluationConfig(
    static_contexts_m_per_s=(0.2,),
    dynamic_contexts_m_per_s=(0.5,),
    seeds=(910_001,),
    explore=False,
)
SAME = (
    "trials",
    "true_utility",
    "true_utility_static",
    "true_utility_dynamic",
    "eval_success_rate",
    "batch_success_rate",
    "n_preferences",
    "n_ties",
    "n_scores",
    "update_success",
)


@pytest.mark.slow
def test_the_server_learns_what_the_headless_study_learns() -> None:
    kwargs = {"workers": 1, "config": SMALL, "evaluation": TINY_EVALUATION, "progress": False}
    headless = run_benchmark(8, 1, first_seed=3, **kwargs)["per_seed"][0]
    served = run_through_server(8, 1, first_seed=3, **kwargs)["per_seed"][0]
    assert [r["trials"] for r in served] == [4, 6, 8]
    assert sum(r["n_preferences"] + r["n_ties"] for r in served) == 7  # every trial but the first
    for ours, theirs in zip(headless, served, strict=True):
        assert {k: ours[k] for k in SAME} == {k: theirs[k] for k in SAME}
        for which in ("policy_mean_static", "policy_mean_dynamic"):
            np.testing.assert_allclose(theirs[which], ours[which], rtol=1e-12, atol=1e-12)
        if ours["kl"] is not None:
            assert theirs["kl"] == pytest.approx(ours["kl"], rel=1e-9)
    # the policy moved: identical records of an unchanged policy would prove little
    assert served[-1]["policy_mean_static"] != served[0]["policy_mean_static"]


def test_only_what_a_session_can_hold_runs_through_the_server() -> None:
    assert session_config_for(SMALL, 8, 0)["max_trials"] == 8
    with pytest.raises(ValueError, match="4 \\+ a multiple of 2"):
        session_config_for(SMALL, 9, 0)
    many = ProtocolConfig(
        n_initial_trials=4, batch_size=2, n_artificial=100, comparisons_per_trial=2
    )
    with pytest.raises(ValueError, match="n_artificial, comparisons_per_trial"):
        session_config_for(many.validate(), 8, 0)
