"""Inverse kinematics: a joint position that puts the end-effector at a given pose.

Scenario B starts at rest at a flange pose reached from the FR3 home configuration keeping
its orientation (docs/method.md, paper section IV-B); :func:`solve_ik` finds that joint
position with the full-pose Jacobian of a :class:`.dynamics.TaskDynamics`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .dynamics import TaskDynamics
from .errors import ModelError


def solve_ik(
    dynamics: TaskDynamics,
    q_start: np.ndarray,
    position: np.ndarray,
    rotation: np.ndarray,
    tol: float = 1e-10,
    max_iter: int = 200,
) -> np.ndarray:
    """Joint position whose end-effector is at (position, rotation), near ``q_start``.

    Gauss-Newton steps with the damped pseudo-inverse of the full-pose Jacobian: the minimum
    norm step keeps the redundant arm close to where it started.

    Args:
        dynamics: task dynamics of the robot (its full-pose Jacobian is used).
        q_start: initial guess in [rad] (n,).
        position: target position in [m] (3,).
        rotation: target rotation (3, 3).
        tol: tolerance on the pose error norm.
        max_iter: iteration cap.
    """
    model, data = dynamics.model, dynamics.data
    q = np.array(q_start, dtype=float)
    for _ in range(max_iter):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        placement = data.oMf[dynamics.frame]
        R = placement.rotation
        E = rotation.T @ R
        err = np.concatenate([placement.translation - position, pin.log3(E)])
        if np.linalg.norm(err) < tol:
            return q
        J6 = pin.getFrameJacobian(model, data, dynamics.frame,
                                  pin.LOCAL_WORLD_ALIGNED).reshape(6, -1)
        J = np.vstack([J6[:3], pin.Jlog3(E) @ R.T @ J6[3:]])
        JJt = J @ J.T + 1e-8 * np.eye(6)
        q = q - J.T @ np.linalg.solve(JJt, err)
    raise ModelError(
        f"inverse kinematics did not converge to {position} within {max_iter} iterations: "
        "choose a reachable target or a start configuration closer to it"
    )
