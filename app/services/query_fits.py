"""The reward fit the "information" and "eubo" strategies ask about, per trial, as the
headless study makes it.

When the headless study (app/learning/study.py) chooses the partner of its trial k, it fits
the reward GP at the newest refit's hyperparameters over the trials 0..k and the feedback
given so far, which is about trials before k only: trial k is known through the prior and
its neighbours. `QueryFits.fit_for(trial_id)` makes the same fit from the session's done
trials (in their order) and its live feedback among the trials before that one. So a
trial's pair does not change when its own answers come in (every rater is asked about the
same pair), and a session run by synthetic raters chooses the pairs the headless study
chooses for the same seed. That fit still moves with every answer about an earlier trial
(several raters answer in any order), so once a rater has answered a trial's comparison,
that pair stays the trial's (`first_comparisons`, read by `tasks`).

One MAP costs about 0.2 s at 150 trials on this machine, and `tasks.next_item` asks for
every trial it lists, so fits are kept in a small least-recently-used cache keyed by what
they are made from (the trials, the hyperparameters and the feedback): a fit is made again
only when one of those changes.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Hashable

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.learning.answers import feedback_before
from app.learning.refit import fit_reward
from app.learning.reward import LaplaceFit
from app.services import refits
from app.services.protocol import parameter_space, protocol_config
from app.services.session_config import SessionConfig

CACHE_SIZE = 64  # fits kept: a few batches of a few sessions


class _FitCache:
    """A thread-safe least-recently-used map from a fit's inputs to the fit."""

    def __init__(self, size: int) -> None:
        self._size = size
        self._fits: OrderedDict[Hashable, LaplaceFit] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> LaplaceFit | None:
        with self._lock:
            fit = self._fits.get(key)
            if fit is not None:
                self._fits.move_to_end(key)
            return fit

    def put(self, key: Hashable, fit: LaplaceFit) -> None:
        with self._lock:
            self._fits[key] = fit
            self._fits.move_to_end(key)
            while len(self._fits) > self._size:
                self._fits.popitem(last=False)


_CACHE = _FitCache(CACHE_SIZE)


class QueryFits:
    """The per-trial fits of one session as it is now (module docstring)."""

    def __init__(self, inputs: refits.RefitInputs, hyperparameters_key: str) -> None:
        self._inputs = inputs
        self._position = {trial_id: k for k, trial_id in enumerate(inputs.trial_ids)}
        self._hyp_key = hyperparameters_key

    @classmethod
    def of(cls, db: Session, session: models.LearningSession) -> QueryFits | None:
        """The session's fits, or None before there is any feedback (the strategies then
        ask about the previous trial, as the headless study does)."""
        inputs = refits.gather_inputs(db, session, trigger="batch", batch_complete=False)
        if inputs is None:
            return None
        return cls(inputs, json.dumps(inputs.previous_hyperparameters, sort_keys=True))

    def index_of(self, trial_id: int) -> int | None:
        """The trial's index among the fit's points (the done trials in order), or None."""
        return self._position.get(trial_id)

    def trial_id(self, index: int) -> int:
        """The trial at a fit point's index."""
        return self._inputs.trial_ids[index]

    def fit_for(self, trial_id: int) -> LaplaceFit | None:
        """The fit trial k = `index_of(trial_id)` is chosen a partner with: points 0..k,
        the feedback about trials before k only; None for the first trial, a trial that is
        not done, or when the trials before it have no feedback yet."""
        k = self.index_of(trial_id)
        if k is None or k == 0:
            return None
        inputs = self._inputs
        before = feedback_before(k, inputs.scores, inputs.preferences)
        if before is None:
            return None
        scores, preferences = before
        trials = tuple(inputs.trial_ids[: k + 1])
        key = (inputs.session_id, trials, self._hyp_key, tuple(scores), tuple(preferences))
        cached = _CACHE.get(key)
        if cached is not None:
            return cached
        space = parameter_space()
        config = protocol_config(SessionConfig.model_validate(inputs.config))
        stored = inputs.previous_hyperparameters
        hyp = (
            config.initial_hyperparameters(space.n_params + 1)
            if stored is None
            else refits.hyperparameters_from_json(stored)
        )
        fit, _ = fit_reward(  # the stored κ by rater id: this fit numbers the raters anew
            np.asarray(inputs.omega[: k + 1]),
            np.asarray(inputs.contexts_m_per_s[: k + 1]),
            scores,
            preferences,
            hyp,
            space,
            noise_by_rater=None if stored is None else refits.noise_by_rater(stored),
            score_noise_by_rater=(
                None
                if stored is None
                else refits.noise_by_rater(stored, refits.SCORE_NOISE_BY_RATER)
            ),
        )
        _CACHE.put(key, fit)
        return fit


def first_comparisons(db: Session, session_id: int) -> dict[int, int]:
    """B trial id -> the A trial of its first live preference in the session: the pair the
    trial was first answered about."""
    first: dict[int, int] = {}
    for a, b in db.execute(
        select(models.Preference.trial_a_id, models.Preference.trial_b_id)
        .where(
            models.Preference.session_id == session_id,
            models.live_answer(models.Preference),
        )
        .order_by(models.Preference.id)
    ):
        first.setdefault(b, a)
    return first
