"""The approach from a measured pose into a scenario's reference (services/loop/approach.py)."""

from __future__ import annotations

import numpy as np

from vicmpc.common.dynamics import PoseReference
from vicmpc.services.loop.approach import APPROACH_SPEED, Approach


class Still:
    """A reference that stays at one pose."""

    def __init__(self, position, rotation):
        self.pose = PoseReference(position=np.asarray(position, float), rotation=rotation)

    def at(self, t):
        return self.pose


def _rotation_z(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_the_approach_starts_at_rest_at_the_measured_pose_and_ends_on_the_reference():
    approach = Approach(Still([0.5, 0.1, 0.4], np.eye(3)))
    start, turned = np.array([0.4, 0.0, 0.5]), _rotation_z(0.3)
    approach.anchor(2.0, start, turned)
    first = approach.at(2.0)
    assert np.allclose(first.position, start) and np.allclose(first.rotation, turned)
    assert np.allclose(first.velocity, 0.0) and np.allclose(first.acceleration, 0.0)
    times = np.arange(2.0, 2.0 + approach.duration + 0.5, 1e-3)
    refs = [approach.at(t) for t in times]
    positions = np.array([r.position for r in refs])
    speeds = np.linalg.norm([r.velocity for r in refs], axis=1)
    fd = np.gradient(positions, times, axis=0)
    assert np.abs(fd - [r.velocity for r in refs])[5:-5].max() < 1e-3  # exact derivative
    assert speeds.max() <= APPROACH_SPEED * 1.001
    assert np.allclose(refs[-1].position, [0.5, 0.1, 0.4])
    assert np.allclose(refs[-1].rotation, np.eye(3))
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() < APPROACH_SPEED * 1e-3 * 1.01  # no step anywhere
