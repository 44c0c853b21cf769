"""Where the project's files that are not Python modules live: ``frontend/``, ``migrations/``
and ``alembic.ini``.

In a source checkout, and in an editable install (`make`), they sit at the repository's top
level beside ``app/``. A built wheel (the Docker image's non-editable install) carries them
as data files that pip puts under ``<prefix>/share/handover-lab/`` (pyproject.toml,
``[tool.setuptools.data-files]``). The first of the two places that holds ``alembic.ini``
is the root; the source tree wins, so a checkout never runs an older installed copy.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path

SOURCE_ROOT = Path(__file__).resolve().parents[1]
# pip's data folder: the environment's prefix, or the user's base for `pip install --user`.
INSTALLED_ROOTS = (
    Path(sys.prefix) / "share" / "handover-lab",
    Path(sysconfig.get_path("data", f"{os.name}_user")) / "share" / "handover-lab",
)


def resource_root() -> Path:
    """The folder holding ``alembic.ini``, ``migrations/`` and ``frontend/``.

    Raises FileNotFoundError naming every place looked in when none holds them.
    """
    for root in (SOURCE_ROOT, *INSTALLED_ROOTS):
        if (root / "alembic.ini").is_file():
            return root
    places = ", ".join(str(r) for r in INSTALLED_ROOTS)
    raise FileNotFoundError(
        f"alembic.ini, migrations/ and frontend/ are in neither {SOURCE_ROOT} (a source "
        f"checkout) nor {places} (an installed wheel's data files); install the project "
        "with pip from its source tree or from its wheel"
    )
