"""The robot's commands during a trial: finger motor targets and arm torques, each step.

One job: turn the step's sensor readings into PyBullet motor commands with the paper's
controller (sim/control.py). Fingers: the finger law p (counts) from F_human (N), sent as
position targets (rad) with force caps (N·m). Arm: the trajectory generator's reference
x_ref (3,) m in the world frame for the controlled point (the bottle's centre), the
operational-space impedance, gravity and Coriolis by inverse dynamics, and the payload's
weight (N) along Jᵀ's z row; torques (N·m) on the 7 arm joints.

The control law runs every physics step; its model terms (J, M, Λ, D, null space) are
refreshed every MODEL_EVERY_STEPS steps (30 Hz), as robot controllers update their
dynamics model slower than the servo loop. Errors and velocities are always current.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pybullet
from pybullet_utils.bullet_client import BulletClient

from sim import control, world
from sim.finger_lock import FingerLock
from sim.params import ControllerParams
from sim.trial_sensors import G_BOTTLE_N, RobotReading

Vec = npt.NDArray[np.float64]

MODEL_EVERY_STEPS = 8
PAYLOAD_FADE_S = 0.1


class Controller:
    """The controller's state across steps: ω in force, the dynamics model, the payload."""

    def __init__(
        self,
        w: world.World,
        *,
        initial: ControllerParams,
        bottle_home_world: Vec,
        grip_offset_world: Vec,
        slope_counts_per_n: float,
        p_min_counts: float,
        finger_gear: bool,
    ) -> None:
        """`initial` sets the stiffness until ω is known; the fingers hold with `slope`."""
        self.zeros = [0.0] * w.n_movable
        self.arm_cols = list(range(len(w.arm_joints)))
        self.finger_cols = [w.movable_joints.index(j) for j in w.finger_joints]
        self.q_ref = np.array(world.quat_xyzw_from_matrix(world.R_WORLD_HAND))
        # The controlled point: the bottle's centre in the hand frame. Nominal until the
        # grasp has settled, then identified once from where the bottle actually sits (as a
        # robot identifies its load), so the payload's weight makes no torque the wrist must
        # resist. (calculateJacobian's local position is measured here to be in the URDF
        # link frame: a test checks the Jacobian against finite differences.)
        self.bottle_in_hand = world.BOTTLE_POS_HAND.copy()
        self.stiffness = control.stiffness_matrix(initial)
        self.generator = control.TrajectoryGenerator(
            home_world=bottle_home_world.copy(),
            grip_offset_world=grip_offset_world,
            d_min_m=math.inf,
            d_max_m=-math.inf,
        )  # inactive until ω is known
        self.slope_counts_per_n = slope_counts_per_n
        self.p_min_counts = p_min_counts
        self.payload_up_n = G_BOTTLE_N
        self.p_cmd_counts = control.finger_command_counts(
            0.0, slope_counts_per_n, p_min_counts, G_BOTTLE_N
        )
        self.model: control.TaskModel | None = None
        self.model_stiffness = self.stiffness
        self.fingers = control.FingerDrive()
        self.lock = FingerLock(w.client, w.robot, w.finger_joints) if finger_gear else None
        # The authors' low-pass of the command comes with their fingers.
        self.command_filter = (
            control.FingerCommandFilter(world.TIME_STEP_S) if finger_gear else None
        )

    def adopt(self, params: ControllerParams) -> None:
        """Act with ω from now on: stiffness, finger slope and the tracking band."""
        self.stiffness = control.stiffness_matrix(params)
        self.slope_counts_per_n = params.finger_slope_counts_per_n
        self.generator.d_min_m = params.track_min_distance_m
        self.generator.d_max_m = params.track_max_distance_m

    def controlled_point(self, reading: RobotReading, *, identify: bool) -> Vec:
        """The bottle's centre (3,) m in the world by the hand's model of its load.

        With `identify` (once, when the grasp has settled), the load is first identified
        from where the bottle sits, and the reference restarts from there.
        """
        pos_palm = reading.palm_pos_world
        r_palm = reading.r_world_palm
        if identify:
            self.bottle_in_hand = r_palm.T @ (reading.bottle_pos_world - pos_palm)
            self.model = None
        tool = pos_palm + r_palm @ self.bottle_in_hand
        if identify:
            self.generator.home_world = tool.copy()
            self.generator.ref_world = tool.copy()
        return tool

    def fade_payload(self, dt_s: float) -> None:
        """The configured payload: the bottle's weight while the fingers hold it, fading
        out once the finger law opens below p_min (the robot knows it let go)."""
        holding = self.p_cmd_counts >= self.p_min_counts
        self.payload_up_n += (dt_s / PAYLOAD_FADE_S) * (
            (G_BOTTLE_N if holding else 0.0) - self.payload_up_n
        )

    def command_fingers(
        self, client: BulletClient, w: world.World, f_human_n: float, reading: RobotReading
    ) -> tuple[float, Vec]:
        """Send the finger law's command for F_human (N); return p (counts) and q_fingers (9,).

        With the fingers a pull cannot open (sim/finger_lock.py) p is the authors'
        low-passed command, and the lock's stops follow the drive.
        """
        p_cmd = control.finger_command_counts(
            f_human_n, self.slope_counts_per_n, self.p_min_counts, G_BOTTLE_N
        )
        if self.command_filter is not None:
            p_cmd = self.command_filter.update(p_cmd)
        self.p_cmd_counts = p_cmd
        q_fingers = reading.q_rad[self.finger_cols]
        q_target, caps = self.fingers.command(p_cmd, q_fingers)
        if self.lock is not None:
            self.lock.update(q_target, q_fingers)
        client.setJointMotorControlArray(
            w.robot,
            w.finger_joints,
            pybullet.POSITION_CONTROL,
            targetPositions=q_target.tolist(),
            forces=caps.tolist(),
        )
        return p_cmd, q_fingers

    def command_arm(
        self,
        client: BulletClient,
        w: world.World,
        *,
        step: int,
        reading: RobotReading,
        tool_world: Vec,
        tracked_world: Vec | None,
        returning: bool,
        dt_s: float,
    ) -> Vec:
        """Send the arm's torques for physics step `step`; return x_ref (3,) m.

        `tracked_world` is the tracked hand (3,) m, None when there is none to follow.
        """
        zeros = self.zeros
        arm_cols = self.arm_cols
        q = reading.q_rad
        qd = reading.qd_rad_per_s
        stiffness = self.stiffness
        x_ref = self.generator.update(tracked_world, tool_world, returning=returning, dt_s=dt_s)
        q_list = q.tolist()
        model = self.model
        if model is None or step % MODEL_EVERY_STEPS == 0 or stiffness is not self.model_stiffness:
            jac_t, jac_r = client.calculateJacobian(
                w.robot, w.palm_link, self.bottle_in_hand.tolist(), q_list, zeros, zeros
            )
            jac = np.vstack([np.array(jac_t)[:, arm_cols], np.array(jac_r)[:, arm_cols]])
            mass = np.array(client.calculateMassMatrix(w.robot, q_list))[np.ix_(arm_cols, arm_cols)]
            model = control.task_model(jac, mass, stiffness)
            self.model = model
            self.model_stiffness = stiffness
        jac = model.jacobian
        bias = np.array(client.calculateInverseDynamics(w.robot, q_list, qd.tolist(), zeros))
        tau, _ = control.impedance_torques(
            model,
            qd_rad_per_s=qd[arm_cols],
            q_rad=q[arm_cols],
            q_home_rad=w.home_q_rad,
            pos_error_m=x_ref - tool_world,
            rot_error_rad=control.orientation_error(self.q_ref, reading.palm_quat_xyzw),
            vel_ref_m_per_s=self.generator.vel_world,
            stiffness=stiffness,
        )
        tau += bias[arm_cols] + jac[2] * self.payload_up_n  # Jᵀ (0, 0, payload): the z row
        client.setJointMotorControlArray(
            w.robot, w.arm_joints, pybullet.TORQUE_CONTROL, forces=tau.tolist()
        )
        return x_ref
