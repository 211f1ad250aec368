"""The start of a motion on a real robot: from the measured pose into a scenario's reference.

Whenever torque control starts the reference is where the flange is, at rest; an
:class:`Approach` blends it into the scenario's reference with a minimum-jerk profile, slow
enough that the blend's own speeds stay under :data:`APPROACH_SPEED` and :data:`APPROACH_TURN`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from vicmpc.common.dynamics import PoseReference

#: Peak speeds of the approach to a scenario's reference: [m/s], [rad/s].
APPROACH_SPEED, APPROACH_TURN = 0.1, 0.5
#: The shortest approach in [s].
APPROACH_MIN = 1.0
#: Peak speed of the minimum-jerk blend over its mean speed.
_MIN_JERK_PEAK = 1.875


def min_jerk(u: float) -> tuple[float, float, float]:
    """s, ds/du, d²s/du² of the minimum-jerk blend 10u³ − 15u⁴ + 6u⁵, u clipped to [0, 1]."""
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u = max(u, 0.0)
    return (u**3 * (10 - 15 * u + 6 * u**2), 30 * u**2 * (1 - u) ** 2,
            60 * u * (1 - u) * (1 - 2 * u))


class Approach:
    """x_ref(t): from a measured pose at rest into a scenario's reference, minimum jerk.

    p(t) = (1 − s) p_a + s p_tgt(t) and R(t) = exp(s log(R_tgt R_aᵀ)) R_a with
    s = s((t − t_a) / T); the velocity and acceleration are the blend's exact derivatives
    (zero at t_a), the orientation's velocity is not fed forward (the task's reference
    orientation is taken as constant, a slow turn only lags). T grows with the distance so
    that the blend's own peak speeds stay under :data:`APPROACH_SPEED` and
    :data:`APPROACH_TURN`.

    Args:
        target: the scenario's reference (anything with ``at(t) -> PoseReference``).
    """

    def __init__(self, target):
        self.target = target
        self.t_a, self.duration = 0.0, APPROACH_MIN
        self.position, self.rotation = np.zeros(3), np.eye(3)

    def anchor(self, t: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """Start the approach at time ``t`` [s] from the pose (position [m] (3,), rotation)."""
        self.t_a, self.position, self.rotation = float(t), position.copy(), rotation.copy()
        goal = self.target.at(t)
        distance = np.linalg.norm(goal.position - position)
        angle = np.linalg.norm(pin.log3(goal.rotation @ rotation.T))
        self.duration = max(APPROACH_MIN, _MIN_JERK_PEAK * distance / APPROACH_SPEED,
                            _MIN_JERK_PEAK * angle / APPROACH_TURN)

    def at(self, t: float) -> PoseReference:
        """The reference pose, velocity and acceleration at time ``t`` in [s]."""
        goal = self.target.at(t)
        T = self.duration
        s, ds, dds = min_jerk((t - self.t_a) / T)
        if s == 1.0:
            return goal
        gap = goal.position - self.position
        return PoseReference(
            position=self.position + s * gap,
            velocity=s * goal.velocity + ds / T * gap,
            acceleration=s * goal.acceleration + 2 * ds / T * goal.velocity + dds / T**2 * gap,
            rotation=pin.exp3(s * pin.log3(goal.rotation @ self.rotation.T)) @ self.rotation,
        )
