"""Test-session setup shared by every layer, and the markers by folder: `browser` for
tests/browser (Debian's Chromium), `slow` for tests/integration (whole studies)."""

from pathlib import Path

import pytest

from app.learning.blas import single_threaded_blas

single_threaded_blas()

TESTS = Path(__file__).resolve().parent
FOLDER_MARKS = {"browser": pytest.mark.browser, "integration": pytest.mark.slow}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        folder = Path(item.path).resolve().relative_to(TESTS).parts[0]
        if folder in FOLDER_MARKS:
            item.add_marker(FOLDER_MARKS[folder])
