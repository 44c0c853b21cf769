"""Benchmark figures as standard JSON: a value that was not measured (NaN) is written as
null, not as the NaN token that Python's json writes and other JSON readers refuse."""

from __future__ import annotations

import json
import math
from typing import Any


def without_nan(value: Any) -> Any:
    """value with every non-finite float (NaN, ±inf) inside dicts, lists and tuples as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: without_nan(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [without_nan(v) for v in value]
    return value


def figures_json(figures: dict[str, Any], *, sort_keys: bool = False) -> str:
    """Indented standard JSON of a benchmark's figures, ending in a newline."""
    return json.dumps(without_nan(figures), indent=2, sort_keys=sort_keys, allow_nan=False) + "\n"
