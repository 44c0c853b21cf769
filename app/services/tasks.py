"""What a rater should judge next, following the session's query strategy.

Items come from the open batch (the newest one), trial by trial in the order they were
made. For a trial t the items are, in order:

- compare: t against an earlier finished trial, shown as A = the earlier one, B = t. The
  partner follows the session's `query_strategy`: "consecutive" (the paper: the previous
  finished trial), "random" (an earlier finished trial drawn from a generator keyed by the
  trial and the rater, so the choice is stable across calls) or "info" (the earlier trial
  whose comparison with t has the largest expected information about the preference (BALD,
  `queries.most_informative_pair`) under a Laplace fit over all done trials at the newest
  fit's hyperparameters; the previous trial while there is no feedback at all);
- rate: a 1-10 score of t, if the session asks for scores, and always for the very first
  trial (it has nobody to be compared with).

A rater never gets an item it has answered (a live answer) or skipped; an item is held for
the rater it was shown to for `hold_seconds` so that two raters do not get the same trial
unless the session asks for overlap; a trial stops being offered once it has feedback from
`raters_per_trial` raters. Asking again returns the rater's own unexpired hold, so a rater
who comes back after a break continues where it was.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field, replace

import numpy as np
from sqlalchemy import delete, or_, select
from sqlalchemy.orm import Session

from app.db import models
from app.learning import loop
from app.learning.queries import most_informative_pair
from app.learning.reward import LaplaceFit
from app.services import refits
from app.services.protocol import parameter_space, protocol_config
from app.services.reads import current_batch
from app.services.session_config import SessionConfig


@dataclass(frozen=True)
class Item:
    """A task: kind "rate" (trial_id), or "compare" (A = other_trial_id, the earlier trial;
    B = trial_id). `upcoming`: the item expected after this one (not held), for prefetch."""

    kind: str
    trial_id: int
    other_trial_id: int | None = None
    upcoming: Item | None = field(default=None, compare=False)


@dataclass(frozen=True)
class Wait:
    """Nothing to judge now: why, and when to ask again."""

    reason: str
    message: str
    retry_after_s: float


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def raters_with_feedback(db: Session, trial_ids: list[int]) -> dict[int, set[int]]:
    """trial id -> ids of raters with a live score or a live informative preference on it.

    "can't tell" answers and skips do not count.
    """
    out: dict[int, set[int]] = {t: set() for t in trial_ids}
    if not trial_ids:
        return out
    for trial_id, rater_id in db.execute(
            select(models.Score.trial_id, models.Score.rater_id)
            .where(models.Score.trial_id.in_(trial_ids), models.Score.withdrawn_at.is_(None))):
        out[trial_id].add(rater_id)
    prefs = db.execute(
        select(models.Preference.trial_a_id, models.Preference.trial_b_id,
               models.Preference.rater_id)
        .where(or_(models.Preference.trial_a_id.in_(trial_ids),
                   models.Preference.trial_b_id.in_(trial_ids)),
               models.Preference.withdrawn_at.is_(None),
               models.Preference.choice != "cant_tell"))
    for a, b, rater_id in prefs:
        for t in (a, b):
            if t in out:
                out[t].add(rater_id)
    return out


def _answered_by(db: Session, rater_id: int, session_id: int) -> set[tuple[str, int, int | None]]:
    """Items the rater has a live answer or skip for: (kind, trial, other)."""
    done: set[tuple[str, int, int | None]] = set()
    for (trial_id,) in db.execute(select(models.Score.trial_id).where(
            models.Score.rater_id == rater_id, models.Score.withdrawn_at.is_(None))):
        done.add(("rate", trial_id, None))
    for a, b in db.execute(select(models.Preference.trial_a_id, models.Preference.trial_b_id)
                           .where(models.Preference.rater_id == rater_id,
                                  models.Preference.withdrawn_at.is_(None))):
        done.add(("compare", b, a))
    for trial_id, other in db.execute(select(models.Skip.trial_id, models.Skip.other_trial_id)
                                      .where(models.Skip.rater_id == rater_id,
                                             models.Skip.withdrawn_at.is_(None))):
        done.add(("rate", trial_id, None) if other is None else ("compare", trial_id, other))
        if other is not None:
            done.add(("compare", other, trial_id))
    return done


@dataclass(frozen=True)
class _TrialRef:
    """The four columns of a trial that choosing an item needs (no JSON columns: loading
    whole trials for every /next cost most of its time)."""

    id: int
    index_in_session: int
    batch_index: int
    state: str


@dataclass(frozen=True, eq=False)
class _InfoContext:
    """The posterior the "info" strategy asks about: a Laplace fit over the session's done
    trials at the newest fit's hyperparameters; `position` maps trial ids to its points."""

    fit: LaplaceFit
    position: dict[int, int]


def _info_context(db: Session, session: models.LearningSession) -> _InfoContext | None:
    """The fit for information-based pairs, or None before there is any feedback.

    Every done trial is a point of the fit, a new one known only through the prior and its
    neighbours (Kupcsik et al. use the same GP to score artificial samples). The
    hyperparameters are the newest stored fit's (the protocol's initial ones before the
    first refit); one MAP, no evidence fit: tens of milliseconds for a study's size.
    """
    inputs = refits.gather_inputs(db, session, trigger="batch", batch_complete=False)
    if inputs is None:
        return None
    config = SessionConfig.model_validate(session.config)
    space = parameter_space()
    hyp = (protocol_config(config).initial_hyperparameters(space.n_params + 1)
           if inputs.previous_hyperparameters is None
           else refits.hyperparameters_from_json(inputs.previous_hyperparameters))
    fit, _ = loop.fit_reward(np.asarray(inputs.omega), np.asarray(inputs.contexts_m_per_s),
                             inputs.scores, inputs.preferences, hyp, space)
    return _InfoContext(fit, {t: k for k, t in enumerate(inputs.trial_ids)})


def _partner(config: SessionConfig, trial: _TrialRef, earlier: list[_TrialRef],
             rater_id: int, info: _InfoContext | None) -> int | None:
    """The earlier finished trial t is compared with (module docstring), or None."""
    if not earlier:
        return None
    if config.query_strategy == "random":
        rng = np.random.default_rng([config.seed, trial.id, rater_id])
        return earlier[int(rng.integers(len(earlier)))].id
    if config.query_strategy == "info" and info is not None and trial.id in info.position:
        known = [e for e in earlier if e.id in info.position]
        if known:
            pairs = [(info.position[trial.id], info.position[e.id]) for e in known]
            (_, best), _ = most_informative_pair(info.fit, pairs)
            return next(e.id for e in known if info.position[e.id] == best)
    return earlier[-1].id


def _items_for(config: SessionConfig, trial: _TrialRef, earlier: list[_TrialRef],
               rater_id: int, info: _InfoContext | None) -> list[Item]:
    items: list[Item] = []
    partner = _partner(config, trial, earlier, rater_id, info)
    if partner is not None:
        items.append(Item("compare", trial.id, partner))
    if config.ask_scores or partner is None:
        items.append(Item("rate", trial.id))
    return items


def next_item(db: Session, *, session: models.LearningSession, rater: models.Rater,
              hold_seconds: float, refitting: bool) -> Item | Wait:
    """The rater's next item (and hold it), or why to wait. Commits the hold.

    Choosing and holding is check-then-write: the server calls this inside the write gate
    (`app.services.writing`), so two raters never choose at the same moment.
    """
    return _next_item(db, session, rater, hold_seconds, refitting)


def _next_item(db: Session, session: models.LearningSession, rater: models.Rater,
               hold_seconds: float, refitting: bool) -> Item | Wait:
    if session.state == "paused":
        return Wait("paused", "The researcher has paused this session.", 10.0)
    if session.state == "finished":
        return Wait("finished", "This session is finished: thank you!", 60.0)
    config = SessionConfig.model_validate(session.config)
    now = _now()
    db.execute(delete(models.Hold).where(models.Hold.expires_at < now))
    mine = db.scalar(select(models.Hold).where(models.Hold.rater_id == rater.id,
                                               models.Hold.expires_at >= now)
                     .order_by(models.Hold.id.desc()).limit(1))
    answered = _answered_by(db, rater.id, session.id)
    batch = current_batch(db, session.id)
    if batch is None:
        db.commit()
        return Wait("simulating", "The first trials are being simulated.", 2.0)
    items, waiting_on_others, pending = _open_items(db, session, config, rater, answered,
                                                    batch)
    if mine is not None:
        held = Item(mine.kind, mine.trial_id, mine.other_trial_id)
        if (held.kind, held.trial_id, held.other_trial_id) not in answered:
            db.commit()
            following = [i for i in items if i != held]
            return replace(held, upcoming=following[0] if following else None)
        db.delete(mine)
    if items:
        item = items[0]
        db.add(models.Hold(session_id=session.id, rater_id=rater.id, kind=item.kind,
                           trial_id=item.trial_id, other_trial_id=item.other_trial_id,
                           expires_at=now + dt.timedelta(seconds=hold_seconds)))
        db.commit()
        return replace(item, upcoming=items[1] if len(items) > 1 else None)
    db.commit()
    if refitting:
        return Wait("refitting", "Learning from the last batch: the next trials come in a "
                                 "few seconds.", 2.0)
    if pending:
        return Wait("simulating", f"{pending} trial(s) of this batch are being "
                                  "simulated.", 2.0)
    if waiting_on_others:
        return Wait("others", "The remaining trials are with other raters right now.", 10.0)
    return Wait("waiting", "Everything in this batch has your answer; waiting for the other "
                           "raters or the next batch.", 5.0)


def _open_items(db: Session, session: models.LearningSession, config: SessionConfig,
                rater: models.Rater, answered: set[tuple[str, int, int | None]], batch: int
                ) -> tuple[list[Item], bool, int]:
    """The rater's open items of the batch in order (module docstring), whether some were
    left out because other raters hold them, and how many of the batch's trials are still
    queued or running."""
    trials = [_TrialRef(*row) for row in db.execute(
        select(models.Trial.id, models.Trial.index_in_session, models.Trial.batch_index,
               models.Trial.state)
        .where(models.Trial.session_id == session.id)
        .order_by(models.Trial.index_in_session))]
    in_batch = [t for t in trials if t.batch_index == batch]
    counts = raters_with_feedback(db, [t.id for t in in_batch])
    held_by_others = {h.trial_id for h in db.scalars(select(models.Hold).where(
        models.Hold.session_id == session.id, models.Hold.rater_id != rater.id))}
    finished = [t for t in trials if t.state == "done"]
    info = _info_context(db, session) if config.query_strategy == "info" else None
    waiting_on_others = False
    items: list[Item] = []
    earlier: list[_TrialRef] = []  # the finished trials before `trial` (trials are in order)
    next_finished = 0
    for trial in in_batch:
        while (next_finished < len(finished)
               and finished[next_finished].index_in_session < trial.index_in_session):
            earlier.append(finished[next_finished])
            next_finished += 1
        if trial.state != "done":
            continue
        enough = len(counts[trial.id]) >= config.raters_per_trial
        if enough and rater.id not in counts[trial.id]:
            continue
        if not config.overlap and trial.id in held_by_others:
            waiting_on_others = True
            continue
        for item in _items_for(config, trial, earlier, rater.id, info):
            if (item.kind, item.trial_id, item.other_trial_id) in answered:
                continue
            if enough and item.kind == "compare":
                continue
            items.append(item)
    pending = sum(1 for t in in_batch if t.state in ("queued", "running"))
    return items, waiting_on_others, pending
