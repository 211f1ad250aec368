"""MuJoCo (the plant) and Pinocchio (the controller) agree on the FR3 built from one file."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from vicmpc.common.errors import ModelError
from vicmpc.common.robot import FR3_HOME, load_robot

TOL = 1e-9


def _mujoco_terms(robot, q, qd):
    m = robot.mj_model
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    bias = d.qfrc_bias.copy()  # C q̇ + g
    site = m.site("ee").id
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, site)
    djp, djr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacDot(m, d, djp, djr, d.site_xpos[site], m.site_bodyid[site])
    pose = (d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3).copy())
    d.qvel[:] = 0
    mujoco.mj_forward(m, d)
    gravity = d.qfrc_bias.copy()
    return M, bias - gravity, gravity, np.vstack([jp, jr]), np.vstack([djp, djr]) @ qd, pose


def _pinocchio_terms(robot, q, qd):
    model = robot.pin_model
    data = model.createData()
    M = pin.crba(model, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    gravity = pin.computeGeneralizedGravity(model, data, q).copy()
    coriolis = pin.nonLinearEffects(model, data, q, qd) - gravity
    pin.computeJointJacobians(model, data, q)
    pin.computeJointJacobiansTimeVariation(model, data, q, qd)
    pin.updateFramePlacements(model, data)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    J = pin.getFrameJacobian(model, data, robot.ee_frame, lwa).reshape(6, -1)
    dJ = pin.getFrameJacobianTimeVariation(model, data, robot.ee_frame, lwa).reshape(6, -1)
    placement = data.oMf[robot.ee_frame]
    return M, coriolis, gravity, J, dJ @ qd, (placement.translation, placement.rotation)


@pytest.mark.parametrize("name", ["fr3", "mass1d"])
def test_mujoco_and_pinocchio_agree_at_random_states(name, rng):
    robot = load_robot(name)
    lo = robot.mj_model.jnt_range[:, 0]
    hi = robot.mj_model.jnt_range[:, 1]
    limited = robot.mj_model.jnt_limited.astype(bool)
    for _ in range(25):
        q = np.where(limited, rng.uniform(lo, hi), rng.uniform(-2, 2, robot.n))
        qd = rng.uniform(-2.0, 2.0, robot.n)
        mj, pn = _mujoco_terms(robot, q, qd), _pinocchio_terms(robot, q, qd)
        for label, a, b in zip(("M", "Cq̇", "g", "J", "J̇q̇"), mj[:5], pn[:5], strict=True):
            assert np.abs(a - b).max() <= TOL * max(1.0, np.abs(a).max()), label
        assert np.abs(mj[5][0] - pn[5][0]).max() <= TOL
        assert np.abs(mj[5][1] - pn[5][1]).max() <= TOL


def test_fr3_kinematics_match_published_checks(fr3):
    _, _, _, _, _, (p, R) = _pinocchio_terms(fr3, np.zeros(7), np.zeros(7))
    assert np.allclose(p, [0.088, 0.0, 0.926], atol=1e-9)
    assert np.allclose(R, np.diag([1.0, -1.0, -1.0]), atol=1e-9)
    _, _, _, _, _, (p, _) = _pinocchio_terms(fr3, FR3_HOME, np.zeros(7))
    assert np.allclose(p, [0.5545, 0.0, 0.6245], atol=1e-4)


def test_fr3_limits_and_passive_parameters(fr3):
    assert fr3.tau_max.tolist() == [87, 87, 87, 87, 12, 12, 12]
    assert fr3.tau_rate_max == 1000.0
    assert fr3.dt == 0.001
    assert np.allclose(fr3.pin_model.armature, [0.195] * 4 + [0.074] * 3)
    assert np.allclose(fr3.mj_model.dof_frictionloss, [1.137] * 4 + [0.763, 0.44, 0.248])
    assert np.allclose(fr3.mj_model.dof_damping, 0.21)
    total_mass = sum(fr3.pin_model.inertias[i].mass for i in range(1, fr3.pin_model.njoints))
    assert total_mass == pytest.approx(15.4948, abs=1e-3)


def test_fr3_joint_ranges_and_velocity_limits_are_franka_s(fr3):
    assert fr3.q_min.tolist() == [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]
    assert fr3.q_max.tolist() == [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]
    assert fr3.qd_max.tolist() == [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]
    assert np.array_equal(fr3.mj_model.jnt_range[:, 0], fr3.q_min)  # what MuJoCo enforces


def test_mass1d_slide_is_unlimited(mass1d):
    assert np.isinf(mass1d.q_min).all() and np.isinf(mass1d.q_max).all()
    assert np.isinf(mass1d.qd_max).all()


def test_mass1d_is_a_10kg_slide(mass1d):
    M, _, g, J, _, _ = _pinocchio_terms(mass1d, np.array([0.3]), np.array([0.0]))
    assert M[0, 0] == pytest.approx(10.0)
    assert g[0] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(J[:, 0], [1, 0, 0, 0, 0, 0])


def test_unknown_model_is_a_clear_error():
    with pytest.raises(ModelError, match="no model named"):
        load_robot("ur5")
