"""HoldBook: the items handed to raters, each kept for its rater for a few minutes.

A hold lives in the server process's memory, not in the database: choosing a rater's next
item is then a read of the database plus a reservation here, and never waits for the
database's write lock (which an answer's fsynced commit holds for as long as the disk takes:
up to a few hundred milliseconds on a busy disk). The server runs one process per database
(the orchestrator requires it), so one book per process sees every hold. A restart forgets
the holds: the items are then offered afresh, which costs at most a repeated judgement.

`choosing` makes choose-and-hold atomic: `app.services.tasks.next_item` chooses and holds
under it, so two raters never choose at the same moment. The book's own reads and writes
take only a short internal lock, so releasing a hold (on the event loop, after an answer's
commit) never waits for a choice in progress. A choice reads the holds before the database
(tasks.py): a hold released before that read belongs to an answer already committed, so the
database reads that follow see the answer.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Hold:
    """Item (kind, trial_id, other_trial_id) held for a rater of a session until
    `expires_at_s` (seconds on the book's clock); first served to it at `served_at_s`
    (same clock; asking again for the same item keeps that time)."""

    session_id: int
    rater_id: int
    kind: str
    trial_id: int
    other_trial_id: int | None
    expires_at_s: float
    served_at_s: float = 0.0
    watch_s: float | None = None
    """Seconds its replay takes to watch (app.services.watching), once the server knows."""
    watch_gate: bool = False
    """Whether the session refuses an answer sooner than watch_s after serving."""
    repeat: bool = False
    """A blinded repeat of an item the rater answered before (app.services.repeats): its
    answer is stored as a repeat. It keeps the trial from nobody else, so it never expires
    (only a new hold of the rater replaces it): an answer after a long look, or after a
    break, is still stored as a repeat, never as an edit of the original."""

    def is_item(self, kind: str, trial_id: int, other_trial_id: int | None) -> bool:
        return (self.kind, self.trial_id, self.other_trial_id) == (kind, trial_id, other_trial_id)


class HoldBook:
    """At most one hold per rater (a new hold replaces the rater's old one)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.choosing = threading.Lock()
        self._lock = threading.Lock()  # guards _by_rater, held only for dict operations
        self._clock = clock
        self._by_rater: dict[int, Hold] = {}

    def _expire(self) -> None:
        now = self._clock()
        for rater_id in [
            r for r, h in self._by_rater.items() if h.expires_at_s < now and not h.repeat
        ]:
            del self._by_rater[rater_id]

    def held_by(self, rater_id: int) -> Hold | None:
        """The rater's unexpired hold, if any."""
        with self._lock:
            self._expire()
            return self._by_rater.get(rater_id)

    def trials_held_by_others(self, session_id: int, rater_id: int) -> set[int]:
        """Trial ids that other raters of the session hold now (the B trial of a pair;
        not those of blinded repeats, which need nobody else to wait)."""
        with self._lock:
            self._expire()
            return {
                h.trial_id
                for h in self._by_rater.values()
                if h.session_id == session_id and h.rater_id != rater_id and not h.repeat
            }

    def hold(
        self,
        session_id: int,
        rater_id: int,
        kind: str,
        trial_id: int,
        other_trial_id: int | None,
        seconds: float,
        *,
        repeat: bool = False,
    ) -> Hold:
        """Hold the item for the rater for `seconds` (replacing its earlier hold); `repeat`:
        it is a blinded repeat (`Hold.repeat`)."""
        if seconds <= 0:
            raise ValueError(f"seconds must be positive, got {seconds}")
        now = self._clock()
        with self._lock:
            old = self._by_rater.get(rater_id)
            keep = (
                old is not None
                and old.expires_at_s >= now
                and old.session_id == session_id
                and old.is_item(kind, trial_id, other_trial_id)
            )
            if keep and old is not None:
                held = replace(old, expires_at_s=now + seconds, repeat=repeat)
            else:
                held = Hold(
                    session_id,
                    rater_id,
                    kind,
                    trial_id,
                    other_trial_id,
                    now + seconds,
                    now,
                    repeat=repeat,
                )
            self._by_rater[rater_id] = held
        return held

    def set_watch(
        self,
        rater_id: int,
        kind: str,
        trial_id: int,
        other_trial_id: int | None,
        watch_s: float | None,
        watch_gate: bool,
    ) -> None:
        """Note, on the rater's hold of this item (if it still holds it), how long its replay
        takes to watch and whether the session's watch gate is on."""
        with self._lock:
            held = self._by_rater.get(rater_id)
            if held is not None and held.is_item(kind, trial_id, other_trial_id):
                self._by_rater[rater_id] = replace(held, watch_s=watch_s, watch_gate=watch_gate)

    def served(
        self, rater_id: int, kind: str, trial_id: int, other_trial_id: int | None
    ) -> tuple[float, Hold] | None:
        """(seconds since the item was first served to the rater, its hold), or None when
        the rater holds another item or none (never served to it, or the hold expired or
        was released)."""
        with self._lock:
            held = self._by_rater.get(rater_id)
            now = self._clock()
            if (
                held is None
                or (held.expires_at_s < now and not held.repeat)
                or not held.is_item(kind, trial_id, other_trial_id)
            ):
                return None
            return now - held.served_at_s, held

    def served_s_ago(
        self, rater_id: int, kind: str, trial_id: int, other_trial_id: int | None
    ) -> float | None:
        """Seconds since the item was first served to the rater (see `served`), or None."""
        found = self.served(rater_id, kind, trial_id, other_trial_id)
        return None if found is None else found[0]

    def release(self, rater_id: int, *trial_ids: int | None) -> None:
        """Drop the rater's hold if it is on one of `trial_ids` (it answered or skipped)."""
        with self._lock:
            held = self._by_rater.get(rater_id)
            if held is not None and held.trial_id in trial_ids:
                del self._by_rater[rater_id]

    def drop(self, rater_id: int) -> None:
        """Drop the rater's hold, whatever it is on."""
        with self._lock:
            self._by_rater.pop(rater_id, None)
