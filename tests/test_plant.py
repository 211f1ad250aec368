"""The MuJoCo emulator behind the plant interface."""

import mujoco
import numpy as np
import pytest

from vicmpc.common.plant import MujocoPlant
from vicmpc.common.robot import FR3_HOME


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
