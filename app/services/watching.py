"""Could the rater have watched the replay? Each answer's timing, and the watch gate.

Raters are the study's only source of truth, so an answer is kept with two figures
(`models.Submission`): `served_to_answer_s`, how long after the item was first served to
the rater (`/next`, the hold's `served_at_s`) the answer arrived, and `watch_s`, how long
the item's replay takes to play at normal speed through the release plus 0.3 s (for a
pair: until both trials have; `sim.replay.watch_until_s`). An answer with
`served_to_answer_s < watch_s` came before the replay could have been watched.

With the session's `watch_gate` on (the default), such an answer is refused (409): the
rating station keeps its answer keys disabled until the replay has played that far, so
only a script can hit this. An answer to an item not served to the rater (a scripted
answer without `/next`, or after its hold expired) is kept with a null
`served_to_answer_s`; the export and the dashboard show it for a researcher to filter.
Skips and undos are not judgements and are never gated.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import models
from app.services import storage
from app.services.errors import ConflictError
from app.services.feedback import Timing
from app.services.holds import Hold
from app.services.session_config import SessionConfig
from app.services.storage import Storage, checked_key


@dataclass(frozen=True)
class ReplayTimes:
    """One trial's replay in trial time (s): where its clock starts, the release, the end."""

    start_s: float
    release_s: float | None
    end_s: float


def replay_times(meta: dict[str, Any]) -> ReplayTimes:
    """A trial's replay window from its trajectory sidecar (`sim.trajectory`): it starts
    where `sim.replay` starts recording it and ends with its last recorded frame, as the
    recording does (frames at record_fps from 0)."""
    from sim.replay import replay_start_s

    events = meta.get("events", {})
    start = replay_start_s(events)
    release = events.get("release_s")
    n_frames = meta.get("array_shapes", {}).get("frame_time_s", [0])[0]
    end = (n_frames - 1) / float(meta.get("record_fps", 30)) if n_frames else start
    return ReplayTimes(
        start_s=start, release_s=None if release is None else float(release), end_s=max(end, start)
    )


def watch_s(trials: Sequence[ReplayTimes]) -> float:
    """Seconds of recording until every trial shown on one clock has played through its
    release + 0.3 s (`sim.replay.watch_until_s`, which the page's view uses too)."""
    from sim.replay import watch_until_s

    return watch_until_s([(t.start_s, t.release_s, t.end_s) for t in trials])


@functools.lru_cache(maxsize=4096)
def _times_of_sidecar(store: Storage, key: str) -> ReplayTimes:
    """The replay times in a stored sidecar (trial files never change once written)."""
    return replay_times(json.loads(store.read(key)))


def watch_s_of(db: Session, store: Storage, trial_ids: Sequence[int]) -> float | None:
    """`watch_s` of the replay showing `trial_ids` (one trial, or A then B on one clock);
    None when a trial is unknown, has no trajectory yet, or its sidecar cannot be read from
    `store`."""
    rows = db.execute(
        select(models.Trial.id, models.Trial.trajectory_path).where(models.Trial.id.in_(trial_ids))
    ).all()
    keys = {row.id: checked_key(row.trajectory_path) for row in rows}
    found = [keys.get(t) for t in trial_ids]
    sidecars = [storage.sibling(key, ".json") for key in found if key is not None]
    if len(sidecars) < len(trial_ids):
        return None
    try:
        return watch_s([_times_of_sidecar(store, key) for key in sidecars])
    except (OSError, ValueError):
        return None


def gate_of(db: Session, session_id: int) -> bool:
    """Whether the session's watch gate is on (its config's `watch_gate`)."""
    config = db.scalar(
        select(models.LearningSession.config).where(models.LearningSession.id == session_id)
    )
    return bool(config is not None and SessionConfig.model_validate(config).watch_gate)


def answer_timing(served: tuple[float, Hold] | None, trial_ids: Sequence[int]) -> Timing:
    """The timing (served_to_answer_s, watch_s) of an answer about `trial_ids` (one trial,
    or A then B), from the rater's hold of the item (`HoldBook.served`: seconds since it
    was served, and the hold with the watch time and gate noted when it was served); no
    database work, so it runs before the answer's write. (None, None) when the item was
    not served to the rater.

    Raises ConflictError when the session's gate is on and the answer came sooner
    after the item was served than its replay takes to watch.
    """
    if served is None:
        return (None, None)
    ago, hold = served
    if hold.watch_gate and hold.watch_s is not None and ago < hold.watch_s:
        shown = " and ".join(f"trial {t}" for t in trial_ids)
        raise ConflictError(
            f"answer came {ago:.1f} s after {shown} was served, but its replay takes "
            f"{hold.watch_s:.1f} s to play through the release; watch it first (this "
            "session's watch_gate is on)"
        )
    return (ago, hold.watch_s)


RAPID_AFTER_PREVIOUS_S = 1.0
"""An answer within this many seconds of the same rater's previous one is flagged rapid."""


@dataclass(frozen=True)
class AnswerFlags:
    """What a researcher filters on, per submission (see `answer_flags`)."""

    could_have_watched: bool | None
    after_previous_s: float | None
    rapid: bool


def answer_flags(submissions: Sequence[models.Submission]) -> dict[int, AnswerFlags]:
    """Flags of every answer (score, preference or skip) among `submissions`, by id.

    could_have_watched: served_to_answer_s ≥ watch_s; None when either was not measured (the
    item was not served to the rater, or the answer predates the measurement).
    after_previous_s: seconds since the same rater's previous answer (None for its first);
    rapid: that gap is below RAPID_AFTER_PREVIOUS_S. Undos are not answers: no flags.
    """
    flags: dict[int, AnswerFlags] = {}
    previous: dict[int, models.Submission] = {}
    for s in sorted(
        (s for s in submissions if s.kind != "undo"), key=lambda s: (s.created_at, s.id)
    ):
        before = previous.get(s.rater_id)
        gap = None if before is None else (s.created_at - before.created_at).total_seconds()
        watched = (
            None
            if s.served_to_answer_s is None or s.watch_s is None
            else s.served_to_answer_s >= s.watch_s
        )
        flags[s.id] = AnswerFlags(watched, gap, gap is not None and gap < RAPID_AFTER_PREVIOUS_S)
        previous[s.rater_id] = s
    return flags


# A rater is flagged for answering faster than the replay (ours) when at least this share of
# its live answers came before they could have been watched, from this many answers on.
BEFORE_WATCHED_SHARE_TO_FLAG = 0.25
MIN_ANSWERS_TO_FLAG = 10


def timing_flags(n_before_watched: int, n_answers: int) -> list[str]:
    """Why a rater's timing looks careless, each reason a sentence; empty when none applies.
    n_before_watched of its n_answers live scores and preferences came sooner after serving
    than their replay takes to watch."""
    if n_answers >= MIN_ANSWERS_TO_FLAG and n_before_watched >= BEFORE_WATCHED_SHARE_TO_FLAG * (
        n_answers
    ):
        return [
            f"{n_before_watched} of its {n_answers} answers came before their replay could "
            "have been watched"
        ]
    return []
