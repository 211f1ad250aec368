"""External-wrench estimate from what a real FR3 reports: a generalised-momentum observer.

With p = M(q) q̇, eq. 1 gives ṗ = τ_c + Cᵀ(q, q̇) q̇ − g(q) + τ_ext. The residual

    r(t) = K_O [ p(t) − p(0) − ∫₀ᵗ (τ_c + Cᵀq̇ − g + r) ds ]

obeys ṙ = K_O (τ_ext − r): a first-order filter of the external joint torque with bandwidth
K_O (De Luca et al.). It needs only q, q̇ and the commanded torque. The task-space estimate is
F̂_ext = J#ᵀ r (J# of eq. 2), the wrench whose Jᵀ F̂ is the dynamically consistent part of r.
Joint friction and unmodelled damping show up in r, exactly as they bias the real robot's
estimate.
"""

from __future__ import annotations

import numpy as np

from .dynamics import TaskState


class MomentumObserver:
    """Generalised-momentum observer (discrete, explicit integration).

    Args:
        n: number of joints.
        gain: observer bandwidth K_O in [1/s] (scalar or (n,)).
        dt: update period in [s].
    """

    def __init__(self, n: int, gain: float | np.ndarray = 100.0, dt: float = 1e-3):
        self.gain = np.broadcast_to(np.asarray(gain, dtype=float), (n,)).copy()
        self.dt = float(dt)
        self._integral = np.zeros(n)
        self._p0: np.ndarray | None = None
        self.residual = np.zeros(n)  #: r, estimated external joint torque in [Nm]

    def reset(self) -> None:
        """Start again at the next update (r = 0)."""
        self._integral[:] = 0.0
        self._p0 = None
        self.residual = np.zeros_like(self.residual)

    def update(self, state: TaskState, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Advance by one period with the torque applied over it; returns r (n,) in [Nm].

        Args:
            state: the task state at the start of the period (M, C, g of the current q, q̇).
            qd: joint velocities in [rad/s] (n,).
            tau: commanded joint torques applied over the period in [Nm] (n,).
        """
        p = state.M @ qd
        if self._p0 is None:
            self._p0 = p.copy()
        self.residual = self.gain * (p - self._p0 - self._integral)
        self._integral += (tau + state.C.T @ qd - state.gravity + self.residual) * self.dt
        return self.residual

    @staticmethod
    def task_wrench(state: TaskState, residual: np.ndarray) -> np.ndarray:
        """F̂_ext = J#ᵀ r in task coordinates (m,)."""
        return state.J_pinv_dyn.T @ residual
