"""The toy cannon task against the authors' code (docs/sources.md) and arithmetic done by
hand here."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import minimize

from app.learning import toy_cannon as tc

DEG = math.pi / 180.0


def _terrain_by_hand(x: float) -> float:
    """y(x) written out term by term from the authors' code (docs/sources.md), divided
    by w_i, not 2 w_i²."""
    return (
        0.3 * math.exp(-((x - 3.0) ** 2) / 0.5)
        + 0.3 * math.exp(-((x - 5.0) ** 2) / 0.5)
        + 0.4 * math.exp(-((x - 6.0) ** 2) / 0.1)
        + 0.2 * math.exp(-((x - 7.0) ** 2) / 2.0)
    )


def _slow_landing_x(angle_rad: float, speed: float = 1.0) -> float:
    """First grid point x_i = i/100, i >= 1, with y_p(x_i) < y(x_i); 12 if there is none."""
    for i in range(1, 1201):
        x = i / 100.0
        y_ball = x * math.tan(angle_rad) - 0.0981 * x * x / (
            2.0 * speed**2 * math.cos(angle_rad) ** 2
        )
        if y_ball < _terrain_by_hand(x):
            return x
    return 12.0


# --- 1. terrain ---------------------------------------------------------------------------


def test_terrain_at_hand_computed_points() -> None:
    # x = 6: 0.3 e^(−9/0.5) + 0.3 e^(−1/0.5) + 0.4 e^0 + 0.2 e^(−1/2)
    y6 = 0.3 * math.exp(-18.0) + 0.3 * math.exp(-2.0) + 0.4 + 0.2 * math.exp(-0.5)
    # x = 3: 0.3 e^0 + 0.3 e^(−4/0.5) + 0.4 e^(−9/0.1) + 0.2 e^(−16/2)
    y3 = 0.3 + 0.3 * math.exp(-8.0) + 0.4 * math.exp(-90.0) + 0.2 * math.exp(-8.0)
    # x = 7: 0.3 e^(−16/0.5) + 0.3 e^(−4/0.5) + 0.4 e^(−1/0.1) + 0.2 e^0
    y7 = 0.3 * math.exp(-32.0) + 0.3 * math.exp(-8.0) + 0.4 * math.exp(-10.0) + 0.2
    got = tc.terrain_height(np.array([6.0, 3.0, 7.0]))
    np.testing.assert_allclose(got, [y6, y3, y7], rtol=1e-12)
    assert y6 == pytest.approx(0.561907, abs=1e-6)  # 0.4 + 0.0406006 + 0.1213061 + 4.6e-9


def test_grid_is_the_authors_grid() -> None:
    assert tc.X_GRID.shape == (1201,)
    assert tc.X_GRID[0] == 0.0
    assert tc.X_GRID[-1] == 12.0
    np.testing.assert_allclose(np.diff(tc.X_GRID), 0.01, atol=1e-12)
    assert tc.TERRAIN_GRID[600] == pytest.approx(_terrain_by_hand(6.0), rel=1e-12)
    assert tc.TERRAIN_GRID[250] == pytest.approx(_terrain_by_hand(2.5), rel=1e-12)


# --- 2. projectile and landing --------------------------------------------------------------


def test_projectile_height_by_hand() -> None:
    # θ = 45°, x = 1: 1·tan45° − 0.0981·1² / (2·1²·cos²45°) = 1 − 0.0981 / (2·0.5) = 0.9019
    assert float(tc.projectile_height(1.0, 45 * DEG)) == pytest.approx(0.9019, abs=1e-12)
    # θ = 30°, x = 2: 2·(1/√3) − 0.0981·4 / (2·0.75) = 1.1547005 − 0.2616 = 0.8931005
    expected = 2.0 / math.sqrt(3.0) - 0.0981 * 4.0 / 1.5
    assert float(tc.projectile_height(2.0, 30 * DEG)) == pytest.approx(expected, abs=1e-12)


def test_low_shot_lands_before_the_first_hill_where_the_slow_loop_says() -> None:
    angle = 5 * DEG
    x_land, y_land = tc.landing_point(angle)
    assert float(x_land) == pytest.approx(_slow_landing_x(angle), abs=1e-12)
    # flat-ground range v² sin(2θ) / 0.0981 = sin 10° / 0.0981 = 0.173648 / 0.0981 = 1.7701;
    # the rising foot of the hill at x = 3 catches the ball a little earlier.
    assert 1.5 < float(x_land) <= 1.77
    assert float(y_land) == pytest.approx(_terrain_by_hand(float(x_land)), rel=1e-12)


def test_landing_matches_slow_loop_for_many_angles() -> None:
    angles = np.array([1.0, 3.0, 12.0, 17.0, 22.0, 31.0, 44.0, 45.0, 58.0, 70.0, 83.0, 89.0]) * DEG
    got = tc.landing_point(angles)[0]
    expected = [_slow_landing_x(float(a)) for a in angles]
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_ball_that_never_comes_down_lands_at_the_last_grid_point() -> None:
    # v = 2 at 45°: flat range 4 / 0.0981 ≈ 40.8 > 12, the ball is above the terrain on the grid
    assert _slow_landing_x(45 * DEG, speed=2.0) == 12.0
    assert int(tc.landing_index(45 * DEG, speed=2.0)) == 1200


# --- 3. clipping ---------------------------------------------------------------------------


def test_angles_are_clipped_to_1_and_89_degrees() -> None:
    raw = np.array([-0.3, 0.0, 0.5 * DEG, 1 * DEG, 45 * DEG, 89 * DEG, 90 * DEG, 2.0])
    expected = np.array([1, 1, 1, 1, 45, 89, 89, 89]) * DEG
    np.testing.assert_allclose(tc.clip_angle(raw), expected, rtol=1e-15)


def test_clip_comes_after_the_noise() -> None:
    s = 3.0
    # ω = 0.5°, noise +1° → θ = 1.5° (clipping first would give 1° + 1° = 2°)
    r = float(tc.reward_deterministic(0.5 * DEG, 1 * DEG, s))
    assert r == float(tc.reward_deterministic(1.5 * DEG, 0.0, s))
    assert r != float(tc.reward_deterministic(2.0 * DEG, 0.0, s))
    # ω = 100° is fired at 89°
    assert float(tc.reward_deterministic(100 * DEG, 0.0, s)) == float(
        tc.reward_deterministic(89 * DEG, 0.0, s)
    )


# --- 4. reward -----------------------------------------------------------------------------


def test_reward_is_zero_on_target_and_negative_elsewhere() -> None:
    angle = 30 * DEG
    x_land = _slow_landing_x(angle)
    assert float(tc.reward_deterministic(angle, 0.0, x_land)) == pytest.approx(0.0, abs=1e-12)
    s = x_land + 0.5
    by_hand = -math.hypot(x_land - s, _terrain_by_hand(x_land) - _terrain_by_hand(s))
    r = float(tc.reward_deterministic(angle, 0.0, s))
    assert r < 0.0
    assert r == pytest.approx(by_hand, abs=1e-12)


def test_expected_reward_matches_monte_carlo() -> None:
    rng = np.random.default_rng(7)
    # 40° towards s = 9.5 lands on the smooth tail of the last hill: quadrature is accurate
    omega, s = 40 * DEG, 9.5
    shots = tc.reward(np.full(20_000, omega), np.full(20_000, s), rng)
    se = float(shots.std(ddof=1)) / math.sqrt(shots.size)
    assert float(tc.expected_reward(omega, s)) == pytest.approx(float(shots.mean()), abs=4 * se)
    # the noise matters: the noise-free shot scores differently
    assert float(tc.expected_reward(omega, s)) != pytest.approx(
        float(tc.reward_deterministic(omega, 0.0, s)), abs=1e-3
    )
    # 20° towards s = 5: the landing jumps over the shadow of the hill at x = 5 within the
    # noise, a discontinuity 21 Gauss-Hermite nodes resolve only to about 0.01
    omega, s = 20 * DEG, 5.0
    shots = tc.reward(np.full(20_000, omega), np.full(20_000, s), rng)
    assert float(tc.expected_reward(omega, s)) == pytest.approx(float(shots.mean()), abs=0.02)


# --- 5. the authors' figures (docs/sources.md) ---------------------------------------


def test_initial_policy_dense_figure() -> None:
    assert tc.evaluate_dense(tc.INITIAL_A_RAD, tc.INITIAL_A_SLOPE_RAD_PER_UNIT) == pytest.approx(
        -4.20, abs=0.03
    )


def test_authors_evaluation_is_an_unbiased_version_of_the_dense_one() -> None:
    rng = np.random.default_rng(11)
    scores = [
        tc.evaluate_authors(math.pi / 4, 0.0, tc.draw_eval_contexts(seed), rng)
        for seed in range(300)
    ]
    assert float(np.mean(scores)) == pytest.approx(tc.evaluate_dense(math.pi / 4, 0.0), abs=0.15)


@pytest.fixture(scope="module")
def best_linear_policy() -> tuple[float, float, float]:
    """Coarse grid over (a, A), then Nelder-Mead; returns (a_rad, A_rad_per_unit, reward)."""
    grid = [
        (tc.evaluate_dense(a, A, n_grid=81, n_nodes=11), a, A)
        for a in np.linspace(0.0, 1.7, 18)
        for A in np.linspace(-0.12, 0.12, 13)
    ]
    _, a0, A0 = max(grid)
    res = minimize(
        lambda p: -tc.evaluate_dense(float(p[0]), float(p[1]), n_grid=201),
        x0=[a0, A0],
        method="Nelder-Mead",
        options={"xatol": 1e-4, "fatol": 1e-4},
    )
    a, A = float(res.x[0]), float(res.x[1])
    return a, A, tc.evaluate_dense(a, A)


def test_best_linear_policy_reaches_the_notes_figure(
    best_linear_policy: tuple[float, float, float],
) -> None:
    _, _, r = best_linear_policy
    assert r >= -0.41 - 0.03


# --- 6. schedule ---------------------------------------------------------------------------


def test_schedule_numbers() -> None:
    sch = tc.ToyCannonSchedule()
    assert (sch.n_initial_trials, sch.n_updates, sch.per_update, sch.n_eval, sch.n_seeds) == (
        40,
        30,
        5,
        30,
        15,
    )
    assert sch.n_evaluations == 40 + 30 * 5 == 190
    assert (sch.initial_context_low, sch.initial_context_high) == (2.0, 10.0)
    assert (sch.eval_context_low, sch.eval_context_high) == (2.0, 10.0)
    assert (sch.update_context_mean, sch.update_context_var) == (5.0, 1.5)


def test_schedule_contexts() -> None:
    sch = tc.ToyCannonSchedule()
    rng = np.random.default_rng(0)
    initial = sch.initial_contexts(rng)
    assert initial.shape == (40,)
    assert np.all((initial >= 2.0) & (initial <= 10.0))
    updates = np.concatenate([sch.update_contexts(rng) for _ in range(4000)])
    assert sch.update_contexts(rng).shape == (5,)
    # 20 000 draws: the sample variance has std 1.5·√(2/20000) = 0.015, the mean 1.22/141
    assert float(updates.var(ddof=1)) == pytest.approx(1.5, abs=0.06)
    assert float(updates.mean()) == pytest.approx(5.0, abs=0.035)
    assert np.any(updates < 2.0)  # not clipped: P(s < 2) = Φ(−3/√1.5) ≈ 0.7 %


def test_eval_contexts_are_fixed_by_the_seed() -> None:
    c0 = tc.draw_eval_contexts(0)
    assert c0.shape == (30,)
    assert np.all((c0 >= 2.0) & (c0 <= 10.0))
    np.testing.assert_array_equal(c0, tc.draw_eval_contexts(0))
    np.testing.assert_array_equal(c0, tc.ToyCannonSchedule().eval_contexts(0))
    assert not np.array_equal(c0, tc.draw_eval_contexts(1))


def test_evaluate_authors_is_one_noisy_shot_of_the_mean_per_context() -> None:
    contexts = tc.draw_eval_contexts(0)
    a, A = 0.3, 0.02
    got = tc.evaluate_authors(a, A, contexts, np.random.default_rng(5))
    noise = np.random.default_rng(5).normal(0.0, DEG, size=30)
    by_loop = [
        float(tc.reward_deterministic(a + A * s, e, s))
        for s, e in zip(contexts, noise, strict=True)
    ]
    assert got == pytest.approx(float(np.mean(by_loop)), abs=1e-12)


def test_policy_sampling() -> None:
    rng = np.random.default_rng(2)
    s = np.full(20_000, 4.0)
    omega = tc.sample_policy_angle(0.5, 0.1, 0.2, s, rng)
    assert float(omega.mean()) == pytest.approx(0.5 + 0.1 * 4.0, abs=0.01)  # 4σ/√n = 0.0057
    assert float(omega.std()) == pytest.approx(0.2, abs=0.006)


# --- 7. vectorised = scalar ------------------------------------------------------------------


def test_vectorised_and_scalar_agree() -> None:
    rng = np.random.default_rng(3)
    omega = rng.uniform(0.0, 1.7, 25)
    s = rng.uniform(1.0, 11.0, 25)
    noise = rng.normal(0.0, DEG, 25)
    vec = tc.reward_deterministic(omega, noise, s)
    assert vec.shape == (25,)
    scalar = [
        float(tc.reward_deterministic(o, e, c)) for o, e, c in zip(omega, noise, s, strict=True)
    ]
    np.testing.assert_array_equal(vec, scalar)
    exp_vec = tc.expected_reward(omega, s)
    assert exp_vec.shape == (25,)
    np.testing.assert_allclose(
        exp_vec,
        [float(tc.expected_reward(o, c)) for o, c in zip(omega, s, strict=True)],
        rtol=1e-12,
    )
    noisy_vec = tc.reward(omega, s, np.random.default_rng(9))
    gen = np.random.default_rng(9)
    noisy_scalar = [float(tc.reward(o, c, gen)) for o, c in zip(omega, s, strict=True)]
    np.testing.assert_array_equal(noisy_vec, noisy_scalar)
