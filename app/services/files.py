"""Trial file paths stored before they were keys.

Every trial file path the database stores is a key of the server's storage: relative to its
root, in POSIX form (`sessions/3/trials/00012/trajectory.npz`, `app.services.storage`,
which never opens anything outside the root). Imports carry no paths at all
(`app.services.export`): an imported trial's files are re-simulated from its seed
(`app.services.restoring`).

Rows written before paths were stored relative hold absolute paths; `relativize_paths`
rewrites those inside a local storage root at start-up. It leaves the others as they are
(the file routes answer them as missing): a server started once with the wrong data folder
must not throw its trials' paths away.
"""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from app.db import models


def relativize_paths(db: Session, root: Path) -> tuple[int, int]:
    """Rewrite the trials' absolute stored paths inside the folder `root` as keys relative
    to it; leave those outside it (never served). Returns (paths rewritten, paths left
    outside)."""
    root = root.resolve()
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
