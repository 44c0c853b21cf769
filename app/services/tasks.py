"""What a rater should judge next, following the session's query strategy.

Items come from the open batch (the newest one), trial by trial in the order they were
made. For a trial t the items are, in order:

- compare: t against an earlier finished trial, shown as A = the earlier one, B = t. The
  partner is the protocol's own query choice (`app.learning.query_choice.choose_queries`,
  the same function the headless study runs) under the session's `query_strategy`:
  "consecutive" (the paper: the previous trial; past a failed one, the one before),
  "random" (the same draw for every rater), "nearest" (the earlier trial of the closest
  context), "information" (BALD) or "eubo", the last two under the fit the headless study
  makes for t: the done trials up to t, the feedback about those before it, the newest
  fit's hyperparameters (`app.services.query_fits`; the previous trial while the trials
  before t have no feedback);
- rate: a 1-10 score of t, if the session asks for scores, and always for the very first
  trial (it has nobody to be compared with).

A trial's items wait until every trial before it has finished (done or failed), so its
partner is chosen among all the trials the headless study would choose from, and a trial
that finished early is never judged before the one it follows. (Choosing among the trials
finished so far, as this server once did, let a trial finished before its predecessor be
scored without its comparison; when the first trial's score was then skipped, nobody ever
judged it, and the batch waited forever.)

A rater never gets an item it has answered (a live answer) or skipped, except as a blinded
repeat: with the session's `repeat_fraction`, an item answered some answers before comes
back in place of the next item, unannounced (app.services.repeats); an item is held for
the rater it was shown to for `hold_seconds` (in the server's `HoldBook`, in memory:
app.services.holds) so that two raters do not get the same trial
unless the session asks for overlap; a trial stops being offered once it has feedback from
`raters_per_trial` raters. Asking again returns the rater's own unexpired hold, so a rater
who comes back after a break continues where it was.

Feedback from a rater on a trial t (what `raters_per_trial` counts, here and for batch
completion in app.services.batches): a live score of t, or a live preference other than
"can't tell" whose B trial is t: the answers to t's own items above. A preference does not
count for its A trial: A is the yardstick the new trial B is judged against, and with the
consecutive design every trial is the A of the next one, so counting A would give nearly
every trial a second rater (whoever took the next trial) and, worse, make that rater one of
A's raters, who would then be asked to score A too. So with overlap off and k raters per
trial, each trial's items go to k raters: to a rater who has not answered any of them only
while fewer than k raters have and nobody else holds the trial, and the rest of its items
(its score) to a rater who has. A comparison's A trial still gets its information: the
preference is in the reward model like every other.

One exception, so that a batch does not wait forever on a trial its only rater could not
judge: a rater who declined A's own items (skipped one, or could not tell A's own
comparison) and then gave an informative preference with A as the yardstick counts for A
too. That rater has seen A and said what it could about it; the first trial of a session
(whose only item is its score) is the common case.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.learning.protocol import ProtocolConfig
from app.learning.queries import PAIR_CRITERIA
from app.learning.query_choice import choose_queries
from app.services import refits, repeats
from app.services.feedback_counts import NO_FEEDBACK, batch_feedback_counts
from app.services.holds import HoldBook
from app.services.protocol import protocol_config, session_rng
from app.services.query_fits import QueryFits, first_comparisons
from app.services.reads import current_batch
from app.services.restoring import shown_state
from app.services.session_config import SessionConfig


@dataclass(frozen=True)
class Item:
    """A task: kind "rate" (trial_id), or "compare" (A = other_trial_id, the earlier trial;
    B = trial_id). `upcoming`: the item expected after this one (not held), for prefetch."""

    kind: str
    trial_id: int
    other_trial_id: int | None = None
    upcoming: Item | None = field(default=None, compare=False)


WaitReason = Literal["paused", "finished", "simulating", "refitting", "others", "waiting"]


@dataclass(frozen=True)
class Wait:
    """Nothing to judge now: why, and when to ask again."""

    reason: WaitReason
    message: str
    retry_after_s: float


def _answered_by(db: Session, rater_id: int, session_id: int) -> set[tuple[str, int, int | None]]:
    """Items the rater has a live answer or skip for: (kind, trial, other)."""
    done: set[tuple[str, int, int | None]] = set()
    for (trial_id,) in db.execute(
        select(models.Score.trial_id).where(
            models.Score.rater_id == rater_id, models.live_answer(models.Score)
        )
    ):
        done.add(("rate", trial_id, None))
    for a, b in db.execute(
        select(models.Preference.trial_a_id, models.Preference.trial_b_id).where(
            models.Preference.rater_id == rater_id, models.live_answer(models.Preference)
        )
    ):
        done.add(("compare", b, a))
    for trial_id, other in db.execute(
        select(models.Skip.trial_id, models.Skip.other_trial_id).where(
            models.Skip.rater_id == rater_id, models.Skip.withdrawn_at.is_(None)
        )
    ):
        done.add(("rate", trial_id, None) if other is None else ("compare", trial_id, other))
        if other is not None:
            done.add(("compare", other, trial_id))
    return done


# The states of a trial that will still finish (done or failed).
UNFINISHED = ("queued", "running", "restoring")


@dataclass(frozen=True)
class _TrialRef:
    """The columns of a trial that choosing an item needs (no JSON columns: loading whole
    trials for every /next cost most of its time); `context_m_per_s` is the one it is
    learned with (app.services.refits.learning_context)."""

    id: int
    index_in_session: int
    batch_index: int
    state: str
    context_m_per_s: float


def _partners(
    config: SessionConfig,
    protocol: ProtocolConfig,
    trial: _TrialRef,
    earlier: list[_TrialRef],
    fits: QueryFits | None,
    answered_pairs: dict[int, int],
) -> list[int]:
    """The earlier finished trials t is compared with: the protocol's own query choice
    (app.learning.query_choice.choose_queries, as in the headless study) with the session's
    finished trials in their order as the trial indices; the information criteria ask the
    fit the headless study would make for t (`QueryFits.fit_for`). "random" draws from the
    study's generator of the trial ("queries", its index), so the choice is stable across
    calls, the same for every rater (whose answers then agree or not about one pair) and
    the headless study's. The information criteria's fit moves with every answer about an
    earlier trial, so once a rater has answered t's comparison (`answered_pairs`: t -> the
    A of its first live one), that pair is t's for every other rater too."""
    if not earlier:
        return []
    if fits is not None and trial.id in answered_pairs:
        return [answered_pairs[trial.id]]
    rng = session_rng(config, "queries", trial.index_in_session)
    fit = None if fits is None else fits.fit_for(trial.id)
    if fits is not None and fit is not None:
        new = fits.index_of(trial.id)
        assert new is not None  # a fit exists only for a trial among its points
        choice = choose_queries(new, protocol, rng, fit=fit)
        return [fits.trial_id(j) for j in choice.partners]
    contexts = [e.context_m_per_s for e in earlier] + [trial.context_m_per_s]
    choice = choose_queries(len(earlier), protocol, rng, contexts_m_per_s=contexts)
    return [earlier[j].id for j in choice.partners]


def _items_for(
    config: SessionConfig,
    protocol: ProtocolConfig,
    trial: _TrialRef,
    earlier: list[_TrialRef],
    fits: QueryFits | None,
    answered_pairs: dict[int, int],
) -> list[Item]:
    partners = _partners(config, protocol, trial, earlier, fits, answered_pairs)
    items = [Item("compare", trial.id, partner) for partner in partners]
    if config.ask_scores or not partners:
        items.append(Item("rate", trial.id))
    return items


def next_item(
    db: Session,
    *,
    holds: HoldBook,
    session: models.LearningSession,
    rater: models.Rater,
    hold_seconds: float,
    refitting: bool,
) -> Item | Wait:
    """The rater's next item (held for it in `holds`), or why to wait.

    Choosing and holding is check-then-hold: it runs under the book's `choosing` lock, so
    two raters never choose at the same moment. `db` is only read (the server passes a read
    session, so choosing never waits for the database's write lock), and each of its reads
    must see the commits made before it (SQLite's driver runs reads outside a transaction;
    PostgreSQL's default is READ COMMITTED): a snapshot older than the holds would count
    feedback without the answers whose holds are already released.
    """
    with holds.choosing:
        return _next_item(db, holds, session, rater, hold_seconds, refitting)


def _next_item(
    db: Session,
    holds: HoldBook,
    session: models.LearningSession,
    rater: models.Rater,
    hold_seconds: float,
    refitting: bool,
) -> Item | Wait:
    if session.state == "paused":
        return Wait("paused", "The researcher has paused this session.", 10.0)
    if session.state == "finished":
        return Wait("finished", "This session is finished: thank you!", 60.0)
    config = SessionConfig.model_validate(session.config)
    # The holds first, then the database: a hold released before this read belongs to an
    # answer already committed, which the reads below see (app.services.holds).
    mine = holds.held_by(rater.id)
    held_by_others = holds.trials_held_by_others(session.id, rater.id)
    answered = _answered_by(db, rater.id, session.id)
    batch = current_batch(db, session.id)
    if batch is None:
        return Wait("simulating", "The first trials are being simulated.", 2.0)
    items, waiting_on_others, pending = _open_items(
        db, held_by_others, session, config, rater, answered, batch
    )
    if mine is not None and mine.session_id == session.id:
        held = Item(mine.kind, mine.trial_id, mine.other_trial_id)
        # a blinded repeat is of an answered item (its answer releases the hold)
        if ((held.kind, held.trial_id, held.other_trial_id) in answered) == mine.repeat:
            # still on it: the hold lasts another hold_seconds, served when it first was
            holds.hold(
                session.id,
                rater.id,
                held.kind,
                held.trial_id,
                held.other_trial_id,
                hold_seconds,
                repeat=mine.repeat,
            )
            following = [i for i in items if i != held]
            planned = repeats.plan(
                db,
                config,
                session.id,
                rater.id,
                serving=(held.kind, held.trial_id, held.other_trial_id),
                serving_repeat=mine.repeat,
            )
            return replace(held, upcoming=_upcoming(planned.after, following))
        holds.drop(rater.id)
    if items:
        planned = repeats.plan(db, config, session.id, rater.id)
        if planned.now is not None:  # instead of the next item, which comes after it
            repeat = planned.now
            holds.hold(
                session.id,
                rater.id,
                repeat.kind,
                repeat.trial_id,
                repeat.other_trial_id,
                hold_seconds,
                repeat=True,
            )
            return Item(
                repeat.kind,
                repeat.trial_id,
                repeat.other_trial_id,
                upcoming=_upcoming(planned.after, items),
            )
        item = items[0]
        holds.hold(
            session.id, rater.id, item.kind, item.trial_id, item.other_trial_id, hold_seconds
        )
        return replace(item, upcoming=_upcoming(planned.after, items[1:]))
    if refitting:
        return Wait(
            "refitting", "Learning from the last batch: the next trials come in a few seconds.", 2.0
        )
    if pending:
        return Wait("simulating", f"{pending} trial(s) of this batch are being simulated.", 2.0)
    if waiting_on_others:
        return Wait("others", "The remaining trials are with other raters right now.", 10.0)
    return Wait(
        "waiting",
        "Everything in this batch has your answer; waiting for the other raters or the next batch.",
        5.0,
    )


def _upcoming(repeat: repeats.RepeatItem | None, following: list[Item]) -> Item | None:
    """The hint of the item after the one served: the repeat planned to come next, if one
    is (it replaces an item, so only while one follows), else the next open item."""
    if not following:
        return None
    if repeat is not None:
        return Item(repeat.kind, repeat.trial_id, repeat.other_trial_id)
    return following[0]


def _open_items(
    db: Session,
    held_by_others: set[int],
    session: models.LearningSession,
    config: SessionConfig,
    rater: models.Rater,
    answered: set[tuple[str, int, int | None]],
    batch: int,
) -> tuple[list[Item], bool, int]:
    """The rater's open items of the batch in order (module docstring), whether some were
    left out because other raters hold them, and how many of the batch's trials are still
    queued or running."""
    trials = [
        _TrialRef(
            row.id,
            row.index_in_session,
            row.batch_index,
            shown_state(row.state, row.has_files, row.error),
            refits.learning_context(row),
        )
        for row in db.execute(
            select(
                models.Trial.id,
                models.Trial.index_in_session,
                models.Trial.batch_index,
                models.Trial.state,
                models.Trial.trajectory_path.is_not(None).label("has_files"),
                models.Trial.error,
                models.Trial.context_true_m_per_s,
                models.Trial.context_estimated_m_per_s,
            )
            .where(models.Trial.session_id == session.id)
            .order_by(models.Trial.index_in_session)
        )
    ]
    in_batch = [t for t in trials if t.batch_index == batch]
    counts = batch_feedback_counts(db, session.id, batch, rater.id)
    finished = [t for t in trials if t.state == "done"]
    protocol = protocol_config(config)
    fits = answered_pairs = None
    if protocol.query_strategy in PAIR_CRITERIA:
        fits = QueryFits.of(db, session)
        answered_pairs = first_comparisons(db, session.id)
    waiting_on_others = False
    items: list[Item] = []
    earlier: list[_TrialRef] = []  # the finished trials before `trial` (trials are in order)
    next_finished = 0
    for trial in in_batch:
        while (
            next_finished < len(finished)
            and finished[next_finished].index_in_session < trial.index_in_session
        ):
            earlier.append(finished[next_finished])
            next_finished += 1
        if trial.state in UNFINISHED:
            break  # a trial is compared with those before it: later ones wait for it
        if trial.state != "done":
            continue
        feedback = counts.get(trial.id, NO_FEEDBACK)
        enough = feedback.n_raters >= config.raters_per_trial
        if enough and not feedback.from_rater:
            continue
        if not config.overlap and trial.id in held_by_others:
            waiting_on_others = True
            continue
        for item in _items_for(config, protocol, trial, earlier, fits, answered_pairs or {}):
            if (item.kind, item.trial_id, item.other_trial_id) in answered:
                continue
            if enough and item.kind == "compare":
                continue
            items.append(item)
    pending = sum(1 for t in in_batch if t.state in UNFINISHED)
    return items, waiting_on_others, pending
