"""The lock files (docs/development.md#the-lock-files) agree with pyproject.toml and with the
environment that `make` installed from them.

- pyproject.toml declares ranges, never one exact version, so that the package installs
  beside other projects' dependencies;
- each lock pins every requirement to one version inside its range, with hashes;
- requirements/app.txt (the image) and requirements/dev.txt (make, CI) agree on every
  package they share, so the image runs what the suite tested;
- the running environment holds exactly the versions requirements/dev.txt pins (a stale
  lock, or a package installed by hand and not locked, fails here).
"""

from __future__ import annotations

import importlib.metadata
import re
import sysconfig
import tomllib
from pathlib import Path

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import NormalizedName, canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)(\[[^\]]*\])?==([^\s;\\]+)\s*(?:;\s*([^\\]+))?")


def lock_pins(name: str) -> dict[NormalizedName, tuple[str, str | None]]:
    """Package -> (version, marker or None) of one lock file; every pin carries a hash."""
    text = (ROOT / "requirements" / name).read_text()
    pins: dict[NormalizedName, tuple[str, str | None]] = {}
    for block in re.split(r"\n(?=\S)", text):
        match = PIN.match(block)
        if match is None:
            continue
        assert "--hash=sha256:" in block, f"{name}: {match.group(1)} is pinned without a hash"
        marker = match.group(4).strip() if match.group(4) else None
        pins[canonicalize_name(match.group(1))] = (match.group(3), marker)
    assert pins, f"{name} pins nothing"
    return pins


def declared(*, extras: tuple[str, ...], groups: tuple[str, ...]) -> list[Requirement]:
    """The requirements pyproject.toml declares: dependencies, the given extras and groups
    (groups' include-group entries followed)."""
    project = PYPROJECT["project"]
    lines = list(project["dependencies"])
    for extra in extras:
        lines += project["optional-dependencies"][extra]
    table = PYPROJECT["dependency-groups"]

    def group(name: str) -> list[str]:
        out: list[str] = []
        for entry in table[name]:
            out += group(entry["include-group"]) if isinstance(entry, dict) else [entry]
        return out

    for name in groups:
        lines += group(name)
    return [Requirement(line) for line in lines]


LOCKS = {
    "app.txt": {"extras": ("postgresql",), "groups": ()},
    "dev.txt": {"extras": ("postgresql", "bench"), "groups": ("dev",)},
}


def test_pyproject_declares_ranges_not_exact_versions() -> None:
    everything = declared(extras=tuple(PYPROJECT["project"]["optional-dependencies"]), groups=())
    everything += declared(extras=(), groups=tuple(PYPROJECT["dependency-groups"]))
    for requirement in everything:
        operators = {spec.operator for spec in requirement.specifier}
        assert operators, f"{requirement} has no version range"
        assert not operators & {"==", "==="}, f"{requirement} pins one version"
        assert "<" in operators, f"{requirement} has no upper bound"


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_each_requirement_is_locked_inside_its_range(lock: str) -> None:
    pins = lock_pins(lock)
    for requirement in declared(**LOCKS[lock]):  # type: ignore[arg-type]
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{lock} does not lock {requirement.name}"
        version, _ = pins[name]
        assert requirement.specifier.contains(version, prereleases=True), (
            f"{lock} locks {requirement.name}=={version}, outside {requirement.specifier}"
        )


def test_the_image_lock_agrees_with_the_tested_lock() -> None:
    app, dev = lock_pins("app.txt"), lock_pins("dev.txt")
    for name, (version, _) in app.items():
        assert name in dev, f"app.txt locks {name}, which dev.txt (the tested one) does not"
        assert dev[name][0] == version, f"{name}: app.txt {version}, dev.txt {dev[name][0]}"


def test_the_environment_is_the_locked_one() -> None:
    environment = default_environment()
    wanted = {
        name: version
        for name, (version, marker) in lock_pins("dev.txt").items()
        if marker is None or Requirement(f"x; {marker}").marker.evaluate(environment)  # type: ignore[union-attr]
    }
    # what pip installed into this environment: a package's vendored copies (Ray puts its
    # `thirdparty_files` on sys.path once imported, as another test may have done in this
    # process) are its own, not the environment's
    site = {Path(sysconfig.get_paths()[k]).resolve() for k in ("purelib", "platlib")}
    installed = {
        canonicalize_name(dist.metadata["Name"]): dist.version
        for dist in importlib.metadata.distributions()
        if Path(str(dist.locate_file(""))).resolve() in site
    }
    wrong = {n: (v, installed.get(n)) for n, v in wanted.items() if installed.get(n) != v}
    assert not wrong, f"locked -> installed versions that differ (run `make`): {wrong}"
    # Installed by hand and not locked: what the suite ran on is not what CI will install.
    allowed = {"handover-lab", "pip", "setuptools", "wheel"}
    unlocked = sorted(set(installed) - set(wanted) - allowed)
    assert not unlocked, (
        f"installed but not in requirements/dev.txt: {unlocked} (`make clean`, then `make`)"
    )
