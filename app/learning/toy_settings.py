"""The toy cannon study's settings, as data: one row per feedback design and reward model.

A setting (`ToySetting`) is what one row of the toy study's table runs (Kupcsik, Hsu, Lee,
ISRR 2015, the toy task; docs/learning.md): which earlier trials a new trial is compared
with and how often it is scored (read by the protocol's query choice,
`app.learning.query_choice.choose_queries`), the reward model that scores the policy
update's artificial samples, and our changes to that update. `TOY_SETTINGS` holds the named
rows; the measurements behind our rows are in docs/results/2026-12-17-toy-cannon.md.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

from app.learning import toy_cannon as tc
from app.learning.queries import QueryStrategy

ToyRewardModel = Literal["authors", "ours", "oracle"]
OURS_SUFFIX = "+ours"
EXPLORATION_FLOOR_RAD = 2.0 * tc.ANGLE_NOISE_STD_RAD
"""Policy std floor of the "+floor2" settings (ours): twice the 1° execution noise."""
WIDE_KL_BOUND = 1.5
"""C-REPS KL bound of the "+floor2eps1.5" settings (ours; the protocol's is 0.75)."""


@dataclass(frozen=True)
class ToySetting:
    """One setting of the toy study, as data: its feedback design, reward model and policy
    update (`TOY_SETTINGS` holds the named ones; a setting of one's own is another row).

    The feedback design is read by the protocol's query choice
    (`app.learning.query_choice.choose_queries`, a `QueryDesign`): query_strategy, a
    `queries.STRATEGIES` name ("consecutive", "random", "information", ...) or None (scores
    only); comparisons_per_trial: earlier trials "random" compares with; score_every: a
    score on every k-th trial (global index i with i mod k = 0), None for none.
    reward_model: "authors" (σ_p learned from the authors' start, ONE joint posterior sample
    scores the artificial samples), "ours" (σ_p fixed at the true comparison noise, the
    posterior mean) or "oracle" (the true expected reward, no model). min_std_rad, kl_bound:
    the C-REPS covariance floor and KL bound when not the config's (ours). streams_of: the
    setting whose random numbers this one draws (None: its own), so that two settings which
    differ only in the model or the update see the same trials and noise seed by seed.
    """

    name: str
    query_strategy: QueryStrategy | None
    score_every: int | None
    comparisons_per_trial: int = 1
    reward_model: ToyRewardModel = "authors"
    min_std_rad: float | None = None
    kl_bound: float | None = None
    streams_of: str | None = None

    @property
    def oracle(self) -> bool:
        """The artificial samples are scored by the true expected reward (no model)."""
        return self.reward_model == "oracle"

    @property
    def learn_preference_noise(self) -> bool:
        """σ_p learned on the evidence (the authors' model), not fixed (ours)."""
        return self.reward_model == "authors"

    @property
    def posterior_sample(self) -> bool:
        """The artificial samples are scored by one joint posterior sample (the authors'
        model), not by the posterior mean (ours)."""
        return self.reward_model == "authors"

    @property
    def stream_key(self) -> str:
        """The name that keys the run's random numbers (`streams_of`, else the name)."""
        return self.streams_of or self.name


def _ours(
    setting: ToySetting,
    suffix: str = "",
    *,
    min_std_rad: float | None = None,
    kl_bound: float | None = None,
) -> ToySetting:
    """`setting` with our reward model (and our policy-update change named by `suffix`),
    drawing `setting`'s random numbers."""
    return replace(
        setting,
        name=setting.name + OURS_SUFFIX + suffix,
        reward_model="ours",
        min_std_rad=min_std_rad,
        kl_bound=kl_bound,
        streams_of=setting.name,
    )


_PAPER_ROWS = (
    ToySetting("consecutive+abs5", "consecutive", 5),
    ToySetting("random1+abs5", "random", 5, comparisons_per_trial=1),
    ToySetting("random3+abs5", "random", 5, comparisons_per_trial=3),
    ToySetting("consecutive", "consecutive", None),
    ToySetting("random1", "random", None, comparisons_per_trial=1),
    ToySetting("random3", "random", None, comparisons_per_trial=3),
    ToySetting("abs-only-1", None, 1),
    ToySetting("abs-only-3", None, 3),
    ToySetting("abs-only-5", None, 5),
)
_INFO_ABS5 = ToySetting("info+abs5", "information", 5)  # our query design, the authors' model
_RANDOM3_ABS5, _RANDOM3 = _PAPER_ROWS[2], _PAPER_ROWS[5]
TOY_SETTINGS: dict[str, ToySetting] = {
    setting.name: setting
    for setting in (
        *_PAPER_ROWS,
        ToySetting("oracle", None, None, reward_model="oracle"),
        _INFO_ABS5,
        *(_ours(row) for row in _PAPER_ROWS),
        _ours(_INFO_ABS5),
        _ours(_RANDOM3_ABS5, "+floor2", min_std_rad=EXPLORATION_FLOOR_RAD),
        _ours(
            _RANDOM3_ABS5,
            "+floor2eps1.5",
            min_std_rad=EXPLORATION_FLOOR_RAD,
            kl_bound=WIDE_KL_BOUND,
        ),
        _ours(
            _INFO_ABS5, "+floor2eps1.5", min_std_rad=EXPLORATION_FLOOR_RAD, kl_bound=WIDE_KL_BOUND
        ),
        _ours(_RANDOM3, "+floor2eps1.5", min_std_rad=EXPLORATION_FLOOR_RAD, kl_bound=WIDE_KL_BOUND),
        _ours(_INFO_ABS5, "+floor2", min_std_rad=EXPLORATION_FLOOR_RAD),
        _ours(_RANDOM3, "+floor2", min_std_rad=EXPLORATION_FLOOR_RAD),
    )
}
"""Every named setting (protocol: feedback designs, reward models, oracle), by name.

The paper's nine rows (`PAPER_SETTINGS`, the names of its table) run the authors' reward
model; "info+abs5" is our query design on it. A name ending in "+ours" runs our model
(module docstring); our policy-update changes add "+floor2" (the C-REPS covariance floor
raised from 0.01 rad to `EXPLORATION_FLOOR_RAD`, 2°, twice the cannon's angle noise) and
"+floor2eps1.5" (also the KL bound ε = `WIDE_KL_BOUND`). The names are labels: what a
setting does is in its row, never read from its name."""
PAPER_SETTINGS: tuple[str, ...] = tuple(row.name for row in _PAPER_ROWS)
"""The nine rows of the paper's table; they run the authors' reward model."""
SETTINGS: tuple[str, ...] = tuple(TOY_SETTINGS)
"""Every setting name `ToyStudy` and `run` accept."""


def toy_setting(setting: str | ToySetting) -> ToySetting:
    """The named setting (`TOY_SETTINGS`), or `setting` itself when it is a row already;
    ValueError naming the known settings for an unknown name."""
    if isinstance(setting, ToySetting):
        return setting
    if setting not in TOY_SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; known settings: {', '.join(SETTINGS)}")
    return TOY_SETTINGS[setting]
