"""Stored paths are relative to the data root, and nothing outside it resolves."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import Engine, select, update

from app.db import models
from app.db.engine import make_sessionmaker
from app.services import files, sessions
from app.services.session_config import SessionConfig


@pytest.fixture
def root(tmp_path: Path) -> Path:
    (tmp_path / "data" / "sessions").mkdir(parents=True)
    (tmp_path / "data" / "sessions" / "replay.viser").write_bytes(b"ours")
    (tmp_path / "secret.txt").write_bytes(b"not ours")
    return tmp_path / "data"


def test_only_files_inside_the_root_resolve(root: Path) -> None:
    inside = root / "sessions" / "replay.viser"
    assert files.resolve(root, "sessions/replay.viser") == inside.resolve()
    assert files.resolve(root, str(inside)) == inside.resolve()  # an older absolute row
    (root / "sessions" / "out.viser").symlink_to(root.parent / "secret.txt")
    for stored in (
        str(root.parent / "secret.txt"),
        "../secret.txt",
        "sessions/../../secret.txt",
        "sessions/out.viser",
        "sessions/none.viser",
        "sessions",
        "",
        None,
    ):
        assert files.resolve(root, stored) is None, stored


def test_a_stored_path_is_relative_and_a_path_outside_is_refused(root: Path) -> None:
    assert files.stored_path(root, root / "sessions" / "replay.viser") == "sessions/replay.viser"
    with pytest.raises(ValueError, match="outside the data root"):
        files.stored_path(root, root.parent / "secret.txt")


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
    assert files.resolve(root, rows[b][0]) is None  # kept, and never served
