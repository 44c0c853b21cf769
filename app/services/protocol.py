"""The bridge from a session's configuration to the learning package's protocol objects."""

from __future__ import annotations

import functools

import numpy as np

from app.db import models
from app.learning import creps
from app.learning.protocol import ParameterSpace, ProtocolConfig
from app.learning.streams import protocol_rng
from app.services.session_config import SessionConfig
from sim.params import PARAMS
from sim.taker import CONTEXT_MAX_M_PER_S, CONTEXT_MIN_M_PER_S


@functools.cache
def parameter_space() -> ParameterSpace:
    """ω's box and the initial policy, from the one parameter table (sim.params.PARAMS)."""
    return ParameterSpace(
        names=tuple(p.name for p in PARAMS),
        low=np.array([p.low for p in PARAMS]),
        high=np.array([p.high for p in PARAMS]),
        initial_mean=np.array([p.initial_mean for p in PARAMS]),
        initial_std=np.array([p.initial_std for p in PARAMS]),
        context_low_m_per_s=CONTEXT_MIN_M_PER_S,
        context_high_m_per_s=CONTEXT_MAX_M_PER_S,
    )


def named_params(values: list[float]) -> list[tuple[str, str, float]]:
    """ω (7,) as (name, unit, value) in the parameter table's order (sim.params.PARAMS)."""
    if len(values) != len(PARAMS):
        raise ValueError(f"ω must have {len(PARAMS)} values, got {len(values)}")
    return [(p.name, p.unit, float(v)) for p, v in zip(PARAMS, values, strict=True)]


def protocol_config(config: SessionConfig) -> ProtocolConfig:
    """The loop's ProtocolConfig for a session (the loop's defaults for everything else)."""
    c = config.contexts
    return ProtocolConfig(
        n_initial_trials=config.n_initial_trials,
        batch_size=config.batch_size,
        kl_bound=config.kl_bound,
        score_model=config.score_model,
        reward_hyperparameters=config.reward_hyperparameters,
        reward_lengthscale=config.reward_lengthscale,
        reward_signal_std=config.reward_signal_std,
        query_strategy=config.query_strategy,
        rater_noise=config.rater_noise,
        dynamic_fraction=c.dynamic_fraction,
        static_context_m_per_s=(c.static_low_m_per_s, c.static_high_m_per_s),
        dynamic_context_m_per_s=(c.dynamic_low_m_per_s, c.dynamic_high_m_per_s),
    ).validate()


def session_rng(config: SessionConfig, purpose: str, *index: int) -> np.random.Generator:
    """A generator keyed by (session seed, purpose, index...): the headless study's
    (app.learning.streams), so the same seed draws the same numbers in both."""
    return protocol_rng(config.seed, purpose, *index)


def policy_from_row(row: models.PolicyVersion) -> creps.LinearGaussianPolicy:
    """The policy π(ω | s) = N(a + K s, Σ) a policy_versions row stores."""
    return creps.LinearGaussianPolicy(
        a=np.asarray(row.mean_offset, dtype=np.float64),
        K=np.asarray(row.gains, dtype=np.float64),
        Sigma=np.asarray(row.covariance, dtype=np.float64),
    )
