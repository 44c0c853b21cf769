"""The server's own files, named relative to its data root (`Settings.data_dir`).

Every trial file path the database stores is relative to the data root, in POSIX form
(`sessions/3/trials/00012/trajectory.npz`), and every file a route reads is resolved under
the root first: a stored path that resolves outside it (an absolute path elsewhere, `..`,
a symlink out of the root) names no file, so nothing outside the root is ever opened.
Imports carry no paths at all (`app.services.export`): an imported trial's files are
re-simulated from its seed (`app.services.restoring`).

Rows written before paths were stored relative hold absolute paths; `relativize_paths`
rewrites those inside the root at start-up. It leaves the others as they are (the file
routes answer them as missing): a server started once with the wrong `DATA_DIR` must not
throw its trials' paths away.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from app.db import models


def stored_path(data_dir: Path, path: str | Path) -> str:
    """`path`, a file the server wrote inside the data root, as the database stores it.

    Raises ValueError when `path` lies outside the root (a worker writing elsewhere is a
    bug, and storing such a path would make the file routes refuse it later anyway).
    """
    root = data_dir.resolve()
    full = (root / path).resolve()
    if not full.is_relative_to(root):
        raise ValueError(f"{path} is outside the data root {root}")
    return full.relative_to(root).as_posix()


def resolve(data_dir: Path, stored: str | None) -> Path | None:
    """The file a stored path names, or None when it is unset, is not a file, or resolves
    outside the data root (symlinks followed)."""
    if not stored:
        return None
    root = data_dir.resolve()
    full = (root / stored).resolve()
    if not full.is_relative_to(root) or not full.is_file():
        return None
    return full


def relativize_paths(db: Session, data_dir: Path) -> tuple[int, int]:
    """Rewrite the trials' absolute stored paths inside the root as relative ones; leave
    those outside it (never served). Returns (paths rewritten, paths left outside)."""
    root = data_dir.resolve()
    rows = db.scalars(
        select(models.Trial).where(
            or_(models.Trial.trajectory_path.like("/%"), models.Trial.replay_path.like("/%"))
        )
    ).all()
    rewritten = outside = 0
    for trial in rows:
        for name in ("trajectory_path", "replay_path"):
            value = getattr(trial, name)
            if value is None or not Path(value).is_absolute():
                continue
            full = Path(value).resolve()
            if full.is_relative_to(root):
                setattr(trial, name, full.relative_to(root).as_posix())
                rewritten += 1
            else:
                outside += 1
    db.commit()
    return rewritten, outside
