"""The project's wheel, built from the files git tracks (as a clean clone holds them), carries
every module and every file the server reads at run time: the frontend, the migrations and
alembic.ini, as data files under share/handover-lab/ where app/resources.py looks.

Built offline with the locked build tools (requirements/build.txt, in the dev environment),
without build isolation, so the test needs no package index.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DATA = "handover_lab-0.1.0.data/data/share/handover-lab/"


def tracked(*paths: str) -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", "--", *paths], cwd=ROOT, check=True, capture_output=True, text=True
    )
    return out.stdout.split()


def test_the_wheel_carries_the_modules_and_the_run_time_files(tmp_path: Path) -> None:
    source = tmp_path / "source"
    for name in tracked("."):
        target = source / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes((ROOT / name).read_bytes())
    pip = [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation"]
    subprocess.run(
        [*pip, "--no-index", "--wheel-dir", str(tmp_path / "dist"), str(source)],
        check=True,
        capture_output=True,
    )
    (wheel,) = (tmp_path / "dist").glob("handover_lab-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())

    modules = [n for n in tracked("sim", "app", "bench") if n.endswith(".py")]
    assert modules and not [n for n in modules if n not in names]
    run_time = tracked("frontend", "migrations", "alembic.ini")
    missing = [n for n in run_time if DATA + n not in names]
    assert not missing, f"the wheel lacks {missing}"
    assert not [n for n in names if n.startswith("tests/")], "the tests are not shipped"
