"""A learning session's configuration: validated once, stored as JSON on the session row.

Every field has a default, so `{"name": "..."}` alone gives the paper's protocol (Kupcsik,
Hsu, Lee 2015, Sec. 4): 40 initial trials, then batches of 10, each followed by a refit of
the reward model and a C-REPS update with KL bound 0.5; the next trial compared with the
previous one, with an optional 1-10 score.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictInt, model_validator

from app.learning.contexts import AUTHORS, PRESETS
from app.learning.presets import PROTOCOL_PRESETS
from app.learning.presets import PresetName as ProtocolPresetName
from app.learning.protocol import ProtocolConfig, RaterNoise, RewardHyperparameters
from app.learning.queries import QueryStrategy
from app.learning.reward import ScoreModel
from sim.taker import CONTEXT_MAX_M_PER_S as CONTEXT_HIGH_M_PER_S
from sim.taker import CONTEXT_MIN_M_PER_S as CONTEXT_LOW_M_PER_S

Speed = Annotated[float, Field(ge=CONTEXT_LOW_M_PER_S, le=CONTEXT_HIGH_M_PER_S)]
"""An approach speed the simulator accepts (m/s)."""


PresetName = Literal["authors", "runner"]
_PROTOCOL = ProtocolConfig()  # the protocol's defaults: a session's unless it sets its own


def _old_strategy_names(value: object) -> object:
    return "information" if value == "info" else value


class ContextDistribution(BaseModel):
    """True approach speeds of the simulated people (m/s): a static/dynamic mixture.

    With probability `dynamic_fraction` a dynamic approach s ~ U[dynamic_low, dynamic_high],
    else a static one s ~ U[static_low, static_high]. `preset` names one of
    app/learning/contexts.py's distributions (`authors`, the paper's speeds, when no bound is
    given; `runner`, a runner passing a water station): its bands fill every bound not
    given. Bounds of the session's own (given without a preset, or differing from the
    named one's) keep no preset's name (None). Every bound lies in the simulator's range.
    """

    model_config = ConfigDict(extra="forbid")

    preset: PresetName | None = None
    dynamic_fraction: float = Field(default=0.5, ge=0.0, le=1.0)
    static_low_m_per_s: Speed = AUTHORS.static_m_per_s[0]
    static_high_m_per_s: Speed = AUTHORS.static_m_per_s[1]
    dynamic_low_m_per_s: Speed = AUTHORS.dynamic_m_per_s[0]
    dynamic_high_m_per_s: Speed = AUTHORS.dynamic_m_per_s[1]

    @model_validator(mode="before")
    @classmethod
    def _from_preset(cls, data: object) -> object:
        """Bounds not given come from the named preset (a bare name is the preset alone)."""
        if isinstance(data, str):
            data = {"preset": data}
        if (
            isinstance(data, dict)
            and "preset" not in data
            and not any(str(key).endswith("_m_per_s") for key in data)
        ):
            data = {**data, "preset": AUTHORS.name}
        if (
            not isinstance(data, dict)
            or not isinstance(data.get("preset"), str)
            or (data["preset"] not in PRESETS)
        ):
            return data  # the field's own validation names a bad preset (or a list, ...)
        chosen = PRESETS[data["preset"]]
        bands = {
            "static_low_m_per_s": chosen.static_m_per_s[0],
            "static_high_m_per_s": chosen.static_m_per_s[1],
            "dynamic_low_m_per_s": chosen.dynamic_m_per_s[0],
            "dynamic_high_m_per_s": chosen.dynamic_m_per_s[1],
        }
        merged = {**bands, **data}
        if any(merged[key] != value for key, value in bands.items()):
            merged["preset"] = None  # the session's own bands: no preset's name
        return merged

    def report_contexts_m_per_s(self) -> tuple[float, float]:
        """The static and dynamic speeds a policy is reported at (m/s): the preset's, or the
        middle of each band when the bands are the session's own."""
        if self.preset is not None:
            named = PRESETS[self.preset]
            return named.report_static_m_per_s, named.report_dynamic_m_per_s
        return (
            0.5 * (self.static_low_m_per_s + self.static_high_m_per_s),
            0.5 * (self.dynamic_low_m_per_s + self.dynamic_high_m_per_s),
        )

    @model_validator(mode="after")
    def _ordered(self) -> ContextDistribution:
        for kind in ("static", "dynamic"):
            low = getattr(self, f"{kind}_low_m_per_s")
            high = getattr(self, f"{kind}_high_m_per_s")
            if low > high:
                raise ValueError(
                    f"contexts.{kind}_low_m_per_s ({low}) must not exceed "
                    f"contexts.{kind}_high_m_per_s ({high})"
                )
        return self


# The fields a protocol preset sets: its ProtocolConfig fields, this config's by the same name.
_PRESET_FIELDS = ("reward_hyperparameters", "reward_lengthscale", "reward_signal_std", "kl_bound")


def protocol_presets() -> list[tuple[str, str, dict[str, Any]]]:
    """Every protocol preset as (name, why, the session fields it sets)."""
    return [(p.name, p.why, preset_fields(p.name)) for p in PROTOCOL_PRESETS.values()]


def preset_fields(name: str) -> dict[str, Any]:
    """The session fields a protocol preset sets (app.learning.presets) and their values."""
    values = PROTOCOL_PRESETS[name].values
    return {field: values[field] for field in _PRESET_FIELDS}


class SessionConfig(BaseModel):
    """What a researcher chooses when creating a session (all optional).

    `protocol_preset` ("paper" or "recommended", app.learning.presets) fills the reward
    model's and the KL bound's fields not given; a config whose fields differ from the
    named preset's keeps no preset's name (None), as the contexts' presets do."""

    model_config = ConfigDict(extra="forbid")

    protocol_preset: ProtocolPresetName | None = None

    robot: Literal["kuka-lbr-iiwa-3finger"] = "kuka-lbr-iiwa-3finger"
    object: Literal["bottle-1.5l"] = "bottle-1.5l"
    contexts: ContextDistribution = Field(default_factory=lambda: ContextDistribution())
    n_initial_trials: StrictInt = Field(default=_PROTOCOL.n_initial_trials, ge=2, le=1000)
    batch_size: StrictInt = Field(default=_PROTOCOL.batch_size, ge=1, le=200)
    max_trials: StrictInt = Field(default=150, ge=2, le=5000)
    kl_bound: float = Field(default=_PROTOCOL.kl_bound, gt=0.0, le=5.0)
    score_model: ScoreModel = _PROTOCOL.score_model
    # the reward GP's signal std and lengthscale (over the normalised [ω, s]): fitted on the
    # evidence at every refit, the first from these values and each later one from the
    # previous fit (the paper), or held at these values
    reward_hyperparameters: RewardHyperparameters = _PROTOCOL.reward_hyperparameters
    # the upper bounds: the evidence fit's (app.learning.reward.LOG_BOUNDS_*)
    reward_lengthscale: float = Field(default=_PROTOCOL.reward_lengthscale, gt=0.0, le=50.0)
    reward_signal_std: float = Field(default=_PROTOCOL.reward_signal_std, gt=0.0, le=20.0)
    # which earlier trial a new one is compared with (app.learning.queries, the headless
    # study's names); "info", this field's name for "information" before both shared one,
    # is read as "information" (stored configs, old exports)
    query_strategy: Annotated[QueryStrategy, BeforeValidator(_old_strategy_names)] = (
        _PROTOCOL.query_strategy
    )
    # one noise for every rater (the paper), or a noise scale per rater fitted on the
    # evidence (ours; with the GP's signal std and lengthscale, or alone when they are
    # "fixed"): a careless rater weighs less
    rater_noise: RaterNoise = _PROTOCOL.rater_noise
    ask_scores: bool = True
    raters_per_trial: StrictInt = Field(default=1, ge=1, le=50)
    # how many raters the join code makes (None: no cap); the admin may add more
    max_raters: StrictInt | None = Field(default=None, ge=1, le=10_000)
    overlap: bool = False
    # the share of a rater's items that are blinded repeats: an item it answered at least
    # REPEAT_AFTER_ANSWERS answers before, asked again to measure its consistency, never
    # counted twice in the fit (app.services.repeats); 0: none (the paper asked none)
    repeat_fraction: float = Field(default=0.0, ge=0.0, le=0.5)
    # answers wait for the replay: the station's answer keys stay disabled until the replay
    # (both trials of a pair) has played through release + 0.3 s once, and the server
    # refuses an answer that arrives sooner after the item was served than that replay
    # takes to play (app.services.watching). Off for demonstrations.
    watch_gate: bool = True
    seed: StrictInt = Field(default=0, ge=0, le=2**31 - 1)

    @model_validator(mode="before")
    @classmethod
    def _from_protocol_preset(cls, data: Any) -> Any:
        """Fields the named protocol preset sets come from it where not given."""
        name = data.get("protocol_preset") if isinstance(data, dict) else None
        if not isinstance(name, str) or name not in PROTOCOL_PRESETS:
            return data  # the field's own validation names a bad preset
        chosen = preset_fields(name)
        merged = {**chosen, **data}
        if any(merged[key] != value for key, value in chosen.items()):
            merged["protocol_preset"] = None  # the session's own settings: no preset's name
        return merged

    @model_validator(mode="after")
    def _fits(self) -> SessionConfig:
        if self.max_trials < self.n_initial_trials:
            raise ValueError(
                f"max_trials ({self.max_trials}) must be at least "
                f"n_initial_trials ({self.n_initial_trials})"
            )
        return self

    def batch_of(self, index_in_session: int) -> int:
        """Batch number of the trial with this index: 0 for the initial trials."""
        if index_in_session < self.n_initial_trials:
            return 0
        return 1 + (index_in_session - self.n_initial_trials) // self.batch_size

    def batch_range(self, batch_index: int) -> range:
        """Indices in session of the trials of one batch."""
        if batch_index == 0:
            return range(0, self.n_initial_trials)
        start = self.n_initial_trials + (batch_index - 1) * self.batch_size
        return range(start, min(start + self.batch_size, self.max_trials))

    @property
    def n_batches(self) -> int:
        """Batches the session runs before it is finished (the initial one included)."""
        rest = self.max_trials - self.n_initial_trials
        return 1 + -(-rest // self.batch_size)
