"""The closed loop under eq. 3 realises the mass-spring-damper of eq. 4."""

import mujoco
import numpy as np
import pinocchio as pin

from vicmpc.common.dynamics import PoseReference, TaskDynamics
from vicmpc.common.impedance import NullSpacePosture, control_torque
from vicmpc.common.plant import MujocoPlant
from vicmpc.common.robot import FR3_HOME

K = np.diag([300.0, 200.0, 400.0, 30.0, 20.0, 25.0])
D = np.diag([20.0, 15.0, 25.0, 1.0, 0.8, 1.0])


def _closed_loop(fr3, wrench=None, seconds=0.4):
    """Run eq. 3 with constant K, D on the ideal emulator; returns per-tick quantities, where
    x̃̈ comes from MuJoCo's own acceleration (J q̈ + J̇ q̇ − ẍ_ref)."""
    wrench = np.zeros(6) if wrench is None else wrench
    dyn = TaskDynamics(fr3)
    p0, R0 = dyn.pose(FR3_HOME)
    q_start = FR3_HOME + np.array([0.1, -0.1, 0.05, 0.1, -0.1, 0.1, 0.2])
    plant = MujocoPlant(fr3, q_start, qd0=np.full(7, 0.2), friction=False)
    posture = NullSpacePosture(q_nominal=FR3_HOME)
    rows = []
    for k in range(int(seconds / fr3.dt)):
        t = k * fr3.dt
        ref = PoseReference(
            position=p0 + np.array([0.05 * np.sin(3 * t), 0, 0]),
            velocity=np.array([0.15 * np.cos(3 * t), 0, 0]),
            acceleration=np.array([-0.45 * np.sin(3 * t), 0, 0]),
            rotation=R0,
        )
        s = plant.state()
        task = dyn.evaluate(s.q, s.qd, ref)
        tau = control_torque(task, s.q, s.qd, K, D, dyn.reference_acceleration(ref), posture)
        plant.set_wrench(wrench)
        # the acceleration MuJoCo computes for this torque and this wrench
        plant.data.ctrl[:] = tau
        jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
        mujoco.mj_kinematics(plant.model, plant.data)
        mujoco.mj_comPos(plant.model, plant.data)
        mujoco.mj_jacSite(plant.model, plant.data, jp, jr, plant.model.site("ee").id)
        plant.data.qfrc_applied[:] = np.vstack([jp, jr]).T @ wrench
        mujoco.mj_forward(plant.model, plant.data)
        qdd = plant.data.qacc.copy()
        xdd_err = task.J @ qdd + task.Jdot_qd - dyn.reference_acceleration(ref)
        rows.append((task, xdd_err, dyn.wrench_to_task(task, wrench)))
        plant.step(tau)
    return rows


def _residual_ratio(rows):
    worst = 0.0
    for task, xdd_err, F in rows:
        inertial = task.Lambda @ xdd_err
        dissipative = (task.mu + D) @ task.xd_err
        elastic = K @ task.x_err
        residual = inertial + dissipative + elastic - F
        scale = np.linalg.norm(inertial) + np.linalg.norm(dissipative) + np.linalg.norm(elastic)
        worst = max(worst, np.linalg.norm(residual) / scale)
    return worst


def test_eq4_holds_without_external_force(fr3):
    rows = _closed_loop(fr3)
    assert np.abs(rows[0][0].x_err).max() > 1e-2  # a real transient, not a resting arm
    assert _residual_ratio(rows) < 1e-8


def test_eq4_holds_with_an_external_wrench(fr3):
    rows = _closed_loop(fr3, wrench=np.array([8.0, -5.0, 4.0, 0.3, -0.2, 0.1]))
    assert _residual_ratio(rows) < 1e-8


def test_eq4_along_the_simulated_trajectory(fr3):
    """x̃̈ by finite differences of the simulated x̃̇: eq. 4 up to the 1 ms discretisation."""
    rows = _closed_loop(fr3, seconds=0.3)
    dt = fr3.dt
    worst = 0.0
    for (a, _, _), (b, _, _) in zip(rows[:-1], rows[1:], strict=True):
        xdd = (b.xd_err - a.xd_err) / dt
        inertial = a.Lambda @ xdd
        rest = (a.mu + D) @ a.xd_err + K @ a.x_err
        worst = max(worst, np.linalg.norm(inertial + rest) / (np.linalg.norm(inertial)
                                                              + np.linalg.norm(rest)))
    assert worst < 0.05


def test_gravity_only_without_error(fr3):
    dyn = TaskDynamics(fr3)
    p, R = dyn.pose(FR3_HOME)
    task = dyn.evaluate(FR3_HOME, np.zeros(7), PoseReference(position=p, rotation=R))
    tau = control_torque(task, FR3_HOME, np.zeros(7), K, D, np.zeros(6),
                         NullSpacePosture(q_nominal=FR3_HOME))
    g = pin.computeGeneralizedGravity(fr3.pin_model, fr3.pin_model.createData(), FR3_HOME)
    assert np.allclose(tau, g, atol=1e-10)
