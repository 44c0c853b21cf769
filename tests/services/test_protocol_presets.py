"""The protocol presets (app.learning.presets): the same two in a session's config and in
the headless study, the paper's the default, and a config of its own keeps no preset name."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from app.learning.presets import PROTOCOL_PRESETS, with_preset
from app.learning.protocol import ProtocolConfig
from app.services.protocol import protocol_config
from app.services.session_config import SessionConfig


@pytest.mark.parametrize("name", sorted(PROTOCOL_PRESETS))
def test_a_sessions_preset_runs_the_studys_preset(name: str) -> None:
    served = protocol_config(SessionConfig.model_validate({"protocol_preset": name}))
    headless = with_preset(ProtocolConfig(), name)
    for field in PROTOCOL_PRESETS[name].values:
        assert getattr(served, field) == getattr(headless, field), field
    assert served == headless  # and nothing else differs from the study's defaults


def test_the_paper_preset_is_the_default_protocol() -> None:
    assert with_preset(ProtocolConfig(), "paper") == ProtocolConfig()
    assert protocol_config(SessionConfig()) == protocol_config(
        SessionConfig.model_validate({"protocol_preset": "paper"})
    )


def test_recommended_differs_from_the_paper_in_the_reward_model_and_the_kl_bound() -> None:
    recommended = SessionConfig.model_validate({"protocol_preset": "recommended"})
    assert (
        recommended.reward_hyperparameters,
        recommended.reward_lengthscale,
        recommended.reward_signal_std,
        recommended.kl_bound,
    ) == ("fixed", 5.0, 1.0, 1.0)


def test_a_config_of_its_own_keeps_no_preset_name() -> None:
    same = SessionConfig.model_validate({"protocol_preset": "recommended", "kl_bound": 1.0})
    assert same.protocol_preset == "recommended"
    own = SessionConfig.model_validate({"protocol_preset": "recommended", "kl_bound": 0.7})
    assert own.protocol_preset is None and own.kl_bound == 0.7
    assert own.reward_lengthscale == 5.0  # the preset still filled what was not given


def test_unknown_presets_are_refused_by_name() -> None:
    for bad in ("fastest", {}, ["paper"]):
        with pytest.raises(ValidationError, match="protocol_preset"):
            SessionConfig.model_validate({"protocol_preset": bad})
    with pytest.raises(ValueError, match="preset must be one of"):
        with_preset(ProtocolConfig(), "fastest")
