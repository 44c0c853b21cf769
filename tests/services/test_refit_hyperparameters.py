"""A session's reward hyperparameters reach the refit: fitted on the evidence (the paper's
default) or held at the values the session names."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from app.learning.answers import Preference, Score
from app.services.protocol import parameter_space, protocol_config
from app.services.refits import RefitInputs, compute_refit, policy_to_json
from app.services.session_config import SessionConfig


def _inputs(config: dict[str, object]) -> RefitInputs:
    """12 trials around the initial mean with consecutive comparisons and a few scores."""
    space = parameter_space()
    rng = np.random.default_rng(7)
    n = 12
    omega = space.clip(space.initial_mean + space.initial_std * rng.standard_normal((n, 7)))
    contexts = rng.uniform(0.2, 1.2, n)
    utility = 6.0 + (omega[:, 1] - space.initial_mean[1]) / 100.0 - contexts
    prefs = [Preference(k, k - 1, "a" if utility[k] > utility[k - 1] else "b") for k in range(1, n)]
    scores = [Score(k, float(np.clip(np.rint(utility[k] + 2), 1, 10))) for k in (0, 5, 9)]
    return RefitInputs(
        session_id=1,
        config=SessionConfig.model_validate(config).model_dump(),
        trigger="test",
        batch_complete=False,
        batch_index=0,
        trial_ids=list(range(n)),
        omega=omega.tolist(),
        contexts_m_per_s=contexts.tolist(),
        success=[True] * n,
        scores=scores,
        preferences=prefs,
        score_row_ids=[0, 1, 2],
        preference_row_ids=list(range(n - 1)),
        previous_hyperparameters=None,
        policy=policy_to_json(space.initial_policy()),
        fit_number=0,
    )


def test_held_hyperparameters_are_the_sessions_and_fitted_ones_move() -> None:
    held = compute_refit(
        _inputs(
            {"reward_hyperparameters": "fixed", "reward_lengthscale": 5.0, "reward_signal_std": 1.0}
        )
    )
    assert held.hyperparameters["lengthscales"] == [5.0] * 8
    assert held.hyperparameters["signal_std"] == 1.0
    evidence_config = {"reward_lengthscale": 5.0, "reward_signal_std": 1.0}
    protocol = protocol_config(SessionConfig.model_validate(evidence_config))
    assert protocol.reward_hyperparameters == "evidence"
    assert (protocol.reward_lengthscale, protocol.reward_signal_std) == (5.0, 1.0)
    fitted = compute_refit(_inputs(evidence_config))
    assert fitted.hyperparameters["lengthscales"] != [5.0] * 8
    # the evidence fit starts at the same values, so it can only gain evidence
    assert fitted.log_evidence >= held.log_evidence - 1e-9
    for out in (held, fitted):
        assert 0 < out.update_report["kl"] <= out.update_report["kl_bound"] * 1.01


@pytest.mark.parametrize(
    "field, value",
    [
        ("reward_hyperparameters", "guess"),
        ("reward_lengthscale", 0.0),
        ("reward_lengthscale", 60.0),
        ("reward_signal_std", -1.0),
    ],
)
def test_bad_reward_hyperparameters_are_refused_by_name(field: str, value: object) -> None:
    with pytest.raises(ValidationError, match=field):
        SessionConfig.model_validate({field: value})
