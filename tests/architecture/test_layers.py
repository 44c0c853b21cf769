"""Layers import downward only (DESIGN.md): checked on every module's import statements."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = {
    "sim": ("app", "sqlalchemy", "fastapi", "bench"),
    "app/learning": ("pybullet", "sqlalchemy", "fastapi", "sim", "app.db", "app.api",
                     "app.services"),
}


def imported_modules(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def _violations(package: str, forbidden: tuple[str, ...]) -> list[str]:
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for name in imported_modules(path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                found.append(f"{path.relative_to(ROOT)} imports {name}")
    return found


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_layer_imports_only_downward(package: str) -> None:
    if not (ROOT / package).exists():
        pytest.skip(f"{package} does not exist yet")
    assert _violations(package, FORBIDDEN[package]) == []


def test_the_checker_sees_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom app.db import models\nimport sqlalchemy.orm\n")
    assert imported_modules(bad) == ["os", "app.db", "sqlalchemy.orm"]
