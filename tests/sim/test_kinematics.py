"""What the controller and the trial start from: the Jacobian convention, the stored home
configuration and the stored settled grasp.

It pins down the convention the controller relies on: calculateJacobian's local position is
taken in the link's URDF frame (measured; not in its centre-of-mass frame).
"""

import numpy as np

from sim import control, world
from sim.calibration import hold_still
from sim.trial import G_BOTTLE_N, P_MIN_COUNTS, TrialConfig


def test_linear_jacobian_matches_finite_differences_at_the_tool_point() -> None:
    with world.fresh_world() as w:
        client = w.client
        q0 = np.array([s[0] for s in client.getJointStates(w.robot, w.movable_joints)])
        zeros = [0.0] * w.n_movable
        point = world.BOTTLE_POS_HAND

        def tool(q: np.ndarray) -> np.ndarray:
            for j, v in zip(w.movable_joints, q, strict=True):
                client.resetJointState(w.robot, j, float(v))
            pos, rot = world.palm_pose(client, w.robot, w.palm_link)
            return pos + rot @ point

        h = 1e-3  # link poses come back in single precision: smaller steps only add noise
        numeric = np.zeros((3, 7))
        for i in range(7):
            step = np.zeros(w.n_movable)
            step[i] = h
            numeric[:, i] = (tool(q0 + step) - tool(q0 - step)) / (2 * h)
        tool(q0)
        jac_t, _ = client.calculateJacobian(
            w.robot, w.palm_link, point.tolist(), q0.tolist(), zeros, zeros
        )
        analytic = np.array(jac_t)[:, :7]
        # Central differences are exact to O(h²) ≈ 1e-6 here; allow for float32 poses.
        assert np.max(np.abs(analytic - numeric)) < 2e-4
        com = np.array(client.getDynamicsInfo(w.robot, w.palm_link)[3])
        jac_com, _ = client.calculateJacobian(
            w.robot, w.palm_link, (point - com).tolist(), q0.tolist(), zeros, zeros
        )
        assert np.max(np.abs(np.array(jac_com)[:, :7] - numeric)) > 1e-2


def test_stored_home_configuration_is_the_ik_solution_and_reaches_the_handover_pose() -> None:
    with world.fresh_world() as w:
        client = w.client
        solved = world.home_configuration_by_ik(
            client, w.robot, w.palm_link, w.arm_joints, w.movable_joints
        )
        np.testing.assert_allclose(solved, world.HOME_Q_RAD, atol=1e-6)
        for j, q in zip(w.arm_joints, world.HOME_Q_RAD, strict=True):
            client.resetJointState(w.robot, j, float(q))
        pos, rot = world.palm_pose(client, w.robot, w.palm_link)
        bottle = pos + rot @ world.BOTTLE_POS_HAND
        assert np.linalg.norm(bottle - world.BOTTLE_HOME_POS_WORLD) < 0.01
        np.testing.assert_allclose(rot, world.R_WORLD_HAND, atol=0.02)


def test_stored_grasp_is_where_fingers_closing_from_open_come_to_rest() -> None:
    p_hold = control.finger_command_counts(
        0.0, TrialConfig().pre_context_slope_counts_per_n, P_MIN_COUNTS, G_BOTTLE_N
    )
    with world.fresh_world() as w:
        q = hold_still(w, p_hold, 240)
    np.testing.assert_allclose(q, world.FINGER_GRASP_Q_RAD, atol=0.01)
