"""Re-simulate the files of done trials that have none (imported trials), from their seeds.

An export carries no file paths (`app.services.export`), so an imported trial is done, with
its parameters and metrics, but has no trajectory or replay. A trial is reproducible from
its row: (context, seed, policy version, stored standard normals z) give the same
simulation, byte for byte (`app.services.simulation`). The dispatcher runs such trials
through the same worker job as new ones when the pool has room (`Orchestrator`), whatever
the session's state, and stores the files only when the re-simulation reproduces the stored
outcome: the same parameters and the same metrics. A trial whose re-simulation differs (an
export from another simulator version) keeps no files, and its `error` says why; the file
routes then answer 409 with that text. A trial being restored keeps its state "done".
"""

from __future__ import annotations

import math
from collections.abc import Collection
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import models
from app.services.simulation import TrialOutput

# Metrics are compared to this relative tolerance: the stored values went through JSON.
OUTCOME_RTOL = 1e-9


def shown_state(state: str, has_files: bool, error: str | None) -> str:
    """A trial's state as far as showing it goes: a done trial without files is
    "restoring" while the server re-simulates them, or "unavailable" when that failed;
    neither can be shown, and an unavailable one never will be (its batch counts it as
    failed, `app.services.batches`)."""
    if state != "done" or has_files:
        return state
    return "restoring" if error is None else "unavailable"


def next_to_restore(db: Session, skip: Collection[int]) -> models.Trial | None:
    """The oldest done trial without files or an error, not in `skip`."""
    query = (
        select(models.Trial)
        .where(
            models.Trial.state == "done",
            models.Trial.trajectory_path.is_(None),
            models.Trial.error.is_(None),
        )
        .order_by(models.Trial.id)
        .limit(1)
    )
    if skip:
        query = query.where(models.Trial.id.not_in(list(skip)))
    return db.scalar(query)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool) or a is None or b is None:
        return a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        try:
            if math.isnan(a) or math.isnan(b):
                return math.isnan(a) and math.isnan(b)
            return math.isclose(a, b, rel_tol=OUTCOME_RTOL, abs_tol=1e-12)
        except OverflowError:  # an integer no float holds (a crafted export): it differs
            return a == b
    return bool(a == b)


def differences(trial: models.Trial, output: TrialOutput) -> list[str]:
    """The stored outcome fields that the re-simulation `output` does not reproduce."""
    stored = {
        "params": trial.params,
        "metrics": trial.metrics,
        "context_estimated_m_per_s": trial.context_estimated_m_per_s,
    }
    again = {
        "params": output.params,
        "metrics": output.metrics,
        "context_estimated_m_per_s": output.context_estimated_m_per_s,
    }
    return [name for name in stored if not _same(stored[name], again[name])]


def reproduces(db: Session, output: TrialOutput) -> list[str]:
    """The stored outcome fields of `output`'s trial that the re-simulation does not
    reproduce (empty: its files may be stored)."""
    return differences(db.get_one(models.Trial, output.trial_id), output)


def mark_restored(db: Session, trial_id: int, trajectory: str, replay: str) -> None:
    """Store the storage keys of a reproducing re-simulation's files (written by the
    caller)."""
    trial = db.get_one(models.Trial, trial_id)
    trial.trajectory_path = trajectory
    trial.replay_path = replay
    db.commit()


def mark_unreproduced(db: Session, trial_id: int, differ: list[str]) -> None:
    """The re-simulation differs from the stored outcome in `differ`: no files, and why."""
    trial = db.get_one(models.Trial, trial_id)
    trial.error = (
        "re-simulated from its seed, this trial did not reproduce its stored "
        f"{', '.join(differ)} (an export from another simulator version?): "
        "it has no replay"
    )
    db.commit()


def mark_unrestorable(db: Session, trial_id: int, error: str) -> None:
    """The re-simulation itself failed: keep the trial done, without files, and say why."""
    db.execute(
        update(models.Trial)
        .where(models.Trial.id == trial_id)
        .values(error=f"could not re-simulate it from its seed: {error}")
    )
    db.commit()
