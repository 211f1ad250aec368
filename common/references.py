"""Reference trajectories x_ref(t): a constant orientation and a sinusoidal position.

``p_ref(t) = p0 + amplitude ⊙ sin(omega ⊙ t + phase)`` (world frame, [m], omega in [rad/s]),
with exact first and second derivatives, and R_ref constant. Scenario B's
x_ref,1(t) = 0.3 + 0.1 sin(2πt) is ``amplitude = (0.1, 0, 0)``, ``omega = (2π, 0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .dynamics import PoseReference


@dataclass(frozen=True)
class SinusoidalPose:
    """x_ref(t) as a constant pose plus a per-axis sinusoid on the position.

    Attributes:
        position: p0 in [m] (3,).
        rotation: constant R_ref (3, 3).
        amplitude: per-axis amplitude in [m] (3,).
        omega: per-axis angular frequency in [rad/s] (3,).
        phase: per-axis phase in [rad] (3,).
        rate, curvature: a ⊙ ω [m/s] and −a ⊙ ω² [m/s²] (3,), the derivatives' factors.
    """

    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        # the derivatives' factors a ⊙ ω and −a ⊙ ω², once: at() runs every tick
        object.__setattr__(self, "rate", self.amplitude * self.omega)
        object.__setattr__(self, "curvature", -self.amplitude * self.omega**2)

    def at(self, t: float) -> PoseReference:
        """The reference pose, velocity and acceleration at time t in [s]."""
        arg = self.omega * t
        arg += self.phase
        sin = np.sin(arg)
        return PoseReference(
            position=self.position + self.amplitude * sin,
            velocity=self.rate * np.cos(arg),
            acceleration=self.curvature * sin,
            rotation=self.rotation,
        )
