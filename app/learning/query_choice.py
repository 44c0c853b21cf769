"""What to ask the rater about a new trial: which earlier trials to compare it with, and
whether to ask for a score.

`choose_queries` applies a query design (`QueryDesign`: the handover protocol's
`ProtocolConfig`, or a toy-task setting) with the pair choices of `queries`: the paper's
previous trial, random earlier ones, the ones of the nearest contexts, or the most
informative one (BALD) / the one of the largest EUBO under a Laplace fit; a score is asked
for on every `score_every`-th trial. Every study runs it: the headless handover study, the
rating server (app/services/tasks.py) and the toy task.

A module of its own rather than a part of `queries`: `ProtocolConfig` imports `queries` for
the strategy names it accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from app.learning import queries
from app.learning.reward import LaplaceFit


class QueryDesign(Protocol):
    """What `choose_queries` reads of a protocol: the strategy (a `queries.STRATEGIES` name,
    or None for no comparisons: scores only), how many earlier trials "random" and
    "nearest" compare with, and the score period (None: no scores)."""

    @property
    def query_strategy(self) -> str | None: ...

    @property
    def comparisons_per_trial(self) -> int: ...

    @property
    def score_every(self) -> int | None: ...


@dataclass(frozen=True)
class QueryChoice:
    """What to ask about the new trial: the earlier trials to compare it with, and whether
    to ask for a score."""

    partners: list[int]
    ask_score: bool


def choose_queries(
    new: int,
    config: QueryDesign,
    rng: np.random.Generator,
    *,
    fit: LaplaceFit | None = None,
    contexts_m_per_s: npt.ArrayLike | None = None,
) -> QueryChoice:
    """Queries for trial `new` (its index among all trials).

    "consecutive": the previous trial (the paper); "random": `comparisons_per_trial`
    distinct earlier trials uniformly; "nearest": the `comparisons_per_trial` earlier trials
    whose context (`contexts_m_per_s` (≥ new + 1,), the contexts learned with) is closest to
    the new one's (`queries.nearest_context_pairs`); "information" / "eubo": the earlier
    trial j with the largest expected information (BALD, `queries.most_informative_pair`)
    / the largest EUBO (`queries.best_eubo_pair`) under `fit`, a Laplace fit
    over at least the first new + 1 trials (the new one known through the prior only);
    without a fit (no feedback yet: nothing tells the trials apart, the server's case) the
    previous trial. No strategy (None): no comparisons. A score is asked for when
    new mod score_every = 0 (never when score_every is None).
    """
    ask = config.score_every is not None and new % config.score_every == 0
    if new < 1 or config.query_strategy is None:
        return QueryChoice([], ask)
    if config.query_strategy == "consecutive":
        return QueryChoice([queries.consecutive_pair(new)[1]], ask)
    if config.query_strategy == "random":
        pairs = queries.random_earlier_pairs(new, config.comparisons_per_trial, rng)
        return QueryChoice([j for _, j in pairs], ask)
    if config.query_strategy == "nearest":
        if contexts_m_per_s is None:
            raise ValueError("the nearest strategy needs the trials' contexts")
        pairs = queries.nearest_context_pairs(new, contexts_m_per_s, config.comparisons_per_trial)
        return QueryChoice([j for _, j in pairs], ask)
    if fit is None:
        return QueryChoice([queries.consecutive_pair(new)[1]], ask)
    if len(fit.f_map) <= new:
        raise ValueError(
            f"the {config.query_strategy} strategy needs a fit that includes trial {new}, "
            f"not one of {len(fit.f_map)} trials"
        )
    (_, j), _ = queries.choose_pair(fit, [(new, j) for j in range(new)], config.query_strategy)
    return QueryChoice([j], ask)
