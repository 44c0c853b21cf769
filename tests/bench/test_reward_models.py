"""The reward-model bake-off (`handover bench reward-models`) on a 7-D analytic stand-in
for the simulator: the within-context correlation ignores what C-REPS's value function
removes, and the figures are bounded and reach the table, JSON and plot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.stats import spearmanr

from app.learning import creps, raters
from app.learning.jobs import SimulatedTrial
from app.learning.protocol import ProtocolConfig
from bench.experiment import parameter_space
from bench.plots import reward_models_plot
from bench.reward_models import format_table, rank_correlations, run_benchmark, within_context
from tests.bench.test_plots import _png_size

SPACE = parameter_space()
SMALL = ProtocolConfig(n_initial_trials=14, n_artificial=100, restarts=0)


def _analytic(context_m_per_s: float, policy: Any, seed: int) -> SimulatedTrial:
    """u = 10 − 10‖x − 0.7‖² − 2 s in box units x, plus N(0, 0.3²) for the person `seed`."""
    omega = policy(context_m_per_s)
    x = (omega - SPACE.low) / (SPACE.high - SPACE.low)
    u = (
        10.0
        - 10.0 * float(np.sum((x - 0.7) ** 2))
        - 2.0 * context_m_per_s
        + 0.3 * float(np.random.default_rng(seed).normal())
    )
    return SimulatedTrial(
        omega=omega, context_estimated_m_per_s=None, metrics={"success": True, "u": u}
    )


def test_within_context_removes_exactly_a_quadratic_in_the_context() -> None:
    rng = np.random.default_rng(0)
    s = rng.uniform(0.2, 1.2, 60)
    predicted, target = rng.normal(size=60), rng.normal(size=60)
    residual = within_context(predicted, s)
    psi = creps.value_features(s[:, None])
    np.testing.assert_allclose(psi.T @ residual, 0.0, atol=1e-9)  # orthogonal to ψ(s)
    shifted = predicted + 3.0 - 2.0 * s + 5.0 * s**2  # a different value function V(s)
    assert rank_correlations(shifted, target, s)[1] == pytest.approx(
        rank_correlations(predicted, target, s)[1], abs=1e-12
    )
    # a model right about ω but wrong about how the context matters (a quadratic in s)
    # ranks perfectly within context, and not overall
    target = predicted + 4.0 * s**2
    overall, within = rank_correlations(predicted - 4.0 * s**2, target, s)
    assert within == pytest.approx(1.0) and overall < 0.99


def test_the_bake_off_on_a_noiseless_smooth_truth(tmp_path: Path) -> None:
    rater = raters.SyntheticRater(utility=lambda outcome: float(outcome["u"]))
    result = run_benchmark(
        2,
        held_out=40,
        people=4,
        variants=["evidence", "smooth"],
        simulate=_analytic,
        space=SPACE,
        rater=rater,
        config=SMALL,
        map_fn=map,
        progress=False,
    )
    # the ceiling, computed here independently from the held-out utilities it reports:
    # split halves of the people, Spearman-Brown, and a quadratic fit in s for "within"
    u = np.array(result["held_out_utilities"])
    s = np.array(result["held_out_contexts_m_per_s"])
    assert u.shape == (4, 40) and s.shape == (40,)
    first, second = u[:2].mean(axis=0), u[2:].mean(axis=0)

    def residual(v: np.ndarray) -> np.ndarray:
        return v - np.polyval(np.polyfit(s, v, 2), s)

    for key, (a, b) in (
        ("rho", (first, second)),
        ("rho_within", (residual(first), residual(second))),
    ):
        r = spearmanr(a, b)[0]
        assert result["ceiling"][key] == pytest.approx(np.sqrt(2 * r / (1 + r)), rel=1e-9)
        assert 0 < result["ceiling"][key] < 1  # the people differ: no model ranks perfectly
    for row in result["variants"]:
        assert len(row["rho"]) == len(row["rho_within"]) == 2
        assert all(-1.0 <= v <= 1.0 for v in row["rho"] + row["rho_within"])
        assert row["rho_mean"] == pytest.approx(np.mean(row["rho"]))
        assert all(len(ls) == SPACE.n_params + 1 for ls in row["lengthscales"])
    assert result["variants"][1]["lengthscales"] == [[5.0] * 8] * 2  # smooth: held
    smooth = next(r for r in result["variants"] if r["name"] == "smooth")
    assert smooth["rho_mean"] > 0.3  # a quadratic truth is what the smooth model can fit
    table = format_table(result)
    assert table.splitlines()[1].startswith("evidence") and "14 initial trials" in table
    assert "evidence: fitted lengthscales below 1" in table
    out = tmp_path / "models.png"
    reward_models_plot(result, out)
    assert _png_size(out) == (1320, 480)
    with pytest.raises(ValueError, match="unknown variant"):
        run_benchmark(
            1,
            variants=["psychic"],
            simulate=_analytic,
            space=SPACE,
            rater=rater,
            config=SMALL,
            map_fn=map,
            progress=False,
        )


def test_the_command_refuses_an_unknown_model_by_name() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "bench", "reward-models", "--variants", "smooth,psychic"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2 and "psychic" in proc.stderr
