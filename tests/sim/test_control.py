import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from sim import control
from sim.params import ControllerParams


def test_finger_law_is_the_papers_line_clipped_to_the_count_range() -> None:
    g, m, p_min = 15.2, 2.75, 95.0
    assert control.finger_command_counts(0.0, m, p_min, g) == pytest.approx(g * m + p_min)
    assert control.finger_command_counts(g, m, p_min, g) == pytest.approx(p_min)
    assert control.finger_command_counts(10.0, m, p_min, g) == pytest.approx((g - 10.0) * m + p_min)
    assert control.finger_command_counts(500.0, m, p_min, g) == 0.0
    assert control.finger_command_counts(-500.0, m, p_min, g) == 255.0


def test_finger_targets_span_open_to_closed_and_caps_follow_the_spring() -> None:
    q = np.zeros(9)
    open_t, _ = control.finger_motor_targets(0.0, q)
    closed_t, caps = control.finger_motor_targets(255.0, q)
    np.testing.assert_allclose(open_t, control.FINGER_OPEN_RAD)
    np.testing.assert_allclose(closed_t, control.FINGER_CLOSED_RAD)
    assert np.all(caps <= control.FINGER_TORQUE_LIMIT_NM + 1e-12)
    _, caps_at_target = control.finger_motor_targets(255.0, control.FINGER_CLOSED_RAD)
    np.testing.assert_allclose(caps_at_target, control.FINGER_HOLDING_TORQUE_NM)


def _random_spd(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    a = rng.normal(size=(n, n))
    return scale * (a @ a.T + n * np.eye(n))


@pytest.mark.parametrize("seed", range(5))
def test_critical_damping_gives_repeated_real_closed_loop_poles(seed: int) -> None:
    """Λ ẍ + D ẋ + P x = 0 with D from critical_damping: every mode is critically damped.

    In the modal coordinates the state matrix has eigenvalues −ω_i, each twice, so all
    poles are real: no oscillation.
    """
    rng = np.random.default_rng(seed)
    lam = _random_spd(rng, 6, 0.5)
    p = np.diag(rng.uniform(50, 800, size=6))
    d = control.critical_damping(lam, p)
    np.testing.assert_allclose(d, d.T, atol=1e-9)
    lam_inv = np.linalg.inv(lam)
    a = np.block([[np.zeros((6, 6)), np.eye(6)], [-lam_inv @ p, -lam_inv @ d]])
    poles = np.linalg.eigvals(a)
    assert np.all(poles.real < 0)
    assert np.max(np.abs(poles.imag)) < 1e-3 * np.max(np.abs(poles.real))
    # A double pole per mode at −ω_i, ω_i² the eigenvalues of Λ⁻¹P.
    omega = np.sqrt(np.linalg.eigvals(lam_inv @ p).real)
    np.testing.assert_allclose(np.sort(-poles.real), np.sort(np.repeat(omega, 2)), rtol=1e-3)
    assert np.linalg.norm((expm(a * 5.0) @ np.ones(12))[:6]) < 1e-2


@pytest.mark.parametrize("seed", range(10))
def test_orientation_error_matches_scipy_rotation_vector(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r_ref = Rotation.random(random_state=rng.integers(1 << 30))
    r_now = Rotation.random(random_state=rng.integers(1 << 30))
    expected = (r_ref * r_now.inv()).as_rotvec()
    got = control.orientation_error(r_ref.as_quat(), r_now.as_quat())
    np.testing.assert_allclose(got, expected, atol=1e-9)
    # Sign of the quaternion does not matter.
    got_neg = control.orientation_error(-r_ref.as_quat(), r_now.as_quat())
    np.testing.assert_allclose(got_neg, expected, atol=1e-9)


def test_stiffness_matrix_order() -> None:
    params = ControllerParams.initial_mean()
    np.testing.assert_array_equal(
        np.diag(control.stiffness_matrix(params)), [275, 450, 275, 2.75, 2.75, 2.75]
    )


def _generator(d_min: float, d_max: float) -> control.TrajectoryGenerator:
    return control.TrajectoryGenerator(
        home_world=np.zeros(3), grip_offset_world=np.zeros(3), d_min_m=d_min, d_max_m=d_max
    )


def test_generator_follows_only_inside_the_window_at_constant_speed() -> None:
    dt = 1 / 240
    gen = _generator(0.2, 0.55)
    far = np.array([0.9, 0.0, 0.0])
    for _ in range(100):
        gen.update(far, gen.ref_world, returning=False, dt_s=dt)
    np.testing.assert_array_equal(gen.ref_world, np.zeros(3))  # hand beyond d_max
    inside = np.array([0.4, 0.0, 0.0])
    gen.update(inside, np.zeros(3), returning=False, dt_s=dt)
    assert np.linalg.norm(gen.ref_world) == pytest.approx(control.REFERENCE_SPEED_M_PER_S * dt)
    assert gen.following
    near = np.array([0.1, 0.0, 0.0]) + gen.ref_world
    before = gen.ref_world.copy()
    gen.update(near, gen.ref_world, returning=False, dt_s=dt)  # closer than d_min
    np.testing.assert_array_equal(gen.ref_world, before)


def test_generator_stays_in_reach_and_returns_home() -> None:
    dt = 1 / 240
    gen = _generator(0.0, math.inf)
    for _ in range(2000):
        gen.update(np.array([5.0, 5.0, 5.0]), gen.ref_world, returning=False, dt_s=dt)
    assert np.linalg.norm(gen.ref_world) <= control.MAX_REACH_M + 1e-9
    assert abs(gen.ref_world[2]) <= control.MAX_LIFT_M + 1e-9
    for _ in range(2000):
        gen.update(None, gen.ref_world, returning=True, dt_s=dt)
    np.testing.assert_allclose(gen.ref_world, np.zeros(3), atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_task_model_is_the_operational_space_model(seed: int) -> None:
    """Λ = (J M⁻¹ Jᵀ)⁻¹, D = critical_damping(Λ, P), dynamically consistent null space."""
    rng = np.random.default_rng(seed)
    jac = rng.normal(size=(6, 7))
    mass = _random_spd(rng, 7, 0.2)
    stiffness = np.diag(rng.uniform(0.5, 800, size=6))
    model = control.task_model(jac, mass, stiffness)
    lam = np.linalg.inv(jac @ np.linalg.inv(mass) @ jac.T + 1e-6 * np.eye(6))
    np.testing.assert_allclose(model.task_inertia, lam, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        model.damping, control.critical_damping(lam, stiffness), rtol=1e-6, atol=1e-8
    )
    # Null-space torques produce no task-space acceleration: J M⁻¹ N τ = 0 for any τ.
    tau = rng.normal(size=7)
    accel = jac @ np.linalg.solve(mass, model.nullspace @ tau)
    unprojected = jac @ np.linalg.solve(mass, tau)
    assert np.linalg.norm(accel) < 1e-4 * np.linalg.norm(unprojected)  # up to the 1e-6 ridge
