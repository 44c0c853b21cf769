"""Layers import downward only (docs/architecture.md#boundaries): checked on every
module's import statements."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = {
    "sim": ("app", "sqlalchemy", "fastapi", "bench"),
    "app/learning": (
        "pybullet",
        "sqlalchemy",
        "fastapi",
        "starlette",
        "uvicorn",
        "viser",
        "sim",
        "bench",
        "app.db",
        "app.api",
        "app.services",
        "app.main",
        "app.cli",
        "app.cli_server",
        "app.settings",
    ),
    "app/db": ("fastapi", "starlette", "app.api", "app.services", "sim", "pybullet"),
    # Services know no HTTP: they raise app.services.errors, which the API maps to statuses.
    "app/services": (
        "fastapi",
        "starlette",
        "uvicorn",
        "app.api",
        "app.main",
        "app.cli",
        "app.cli_server",
        "bench",
    ),
    # The API reaches the simulator and the learning package only through services.
    "app/api": ("sim", "pybullet", "viser", "app.learning", "bench", "app.cli"),
    # Benchmarks drive the public layers (sim, learning, a real server over HTTP), never
    # the server's internals.
    "bench": ("app.db", "app.services", "app.main", "fastapi", "starlette", "sqlalchemy"),
}
# Only the settings module reads the environment (docs/architecture.md#boundaries).
READS_THE_ENVIRONMENT = {"app/settings.py"}


def imported_modules(path: Path, root: Path = ROOT) -> list[str]:
    """Absolute names of every module `path` imports, relative imports resolved against
    its package (`from ..db import models` in app/learning/x.py is app.db.models), and
    `from package import module` also as package.module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = list(path.relative_to(root).parent.parts)
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, *([node.module] if node.module else [])])
            if module:
                names.append(module)
                names.extend(f"{module}.{alias.name}" for alias in node.names)
    return names


def test_relative_and_from_imports_resolve_to_absolute_names(tmp_path: Path) -> None:
    source = tmp_path / "app" / "learning" / "probe.py"
    source.parent.mkdir(parents=True)
    source.write_text("from ..db import models\nfrom . import reward\nfrom app import api\n")
    names = imported_modules(source, tmp_path)
    assert {"app.db", "app.db.models", "app.learning.reward", "app.api"} <= set(names)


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


def environment_reads(path: Path) -> list[int]:
    """Lines that read the environment: ``os.getenv(...)`` or ``os.environ`` other than as
    an assignment target (setting a variable for a child process is not reading one)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    written = {
        id(target.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign | ast.AugAssign | ast.Delete)
        for target in (node.targets if isinstance(node, ast.Assign | ast.Delete) else [node.target])
        if isinstance(target, ast.Subscript)
    }
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            name = node.attr
        elif isinstance(node, ast.Name):
            name = node.id
        else:
            continue
        if name in ("getenv", "getenvb", "environ", "environb") and id(node) not in written:
            lines.append(node.lineno)
    return sorted(set(lines))


def test_only_the_settings_module_reads_the_environment() -> None:
    readers = [
        f"{path.relative_to(ROOT)}:{line}"
        for path in sorted((ROOT / "app").rglob("*.py"))
        if str(path.relative_to(ROOT)) not in READS_THE_ENVIRONMENT
        for line in environment_reads(path)
    ]
    assert readers == []


def test_the_environment_checker_tells_reading_from_writing(tmp_path: Path) -> None:
    module = tmp_path / "module.py"
    module.write_text(
        "import os\nfrom os import environ\n"
        "os.environ['OMP_NUM_THREADS'] = '1'\n"
        "token = os.environ.get('TOKEN')\n"
        "port = os.getenv('PORT')\n"
        "home = environ['HOME']\n"
    )
    assert environment_reads(module) == [4, 5, 6]


def test_the_checker_sees_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom app.db import models\nimport sqlalchemy.orm\n")
    assert imported_modules(bad, tmp_path) == ["os", "app.db", "app.db.models", "sqlalchemy.orm"]
