"""Task-space error, Jacobian and eq. 2 quantities."""

import numpy as np
import pinocchio as pin
import pytest

from vicmpc.common.dynamics import SLIDE_X_TASK, PoseReference, TaskDynamics
from vicmpc.common.robot import FR3_HOME


@pytest.fixture
def dyn(fr3):
    return TaskDynamics(fr3)


def _home_reference(dyn):
    p, R = dyn.pose(FR3_HOME)
    return PoseReference(position=p, rotation=R)


def test_error_rate_and_jdot_match_finite_differences(dyn, rng):
    ref = _home_reference(dyn)
    for _ in range(5):
        q = FR3_HOME + rng.uniform(-0.4, 0.4, 7)
        qd = rng.uniform(-1, 1, 7)
        s = dyn.evaluate(q, qd, ref)
        h = 1e-6
        plus, minus = dyn.evaluate(q + h * qd, qd, ref), dyn.evaluate(q - h * qd, qd, ref)
        assert np.allclose((plus.x_err - minus.x_err) / (2 * h), s.xd_err, atol=1e-7)
        assert np.allclose((plus.J - minus.J) / (2 * h) @ qd, s.Jdot_qd, atol=1e-6)


def test_eq2_quantities(dyn, rng):
    ref = _home_reference(dyn)
    s = dyn.evaluate(FR3_HOME + rng.uniform(-0.3, 0.3, 7), rng.uniform(-1, 1, 7), ref)
    assert np.allclose(s.Lambda, np.linalg.inv(s.J @ s.M_inv @ s.J.T))
    assert np.linalg.eigvalsh(s.Lambda).min() > 0
    assert np.allclose(s.J @ s.J_pinv_dyn, np.eye(6), atol=1e-9)  # J# is a right inverse
    assert np.allclose(s.M @ s.M_inv, np.eye(7), atol=1e-9)


def test_orientation_error_has_no_wrap_at_home(dyn):
    """At home the flange roll sits on ±π: the rotation-log error stays small and continuous."""
    ref = _home_reference(dyn)
    errors = []
    for delta in np.linspace(-0.05, 0.05, 21):
        q = FR3_HOME.copy()
        q[6] += delta
        errors.append(dyn.evaluate(q, np.zeros(7), ref).x_err[3:])
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.06
    assert np.abs(np.diff(errors, axis=0)).max() < 0.01


def test_wrench_maps_to_the_same_joint_torques(dyn, rng):
    ref = _home_reference(dyn)
    q = FR3_HOME + rng.uniform(-0.3, 0.3, 7)
    s = dyn.evaluate(q, np.zeros(7), ref)
    wrench = rng.normal(size=6)
    pin.computeJointJacobians(dyn.model, dyn.data, q)
    pin.updateFramePlacements(dyn.model, dyn.data)
    J6 = pin.getFrameJacobian(dyn.model, dyn.data, dyn.frame, pin.LOCAL_WORLD_ALIGNED)
    F = dyn.wrench_to_task(s, wrench)
    assert np.allclose(s.J.T @ F, J6.T @ wrench, atol=1e-10)


def test_slide_task_is_joint_space(mass1d):
    dyn = TaskDynamics(mass1d, SLIDE_X_TASK)
    s = dyn.evaluate(np.array([4.0]), np.array([9.0]), PoseReference(position=np.zeros(3),
                                                                     velocity=np.ones(3)))
    assert s.x_err.tolist() == [4.0]
    assert s.xd_err.tolist() == [8.0]
    assert s.Lambda[0, 0] == pytest.approx(10.0)
    assert s.mu[0, 0] == pytest.approx(0.0)


def test_terms_frame_jacobians_equal_pinocchio_s_own_time_variation_pass(dyn, rng):
    """terms() reads J and J̇ from computeCoriolisMatrix's forward pass: they must be what
    computeJointJacobiansTimeVariation computes, bit for bit (a Pinocchio upgrade that changes
    this fails here)."""
    model, data, frame = dyn.model, dyn.data, dyn.frame
    lwa = pin.LOCAL_WORLD_ALIGNED
    for _ in range(50):
        q = rng.normal(0.0, 1.0, model.nq)
        qd = rng.normal(0.0, 2.0, model.nv)
        terms = dyn.terms(q, qd)
        pin.computeJointJacobiansTimeVariation(model, data, q, qd)
        pin.updateFramePlacements(model, data)
        np.testing.assert_array_equal(terms.J6, pin.getFrameJacobian(model, data, frame, lwa))
        np.testing.assert_array_equal(
            terms.dJ6, pin.getFrameJacobianTimeVariation(model, data, frame, lwa))
        np.testing.assert_array_equal(terms.position, data.oMf[frame].translation)
