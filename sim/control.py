"""The paper's controller: trajectory generator, operational-space impedance, finger law.

Kupcsik, Hsu, Lee (ISRR 2015, arXiv 1603.06390), section "Robot controller":
- a linear reference that follows the tracked hand at constant speed while the hand is
  between d_min and d_max;
- Cartesian compliance F = M Δẍ + D Δẋ + P Δx with M the robot's inertia at the current state
  and D critically damped, P learned (3 translational values, 1 rotational);
- fingers position controlled, p_finger = (G_bottle − F_human)·m + p_min.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim import assets
from sim.params import ControllerParams

Vec = npt.NDArray[np.float64]

FINGER_COUNTS_MAX = 255.0
REFERENCE_SPEED_M_PER_S = 0.30
MAX_REACH_M = 0.30  # the reference never leaves this ball around the home position
MAX_LIFT_M = 0.12  # nor this band in height
NULLSPACE_STIFFNESS_NM_PER_RAD = 8.0
FINGER_SPRING_NM_PER_RAD = np.array([3.0, 2.0, 1.0] * len(assets.FINGERS))
FINGER_TORQUE_LIMIT_NM = np.array([3.0, 2.0, 1.0] * len(assets.FINGERS))
FINGER_HOLDING_TORQUE_NM = 0.05
FINGER_CLOSED_RAD = np.array([p.closed_rad for p in assets.PHALANGES] * len(assets.FINGERS))
FINGER_OPEN_RAD = np.array([p.open_rad for p in assets.PHALANGES] * len(assets.FINGERS))


def finger_command_counts(
    f_human_n: float, slope_counts_per_n: float, p_min_counts: float, g_bottle_n: float
) -> float:
    """The paper's finger law p = (G_bottle − F_human)·m + p_min, clipped to [0, 255].

    Counts run from 0 (open) to 255 (closed); F_human is the magnitude of the measured
    human force in newtons, m the slope in counts per newton.
    """
    p = (g_bottle_n - f_human_n) * slope_counts_per_n + p_min_counts
    return min(FINGER_COUNTS_MAX, max(0.0, float(p)))


def finger_motor_targets(p_counts: float, q_fingers_rad: Vec) -> tuple[Vec, Vec]:
    """Joint targets (9,) and force caps (9,) that make the finger a torque-limited spring.

    Each phalanx joint is driven to q_t = q_open + (q_closed − q_open)·p/255 by PyBullet's
    (implicit, stable) position motor whose torque cap is k·|q_t − q|, clipped to
    [holding, limit]: a blocked finger squeezes in proportion to how far its command lies
    inside the object, as the real gripper's position control with a force limit does.
    (An explicit spring torque on the 50-120 g phalanges diverges at 240 Hz.)
    """
    q_target = FINGER_OPEN_RAD + (FINGER_CLOSED_RAD - FINGER_OPEN_RAD) * (
        p_counts / FINGER_COUNTS_MAX
    )
    caps = np.minimum(
        np.maximum(
            FINGER_SPRING_NM_PER_RAD * np.abs(q_target - q_fingers_rad), FINGER_HOLDING_TORQUE_NM
        ),
        FINGER_TORQUE_LIMIT_NM,
    )
    return q_target, caps


FINGER_CAP_SMOOTHING = 0.2  # per step: a low-pass with a time constant of about 19 ms


class FingerDrive:
    """Finger motor commands: a torque-limited spring that squeezes.

    The caps follow low-passed joint angles. With caps from the raw angles, the caps and
    the angles chase each other at 120 Hz and the grasp's contact forces chatter by
    ±1.4 N; low-passing the angles that set the caps (q_s ← q_s + 0.2 (q − q_s) each step)
    removes it without PyBullet's friction anchors, which cost a third of every physics step.
    Fingers a pull cannot push open add sim/finger_lock.py's stops to this drive.
    """

    def __init__(self) -> None:
        self.q_smooth_rad: Vec | None = None

    def command(self, p_counts: float, q_fingers_rad: Vec) -> tuple[Vec, Vec]:
        """Joint targets (9,) and force caps (9,) for finger command p (counts)."""
        if self.q_smooth_rad is None:
            self.q_smooth_rad = q_fingers_rad.copy()
        else:
            self.q_smooth_rad += FINGER_CAP_SMOOTHING * (q_fingers_rad - self.q_smooth_rad)
        return finger_motor_targets(p_counts, self.q_smooth_rad)


# The authors' robot low-passes its finger command once a control cycle, p ← 0.9 p + 0.1 p_law
# (their Java test code, docs/sources.md); their cycle taken as 10 ms (ours: the code does
# not say), a time constant of −10 ms / ln 0.9 ≈ 95 ms.
AUTHORS_FILTER_KEEP = 0.9
AUTHORS_CYCLE_S = 0.01


class FingerCommandFilter:
    """The authors' low-pass of the finger command, stepped at the physics rate.

    p_k = κ p_{k−1} + (1 − κ) p_law,k with κ = 0.9^(dt/0.01): the same decay per second as
    theirs, 0.9 every 10 ms. The first input sets p.
    """

    def __init__(self, dt_s: float) -> None:
        self.keep = AUTHORS_FILTER_KEEP ** (dt_s / AUTHORS_CYCLE_S)
        self.p_counts: float | None = None

    def update(self, p_law_counts: float) -> float:
        """Feed the finger law's p (counts); return the filtered command (counts)."""
        if self.p_counts is None:
            self.p_counts = p_law_counts
        else:
            self.p_counts = self.keep * self.p_counts + (1.0 - self.keep) * p_law_counts
        return self.p_counts


@dataclass
class TrajectoryGenerator:
    """Linear reference x_ref(t) (3,) for the bottle's centre, in the world frame.

    While the tracked hand is between d_min and d_max from the bottle, x_ref moves towards
    the point that brings the bottle's grip point onto the hand, at constant speed v_ref;
    otherwise it stays. It never leaves the reachable region around the home position.
    After the handover it returns home at the same speed.
    """

    home_world: Vec
    grip_offset_world: Vec  # from the bottle's centre to where the person grasps it
    d_min_m: float
    d_max_m: float
    speed_m_per_s: float = REFERENCE_SPEED_M_PER_S

    def __post_init__(self) -> None:
        self.ref_world = self.home_world.copy()
        self.vel_world = np.zeros(3)
        self.following = False

    def update(
        self, hand_tracked_world: Vec | None, bottle_world: Vec, returning: bool, dt_s: float
    ) -> Vec:
        """Advance by dt_s and return x_ref (3,). `hand_tracked_world` is None when lost."""
        goal: Vec | None = None
        self.following = False
        if returning:
            goal = self.home_world
        elif hand_tracked_world is not None:
            distance = math.hypot(*(hand_tracked_world - bottle_world - self.grip_offset_world))
            if self.d_min_m < distance < self.d_max_m:
                goal = self._clamp(hand_tracked_world - self.grip_offset_world)
                self.following = True
        if goal is None:
            self.vel_world = np.zeros(3)
            return self.ref_world
        delta = goal - self.ref_world
        dist = math.hypot(*delta)
        step = min(dist, self.speed_m_per_s * dt_s)
        if dist < 1e-9:
            self.vel_world = np.zeros(3)
            return self.ref_world
        self.vel_world = delta / dist * (step / dt_s)
        self.ref_world = self.ref_world + delta / dist * step
        return self.ref_world

    def _clamp(self, target_world: Vec) -> Vec:
        offset = target_world - self.home_world
        offset[2] = float(np.clip(offset[2], -MAX_LIFT_M, MAX_LIFT_M))
        norm = math.hypot(*offset)
        if norm > MAX_REACH_M:
            offset *= MAX_REACH_M / norm
        return self.home_world + offset


def stiffness_matrix(params: ControllerParams) -> Vec:
    """P (6, 6) = diag(P_x, P_y, P_z, P_rot, P_rot, P_rot) in the world frame."""
    return np.diag(
        [
            params.trans_stiffness_x_n_per_m,
            params.trans_stiffness_y_n_per_m,
            params.trans_stiffness_z_n_per_m,
            params.rot_stiffness_nm_per_rad,
            params.rot_stiffness_nm_per_rad,
            params.rot_stiffness_nm_per_rad,
        ]
    )


def _sym_sqrt(a: Vec) -> tuple[Vec, Vec]:
    """(a^{1/2}, a^{-1/2}) of a symmetric positive-definite matrix."""
    w, v = np.linalg.eigh(a)
    w = np.maximum(w, 1e-12)
    return (v * np.sqrt(w)) @ v.T, (v / np.sqrt(w)) @ v.T


def critical_damping(task_inertia: Vec, stiffness: Vec) -> Vec:
    """D (6, 6) that critically damps m ẍ + D ẋ + P x = 0 with matrix mass Λ.

    D = 2 Λ^{1/2} (Λ^{-1/2} P Λ^{-1/2})^{1/2} Λ^{1/2}: in the coordinates y = Λ^{1/2} x the
    system decouples into modes ÿ + 2ω ẏ + ω² y = 0.
    """
    return _critical_damping_from_roots(*_sym_sqrt(task_inertia), stiffness)


def _critical_damping_from_roots(lam_half: Vec, lam_inv_half: Vec, stiffness: Vec) -> Vec:
    """critical_damping given Λ^{1/2} and Λ^{-1/2} already."""
    omega, _ = _sym_sqrt(lam_inv_half @ stiffness @ lam_inv_half)
    return 2.0 * lam_half @ omega @ lam_half


def orientation_error(q_ref_xyzw: Sequence[float] | Vec, q_now_xyzw: Sequence[float] | Vec) -> Vec:
    """Rotation vector (3,) of q_ref ⊗ q_now⁻¹ (world frame, rad), shortest way round.

    Quaternions in PyBullet's (x, y, z, w) order. The error quaternion's vector part v and
    scalar w give the rotation vector 2·atan2(‖v‖, w)·v/‖v‖.
    """
    x1, y1, z1, w1 = q_ref_xyzw
    x2, y2, z2, w2 = -q_now_xyzw[0], -q_now_xyzw[1], -q_now_xyzw[2], q_now_xyzw[3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    v = np.array(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    if w < 0.0:
        v, w = -v, -w
    norm = math.sqrt(float(v @ v))
    if norm < 1e-12:
        return 2.0 * v
    return v * (2.0 * math.atan2(norm, w) / norm)


@dataclass(frozen=True)
class TaskModel:
    """The arm's dynamics seen at the bottle's centre, for one state.

    jacobian (6, 7) (linear rows first), task_inertia Λ = (J M⁻¹ Jᵀ)⁻¹ (6, 6),
    damping D = critical_damping(Λ, P) (6, 6), null-space projector N = I − Jᵀ J̄ᵀ (7, 7)
    with the dynamically consistent inverse J̄ = M⁻¹ Jᵀ Λ, and the null-space joint
    damping d_n = 2 √(k_n M_ii) (7,).
    """

    jacobian: Vec
    task_inertia: Vec
    damping: Vec
    nullspace: Vec
    null_damping: Vec


def task_model(jacobian: Vec, mass_matrix: Vec, stiffness: Vec) -> TaskModel:
    """Build the :class:`TaskModel` for jacobian (6, 7), mass matrix (7, 7), stiffness (6, 6)."""
    m_inv_jt = np.linalg.solve(mass_matrix, jacobian.T)  # M⁻¹ Jᵀ (7, 6)
    inverse_inertia = jacobian @ m_inv_jt + 1e-6 * np.eye(6)  # Λ⁻¹ = J M⁻¹ Jᵀ
    # One eigendecomposition of Λ⁻¹ = V diag(w) Vᵀ gives Λ, Λ^{1/2} and Λ^{-1/2}; the damping
    # is then critical_damping(Λ, P) without inverting anything twice.
    w, v = np.linalg.eigh(0.5 * (inverse_inertia + inverse_inertia.T))
    w = np.maximum(w, 1e-12)
    task_inertia = (v / w) @ v.T
    lam_half = (v / np.sqrt(w)) @ v.T
    lam_inv_half = (v * np.sqrt(w)) @ v.T
    j_bar = m_inv_jt @ task_inertia
    return TaskModel(
        jacobian=jacobian,
        task_inertia=task_inertia,
        damping=_critical_damping_from_roots(lam_half, lam_inv_half, stiffness),
        nullspace=np.eye(mass_matrix.shape[0]) - jacobian.T @ j_bar.T,
        null_damping=2.0 * np.sqrt(NULLSPACE_STIFFNESS_NM_PER_RAD * np.diag(mass_matrix)),
    )


def impedance_torques(
    model: TaskModel,
    *,
    qd_rad_per_s: Vec,
    q_rad: Vec,
    q_home_rad: Vec,
    pos_error_m: Vec,
    rot_error_rad: Vec,
    vel_ref_m_per_s: Vec,
    stiffness: Vec,
) -> tuple[Vec, Vec]:
    """Arm torques (7,) of the operational-space impedance, and the task wrench (6,).

    F = P e + D (ẋ_ref − ẋ) with ẋ = J q̇;  τ = Jᵀ F + N (k_n (q_home − q) − d_n q̇): the null
    space keeps the elbow where it started. Gravity, Coriolis and payload terms are added by
    the caller.
    """
    jac = model.jacobian
    error = np.concatenate([pos_error_m, rot_error_rad])
    xd_ref = np.concatenate([vel_ref_m_per_s, np.zeros(3)])
    wrench = stiffness @ error + model.damping @ (xd_ref - jac @ qd_rad_per_s)
    posture = (
        NULLSPACE_STIFFNESS_NM_PER_RAD * (q_home_rad - q_rad) - model.null_damping * qd_rad_per_s
    )
    return jac.T @ wrench + model.nullspace @ posture, wrench
