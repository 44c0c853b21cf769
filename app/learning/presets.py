"""The protocol's named presets: the paper's settings, and the best we measured.

A preset names values for four settings of `ProtocolConfig` (the reward GP's
hyperparameters, held or fitted, and the C-REPS KL bound); everything else stays as
configured. The server's sessions (`protocol_preset`), the session form and `handover
experiment --preset` offer the same two under the same names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from app.learning.protocol import ProtocolConfig

PresetName = Literal["paper", "recommended"]


@dataclass(frozen=True)
class ProtocolPreset:
    """`values`: ProtocolConfig fields and their values; `why`: one line for the form."""

    name: PresetName
    values: dict[str, Any]
    why: str


PAPER = ProtocolPreset(
    "paper",
    {
        "reward_hyperparameters": "evidence",
        "reward_lengthscale": 0.5,
        "reward_signal_std": 2.0,
        "kl_bound": 0.5,
    },
    "the protocol as published (Kupcsik, Hsu, Lee 2015): the reward GP's hyperparameters "
    "fitted on the evidence at every refit, KL bound 0.5",
)
RECOMMENDED = ProtocolPreset(
    "recommended",
    {
        "reward_hyperparameters": "fixed",
        "reward_lengthscale": 5.0,
        "reward_signal_std": 1.0,
        "kl_bound": 1.0,
    },
    "ours, the best measured: the reward GP held smooth (lengthscale 5, signal std 1) and KL "
    "bound 1.0 reached 7.97 ± 0.18 true utility at 70 trials over 10 seeds, the paper's "
    "settings 7.70 ± 0.23 (docs/study.md; measured on the world before 2026-12-17)",
)
PROTOCOL_PRESETS: dict[str, ProtocolPreset] = {p.name: p for p in (PAPER, RECOMMENDED)}


def with_preset(config: ProtocolConfig, name: str) -> ProtocolConfig:
    """`config` with the preset's values; ValueError naming the presets for another name."""
    if name not in PROTOCOL_PRESETS:
        raise ValueError(f"preset must be one of {sorted(PROTOCOL_PRESETS)}, got {name!r}")
    return dataclasses.replace(config, **PROTOCOL_PRESETS[name].values)
