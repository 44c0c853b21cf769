"""Trial rows of older servers, with absolute paths, get keys relative to the storage root;
paths outside it stay as they were, and are never served."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import Engine, select, update

from app.db import models
from app.db.engine import make_sessionmaker
from app.services import files, sessions
from app.services.session_config import SessionConfig
from app.services.storage import Storage


@pytest.fixture
def root(tmp_path: Path) -> Path:
    (tmp_path / "data" / "sessions").mkdir(parents=True)
    (tmp_path / "data" / "sessions" / "replay.viser").write_bytes(b"ours")
    (tmp_path / "secret.txt").write_bytes(b"not ours")
    return tmp_path / "data"


def test_older_absolute_rows_become_relative_and_foreign_ones_stay_unserved(
    engine: Engine, root: Path
) -> None:
    with make_sessionmaker(engine)() as db:
        session = sessions.create_session(
            db,
            name="f",
            config=SessionConfig.model_validate({"n_initial_trials": 2, "max_trials": 2}),
        )
        a, b = db.scalars(
            select(models.Trial.id)
            .where(models.Trial.session_id == session.id)
            .order_by(models.Trial.id)
        ).all()
        db.execute(
            update(models.Trial)
            .where(models.Trial.id == a)
            .values(
                state="done",
                trajectory_path=str(root / "sessions" / "t.npz"),
                replay_path=str(root / "sessions" / "replay.viser"),
            )
        )
        db.execute(
            update(models.Trial)
            .where(models.Trial.id == b)
            .values(
                state="done",
                trajectory_path=str(root.parent / "secret.txt"),
                replay_path="sessions/replay.viser",
            )
        )
        db.commit()
        assert files.relativize_paths(db, root) == (2, 1)
        rows = {
            t.id: (t.trajectory_path, t.replay_path)
            for t in db.scalars(select(models.Trial).where(models.Trial.id.in_([a, b])))
        }
    assert rows[a] == ("sessions/t.npz", "sessions/replay.viser")
    assert rows[b] == (str(root.parent / "secret.txt"), "sessions/replay.viser")
    assert not Storage.folder(root).is_file(rows[b][0])  # kept, and never served
