"""The MuJoCo emulator behind the plant interface."""

import mujoco
import numpy as np
import pytest

from vicmpc.common.errors import ModelError
from vicmpc.common.plant import MujocoPlant
from vicmpc.common.robot import FR3_HOME, load_robot, model_path


def test_friction_switch(fr3):
    assert np.all(MujocoPlant(fr3, FR3_HOME, friction=False).model.dof_frictionloss == 0)
    assert np.all(MujocoPlant(fr3, FR3_HOME, friction=False).model.dof_damping == 0)
    assert np.all(MujocoPlant(fr3, FR3_HOME, friction=True).model.dof_frictionloss > 0)


def test_wrench_is_applied_as_jacobian_transpose(fr3):
    plant = MujocoPlant(fr3, FR3_HOME, friction=False)
    wrench = np.array([10.0, -5.0, 3.0, 0.5, 0.2, -0.1])
    plant.set_wrench(wrench)
    plant.step(np.zeros(7))
    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    d = mujoco.MjData(plant.model)
    d.qpos[:] = FR3_HOME
    mujoco.mj_forward(plant.model, d)
    mujoco.mj_jacSite(plant.model, d, jp, jr, plant.model.site("ee").id)
    assert np.allclose(plant.data.qfrc_applied, np.vstack([jp, jr]).T @ wrench)
    assert np.array_equal(plant.applied_wrench, wrench)


def test_a_pushed_step_is_one_mujoco_step_with_the_wrench_s_joint_torques(fr3):
    """The emulator steps a pushed period in two halves; the state it reaches is, bit for
    bit, one mj_step from the same state with Jᵀ w at that state applied."""
    plant = MujocoPlant(fr3, FR3_HOME, friction=True)
    wrench, tau = np.array([10.0, -5.0, 3.0, 0.5, 0.2, -0.1]), np.linspace(-2.0, 2.0, 7)
    for _ in range(5):
        plant.step(tau)  # moving, off the initial state
    d = mujoco.MjData(plant.model)
    d.qpos[:], d.qvel[:], d.time = plant.data.qpos, plant.data.qvel, plant.data.time
    d.qacc_warmstart[:] = plant.data.qacc_warmstart
    plant.set_wrench(wrench)
    state = plant.step(tau)
    mujoco.mj_forward(plant.model, d)
    jac = np.zeros((6, 7))
    mujoco.mj_jacSite(plant.model, d, jac[:3], jac[3:], plant.model.site("ee").id)
    d.ctrl[:], d.qfrc_applied[:] = tau, jac.T @ wrench
    mujoco.mj_step(plant.model, d)
    assert np.array_equal(state.q, d.qpos) and np.array_equal(state.qd, d.qvel)


def test_a_model_integrated_with_rk4_is_refused(tmp_path):
    source = model_path("mass1d").read_text()
    assert 'integrator="implicitfast"' in source
    path = tmp_path / "mass1d_rk4.xml"
    path.write_text(source.replace('integrator="implicitfast"', 'integrator="RK4"'))
    with pytest.raises(ModelError, match="RK4.*choose implicitfast"):
        MujocoPlant(load_robot(str(path)), np.zeros(1))


def test_gravity_compensated_arm_holds_still(fr3):
    import pinocchio as pin

    plant = MujocoPlant(fr3, FR3_HOME, friction=False)
    data = fr3.pin_model.createData()
    for _ in range(200):
        s = plant.state()
        plant.step(pin.computeGeneralizedGravity(fr3.pin_model, data, s.q))
    assert np.abs(plant.state().q - FR3_HOME).max() < 1e-6


def test_bad_wrench_is_refused(fr3):
    plant = MujocoPlant(fr3, FR3_HOME)
    with pytest.raises(ValueError, match="6 finite numbers"):
        plant.set_wrench(np.array([1.0, np.nan, 0, 0, 0, 0]))
    with pytest.raises(ValueError):
        plant.set_wrench(np.zeros(3))


def test_a_held_wrench_is_set_when_it_changes_and_refused_when_bad(fr3):
    plant = MujocoPlant(fr3, FR3_HOME, friction=False)
    plant.hold_wrench(np.zeros(6))
    plant.step(np.zeros(7))
    assert not plant.data.qfrc_applied.any()
    wrench = np.array([10.0, -5.0, 3.0, 0.5, 0.2, -0.1])
    for _ in range(2):  # the same values again: still applied
        plant.hold_wrench(wrench.copy())
        plant.step(np.zeros(7))
        assert np.array_equal(plant.applied_wrench, wrench) and plant.data.qfrc_applied.any()
    plant.hold_wrench(np.zeros(6))
    plant.step(np.zeros(7))
    assert not plant.applied_wrench.any() and not plant.data.qfrc_applied.any()
    with pytest.raises(ValueError, match="6 finite numbers"):
        plant.hold_wrench(np.full(6, np.inf))


def test_a_step_returns_a_state_of_its_own(fr3):
    plant = MujocoPlant(fr3, FR3_HOME)
    tau = np.ones(7)
    state = plant.step(tau)
    tau[:] = 2.0
    later = plant.step(tau)
    assert np.array_equal(state.tau, np.ones(7)) and np.array_equal(later.tau, tau)
    assert not np.shares_memory(state.q, later.q)
    assert not np.shares_memory(state.qd, plant.data.qvel)
    assert state.t == pytest.approx(plant.dt) and later.t == pytest.approx(2 * plant.dt)
