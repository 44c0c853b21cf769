"""A session's reward hyperparameters reach the refit: fitted on the evidence (the paper's
default) or held at the values the session names."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydantic import ValidationError

from app.learning.answers import Preference, Score
from app.learning.refit import fit_reward, noise_scales_for, reward_data
from app.services.protocol import parameter_space, protocol_config
from app.services.refits import (
    NOISE_BY_RATER,
    SCORE_NOISE_BY_RATER,
    RefitInputs,
    compute_refit,
    hyperparameters_from_json,
    noise_by_rater,
    policy_to_json,
)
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


def _two_raters_inputs(config: dict[str, object]) -> RefitInputs:
    """40 trials; rater 11 compares 60 pairs by a utility of ω (with a little noise), rater
    22 clicks at random on 60 others; each scores nothing."""
    space = parameter_space()
    rng = np.random.default_rng(16)
    n = 40
    omega = space.clip(space.initial_mean + space.initial_std * rng.standard_normal((n, 7)))
    contexts = rng.uniform(0.1, 0.6, n)
    utility = (omega[:, 1] - space.initial_mean[1]) / space.initial_std[1] - 2.0 * (
        omega[:, 5] - space.initial_mean[5]
    ) / space.initial_std[5]
    prefs = []
    for k in range(120):
        a, b = (int(v) for v in rng.choice(n, size=2, replace=False))
        if k < 60:
            better = utility[a] + rng.normal(0, 0.3) > utility[b] + rng.normal(0, 0.3)
            prefs.append(Preference(a, b, "a" if better else "b", 11))
        else:
            prefs.append(Preference(a, b, "a" if rng.uniform() < 0.5 else "b", 22))
    inputs = _inputs(config)
    return dataclasses.replace(
        inputs,
        trial_ids=list(range(n)),
        omega=omega.tolist(),
        contexts_m_per_s=contexts.tolist(),
        success=[True] * n,
        scores=[],
        preferences=prefs,
        score_row_ids=[],
        preference_row_ids=list(range(len(prefs))),
    )


def test_a_per_rater_noise_weighs_a_random_clicker_less_and_is_stored_by_rater_id() -> None:
    per_rater = compute_refit(_two_raters_inputs({"rater_noise": "per_rater"}))
    by_rater = per_rater.hyperparameters[NOISE_BY_RATER]
    assert set(by_rater) == {"11", "22"}
    assert by_rater["22"] >= 3.0 * by_rater["11"]
    assert by_rater["11"] * by_rater["22"] == pytest.approx(1.0)  # relative to each other
    shared = compute_refit(_two_raters_inputs({}))
    assert NOISE_BY_RATER not in shared.hyperparameters
    assert shared.hyperparameters["rater_noise_scales"] is None
    # the stored scales, read back for another numbering of the raters (a new one: 1)
    stored = per_rater.hyperparameters
    np.testing.assert_allclose(
        noise_scales_for(noise_by_rater(stored), [22, 33, 11]),
        [by_rater["22"], 1.0, by_rater["11"]],
    )


def test_with_held_hyperparameters_a_per_rater_noise_fits_the_scales_alone() -> None:
    held = {
        "reward_hyperparameters": "fixed",
        "reward_lengthscale": 5.0,
        "reward_signal_std": 1.0,
    }
    out = compute_refit(_two_raters_inputs({**held, "rater_noise": "per_rater"}))
    assert out.hyperparameters["signal_std"] == 1.0
    assert out.hyperparameters["lengthscales"] == [5.0] * len(out.hyperparameters["lengthscales"])
    by_rater = out.hyperparameters[NOISE_BY_RATER]
    assert by_rater["22"] >= 3.0 * by_rater["11"]
    shared = compute_refit(_two_raters_inputs(held))
    assert out.log_evidence is not None and shared.log_evidence is not None
    # the scales maximise log Z + log p(κ); at κ = 1 (the shared fit) the prior is at its
    # peak, so the evidence alone must rise by more than the prior's cost
    assert out.log_evidence > shared.log_evidence


def test_by_kind_a_rater_who_scores_at_random_is_stored_with_its_scores_own_scale() -> None:
    """Both raters compare alike; rater 22 also scores at random, rater 11 by the utility.
    With one noise scale per kind, 22's scores' κ is at least 3 times 11's, both kinds are
    stored by rater id, and they read back as one vector, comparisons' then scores'."""
    inputs = _two_raters_inputs({"rater_noise": "per_rater_and_kind"})
    rng = np.random.default_rng(4)
    n = len(inputs.trial_ids)
    attentive = [p for p in inputs.preferences if p.rater == 11]
    prefs = attentive + [dataclasses.replace(p, rater=22) for p in attentive[::2]]
    space = parameter_space()
    omega = np.asarray(inputs.omega)
    utility = (omega[:, 1] - space.initial_mean[1]) / space.initial_std[1]
    scores = [
        Score(t, float(np.clip(round(5.5 + 2.0 * utility[t] + rng.normal(0, 0.5)), 1, 10)), 11)
        for t in range(n)
    ] + [Score(t, float(rng.integers(1, 11)), 22) for t in range(n)]
    out = compute_refit(
        dataclasses.replace(
            inputs,
            scores=scores,
            preferences=prefs,
            score_row_ids=list(range(len(scores))),
            preference_row_ids=list(range(len(prefs))),
        )
    )
    stored = out.hyperparameters
    assert stored["rater_noise_by_kind"] is True and len(stored["rater_noise_scales"]) == 4
    compare, score = noise_by_rater(stored), noise_by_rater(stored, SCORE_NOISE_BY_RATER)
    assert set(compare) == set(score) == {11, 22}
    assert score[22] >= 3.0 * score[11]
    assert compare[22] <= 1.5 * compare[11]  # its comparisons are as good as 11's
    assert score[11] * score[22] == pytest.approx(1.0)
    assert compare[11] * compare[22] == pytest.approx(1.0)
    np.testing.assert_allclose(
        noise_scales_for(compare, [22, 11], score),
        [compare[22], compare[11], score[22], score[11]],
    )
    # a later fit at these scales (a query fit's, app.services.query_fits) numbers the raters
    # in its own order and takes both kinds' in it
    hyp = hyperparameters_from_json(stored)
    fit, _ = fit_reward(
        omega,
        inputs.contexts_m_per_s,
        scores[::-1],  # rater 22's scores first: 22 is the fit's rater 0
        prefs,
        hyp,
        space,
        noise_by_rater=compare,
        score_noise_by_rater=score,
    )
    _, _, rater_ids = reward_data(omega, inputs.contexts_m_per_s, scores[::-1], prefs, space)
    assert fit.hyp.rater_noise_by_kind and rater_ids == [22, 11]
    np.testing.assert_allclose(
        fit.hyp.rater_noise_scales, [compare[22], compare[11], score[22], score[11]]
    )


def test_a_rater_noise_setting_is_one_of_those_named() -> None:
    with pytest.raises(ValidationError, match="rater_noise"):
        SessionConfig.model_validate({"rater_noise": "everyone"})
