"""The online passivity monitor: the storage of the closed loop (eq. 4) and its power terms,
each tick, from what the loop already has (pure: no plant, no kernel).

With the storage V = ½ x̃̇ᵀ Λ x̃̇ + ½ x̃ᵀ K_d x̃ the closed loop (eq. 4) gives
(docs/method.md, "Why a time-varying K_d is a problem")

    V̇ = −x̃̇ᵀ D_d x̃̇ + x̃̇ᵀ F_ext + ½ x̃ᵀ K̇_d x̃

The loop holds the gains over each period Δt (zero-order hold), so K_d is piecewise constant
and K̇_d is a train of impulses at the ticks: what a change of K_d at tick k injects is,
exactly, the jump of V at fixed state

    S_k = ½ x̃_kᵀ (K_d,k − K_d,k−1) x̃_k        [J]   (the stiffness-variation term)

A strategy switch is such a jump too; its S is also booked as ``switch_energy``. Between
ticks the gains are constant and V changes by the damping and the external port; those
powers are integrated with the rectangle rule on the tick's own values (the power of
tick k, held over [t_k, t_k+1)), as the loop holds its torque. Over a run

    V(t_k) − V(t_0) = stiffness_energy + port_energy − dissipated_energy + residual

where ``residual`` is what the model of eq. 4 does not explain in the measured motion: the
plant's integration over the period, joint friction the observer has not yet seen, the
observer's lag in F̂_ext, the drift of Λ(q) over a period, the null-space posture. The
stiffness term is exact; the residual is the sampled-data loop's own discretisation error
(a torque held over a plant step), first order in Δt (tests/test_passivity.py bounds it
relative to the energy exchanged; the README gives the measured figures).

Per tick the monitor costs four quadratic forms and one dot product on the loop's arrays
(the README gives the measured cost); it keeps no history (the trace does).
"""

from __future__ import annotations

import numpy as np

#: What the monitor adds to every tick of a trace and a state sample, in this order.
PASSIVITY_FIELDS = (
    "storage", "dissipation_power", "port_power", "stiffness_power", "dissipated_energy",
    "port_energy", "stiffness_energy", "stiffness_energy_injected", "switch_energy",
)
#: Units of :data:`PASSIVITY_FIELDS` and what each is.
PASSIVITY_UNITS = {
    "storage": ("J", "V = ½ x̃̇ᵀΛx̃̇ + ½ x̃ᵀK_d x̃"),
    "dissipation_power": ("W", "x̃̇ᵀ D_d x̃̇ (≥ 0: power the damping takes out)"),
    "port_power": ("W", "x̃̇ᵀ F̂_ext (power the external wrench puts in, as observed)"),
    "stiffness_power": ("W", "½ x̃ᵀ K̇_d x̃ with K̇_d = (K_d,k − K_d,k−1)/Δt"),
    "dissipated_energy": ("J", "∫ x̃̇ᵀ D_d x̃̇ dt since the start"),
    "port_energy": ("J", "∫ x̃̇ᵀ F̂_ext dt since the start"),
    "stiffness_energy": ("J", "Σ ½ x̃ᵀ ΔK_d x̃ since the start (net)"),
    "stiffness_energy_injected": ("J", "Σ max(0, ½ x̃ᵀ ΔK_d x̃) since the start"),
    "switch_energy": ("J", "Σ ½ x̃ᵀ ΔK_d x̃ at strategy switches since the start"),
}


class PassivityMonitor:
    """Storage and power terms of the closed loop, one :meth:`update` per tick.

    Args:
        dt: the loop period Δt [s].
    """

    def __init__(self, dt: float):
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        """Forget the run: the next update is its first tick."""
        self.K_last: np.ndarray | None = None
        self.storage = 0.0
        self.dissipation_power = self.port_power = self.stiffness_power = 0.0
        self.dissipated_energy = self.port_energy = 0.0
        self.stiffness_energy = self.stiffness_energy_injected = self.switch_energy = 0.0
        self.step = 0.0  #: S of the last tick [J]
        self._switching = False

    def mark_switch(self) -> None:
        """The next tick's gains come from a newly switched-in strategy."""
        self._switching = True

    def update(self, x_err: np.ndarray, xd_err: np.ndarray, Lambda: np.ndarray, K: np.ndarray,
               D: np.ndarray, F_ext_hat: np.ndarray) -> None:
        """Account for one tick: the period that ended at it, then its own terms.

        Args:
            x_err, xd_err: x̃ [m, rad] and x̃̇ [m/s, rad/s] at the tick (m,).
            Lambda: Λ(q) at the tick (m, m).
            K, D: the gains applied at the tick (m, m).
            F_ext_hat: the observer's task wrench for the tick (m,) [N, Nm].
        """
        dt = self.dt
        self.dissipated_energy += dt * self.dissipation_power  # the period just ended
        self.port_energy += dt * self.port_power
        spring = x_err.dot(K.dot(x_err))
        last = self.K_last
        if last is None or last is K:
            step = 0.0
        else:
            step = 0.5 * (spring - x_err.dot(last.dot(x_err)))
        self.K_last = K
        self.step = step
        if step:
            self.stiffness_energy += step
            if step > 0.0:
                self.stiffness_energy_injected += step
            if self._switching:
                self.switch_energy += step
        self._switching = False
        self.stiffness_power = step / dt
        self.storage = 0.5 * (xd_err.dot(Lambda.dot(xd_err)) + spring)
        self.dissipation_power = xd_err.dot(D.dot(xd_err))
        self.port_power = xd_err.dot(F_ext_hat)

    def fields(self) -> dict[str, float]:
        """This tick's :data:`PASSIVITY_FIELDS`."""
        return {
            "storage": self.storage, "dissipation_power": self.dissipation_power,
            "port_power": self.port_power, "stiffness_power": self.stiffness_power,
            "dissipated_energy": self.dissipated_energy, "port_energy": self.port_energy,
            "stiffness_energy": self.stiffness_energy,
            "stiffness_energy_injected": self.stiffness_energy_injected,
            "switch_energy": self.switch_energy,
        }
