"""Benchmark JSON is standard JSON: what was not measured is null."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.jsonio import figures_json, without_nan


def _strict(text: str) -> object:
    def refuse(token: str) -> None:
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_values_become_null_at_any_depth_and_the_rest_is_kept() -> None:
    figures = {
        "a": math.nan,
        "b": [1.0, np.float64("nan"), {"c": -math.inf}],
        "d": (2, "x"),
        "e": np.float64(0.25),
        "f": None,
        "g": True,
    }
    parsed = _strict(figures_json(figures))
    assert parsed == {
        "a": None,
        "b": [1.0, None, {"c": None}],
        "d": [2, "x"],
        "e": 0.25,
        "f": None,
        "g": True,
    }
    assert without_nan([math.inf]) == [None]
    assert figures_json({"z": 1, "y": 2}, sort_keys=True).index('"y"') < figures_json(
        {"z": 1, "y": 2}, sort_keys=True
    ).index('"z"')


def test_the_strict_reader_refuses_what_plain_json_dumps_writes() -> None:
    with pytest.raises(ValueError, match="NaN"):
        _strict(json.dumps({"a": math.nan}))
