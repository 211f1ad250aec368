"""Inverse kinematics (common/inverse_kinematics.py): the FR3 reaches a pose."""

import numpy as np

from vicmpc.common.dynamics import TaskDynamics
from vicmpc.common.inverse_kinematics import solve_ik
from vicmpc.common.robot import FR3_HOME


def test_ik_reaches_pose_and_keeps_orientation(fr3):
    dyn = TaskDynamics(fr3)
    p, R = dyn.pose(FR3_HOME)
    target = p + np.array([-0.25, 0.0, 0.0])
    q = solve_ik(dyn, FR3_HOME, target, R)
    p2, R2 = dyn.pose(q)
    assert np.allclose(p2, target, atol=1e-9)
    assert np.allclose(R2, R, atol=1e-9)
