"""The benchmarks' --plot figures: a PNG of the documented size from a result dict."""

from __future__ import annotations

import struct
from pathlib import Path

from bench.plots import human_feedback_plot, toy_cannon_plot


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def test_toy_cannon_plot(tmp_path: Path) -> None:
    settings = [
        {
            "name": name,
            "evaluations": [40, 45, 50],
            "curve_mean": [-4.0, -2.0, -1.0],
            "mean": -1.0,
            "std": 0.2,
            "paper": paper,
            "paper_curve": {"evaluations": [40, 50], "mean": [-4.5, -1.5]},
        }
        for name, paper in (("consecutive", {"mean": -1.43, "std": 1.37}), ("oracle", None))
    ]
    out = tmp_path / "toy.png"
    toy_cannon_plot({"settings": settings, "seeds": 2}, out)
    assert _png_size(out) == (1560, 600)  # 13 x 5 in at 120 dpi


def test_human_feedback_plot(tmp_path: Path) -> None:
    rows = [
        {
            "subject": s,
            "setting": m,
            "rank_correlation": 0.5,
            "neighbour_rank_correlation": 0.4,
            "direct_pair_accuracy": None if s == "b" else 0.7,
        }
        for s in ("a", "b")
        for m in ("gaussian", "ordinal")
    ]
    out = tmp_path / "hf.png"
    human_feedback_plot({"rows": rows}, out)
    assert _png_size(out) == (1440, 540)
