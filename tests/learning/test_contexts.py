"""Named context distributions: the simulator's static/dynamic switch, bands, evaluation."""

from __future__ import annotations

from typing import get_args

import numpy as np
import pytest
from pydantic import ValidationError

from app.learning import contexts
from app.learning.evaluation import EvaluationConfig
from app.learning.protocol import ProtocolConfig
from app.services.session_config import ContextDistribution, PresetName, SessionConfig
from sim import taker


def test_the_split_is_the_simulators_and_every_preset_respects_it() -> None:
    assert contexts.STATIC_DYNAMIC_SPLIT_M_PER_S == taker.DYNAMIC_SPEED_M_PER_S
    for p in contexts.PRESETS.values():
        split = contexts.STATIC_DYNAMIC_SPLIT_M_PER_S
        assert p.static_m_per_s[1] <= split <= p.dynamic_m_per_s[0]
        assert all(s < split for s in p.eval_static_m_per_s)
        assert all(s >= split for s in p.eval_dynamic_m_per_s)
        assert p.static_m_per_s[0] >= taker.CONTEXT_MIN_M_PER_S
        assert p.dynamic_m_per_s[1] <= taker.CONTEXT_MAX_M_PER_S
    # the authors' logged hand speeds, about 0.11-0.58 m/s (docs/sources.md)
    authors = contexts.AUTHORS
    assert authors.static_m_per_s[0] <= 0.11 and authors.dynamic_m_per_s[1] >= 0.58
    assert authors.dynamic_m_per_s[1] <= 0.6


def test_a_protocol_draws_half_and_half_from_its_presets_bands() -> None:
    for p in contexts.PRESETS.values():
        drawn = (
            ProtocolConfig()
            .with_contexts(p)
            .validate()
            .draw_contexts(4000, np.random.default_rng(0))
        )
        static = drawn < contexts.STATIC_DYNAMIC_SPLIT_M_PER_S
        assert static.mean() == pytest.approx(0.5, abs=0.03)
        assert drawn[static].min() >= p.static_m_per_s[0]
        assert drawn[~static].min() >= p.dynamic_m_per_s[0]
        assert drawn[~static].max() <= p.dynamic_m_per_s[1]
    assert ProtocolConfig().static_context_m_per_s == contexts.AUTHORS.static_m_per_s
    runner = EvaluationConfig.for_preset(contexts.RUNNER, seeds=(1,))
    assert runner.dynamic_contexts_m_per_s == (0.6, 0.9, 1.2) and runner.seeds == (1,)
    assert EvaluationConfig().dynamic_contexts_m_per_s == contexts.AUTHORS.eval_dynamic_m_per_s


def test_a_session_names_a_preset_or_gives_its_own_bounds() -> None:
    assert SessionConfig.model_validate({}).contexts.preset == "authors"
    runner = SessionConfig.model_validate({"contexts": "runner"}).contexts
    assert (runner.dynamic_low_m_per_s, runner.dynamic_high_m_per_s) == (0.6, 1.2)
    mixed = ContextDistribution.model_validate({"preset": "runner", "dynamic_high_m_per_s": 1.0})
    assert (mixed.dynamic_low_m_per_s, mixed.dynamic_high_m_per_s) == (0.6, 1.0)
    assert mixed.preset is None  # bands of its own are no longer the preset's
    assert mixed.report_contexts_m_per_s() == pytest.approx((0.225, 0.8))
    assert runner.preset == "runner" and runner.report_contexts_m_per_s() == (0.2, 1.2)
    # a stored config from before presets keeps its numbers and no preset's name
    old = ContextDistribution.model_validate(
        {
            "dynamic_fraction": 0.5,
            "static_low_m_per_s": 0.2,
            "static_high_m_per_s": 0.45,
            "dynamic_low_m_per_s": 0.6,
            "dynamic_high_m_per_s": 1.2,
        }
    )
    assert old.preset is None and old.static_high_m_per_s == 0.45
    assert set(get_args(PresetName)) == set(contexts.PRESETS)
    with pytest.raises(ValidationError, match="preset"):
        SessionConfig.model_validate({"contexts": "walker"})
    with pytest.raises(ValidationError, match="preset"):  # not a name at all: no crash
        SessionConfig.model_validate({"contexts": {"preset": {}}})
    with pytest.raises(ValueError, match="unknown context preset 'walker'"):
        contexts.preset("walker")
