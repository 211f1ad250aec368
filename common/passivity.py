"""The online passivity monitor: the storage of the closed loop (eq. 4) and its power terms,
each tick, from what the loop already has (pure: no plant, no kernel).

With the storage V = ½ x̃̇ᵀ Λ x̃̇ + ½ x̃ᵀ K_d x̃ the closed loop (eq. 4) gives
(docs/method.md, "Why a time-varying K_d is a problem")

    V̇ = −x̃̇ᵀ D_d x̃̇ + x̃̇ᵀ F_ext + ½ x̃ᵀ K̇_d x̃

The loop holds its gains and its torque over each period Δt (zero-order hold); the monitor
books each term as the held loop produces it (docs/method.md, "The sampled-data energy
balance"):

- stiffness variation: K_d is piecewise constant and K̇_d a train of impulses at the ticks, so
  what a change of K_d at tick k injects is, exactly, the jump of V at fixed state

      S_k = ½ x̃_kᵀ (K_d,k − K_d,k−1) x̃_k        [J]

  (a strategy switch is such a jump too; its S is also booked as ``switch_energy``);
- damping and port over the period [t_k, t_k+1): the forces of tick k, D_d,k x̃̇_k and
  F̂_ext,k, held over the period's displacement Δt (x̃̇_k + x̃̇_k+1)/2

      Δt/2 (D_d,k x̃̇_k)ᵀ (x̃̇_k + x̃̇_k+1),    Δt/2 F̂_ext,kᵀ (x̃̇_k + x̃̇_k+1)        [J]

  At constant Λ a held force changes x̃̇ linearly over the period, so this is exactly the
  kinetic energy each held force puts in, on the emulator's step and on a continuous plant
  alike. (Where x̃̇ reverses within a period the held damping force does positive work:
  ``dissipated_energy`` is not strictly monotonic.)

Over a run

    V(t_k) − V(t_0) = stiffness_energy + port_energy − dissipated_energy + residual

and ``residual`` is what the held loop does that eq. 4 does not describe, all of it first
order in Δt: the spring force held at K_d,k x̃_k while the spring stretches (on the emulator's
semi-implicit Euler step exactly ½ Δt (x̃̇_k+1ᵀ K_d,k x̃_k+1 − x̃̇_kᵀ K_d,k x̃_k) per period); the
feed-forward Λ ẍ_ref(t_k) held while ẍ_ref moves; on the arm, Λ(q) drifting within a period
against the held Coriolis and μ x̃̇ terms, the null-space posture, and the observer's own
discretisation in F̂_ext; with joint friction, the observer's lag. The monitor books none of
these (it sees neither the integrator nor x_ref): tests/test_passivity.py shows the residual
halving with the step, and on the 1-DoF plant equal to the spring and feed-forward terms to
round-off; the README gives the measured figures.

Per tick the monitor costs four quadratic forms and four dot products on the loop's arrays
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
    "dissipated_energy": ("J", "∫ x̃̇ᵀ D_d x̃̇ dt since the start (D_d x̃̇ held over each period)"),
    "port_energy": ("J", "∫ x̃̇ᵀ F̂_ext dt since the start (F̂_ext held over each period)"),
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
        self._damping_force: np.ndarray | None = None  #: D_d x̃̇ of the last tick [N, Nm]
        self._port_force: np.ndarray | None = None  #: F̂_ext of the last tick [N, Nm]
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
        force = self._damping_force
        if force is not None:  # the period just ended, its forces held
            half = 0.5 * self.dt
            self.dissipated_energy += half * (self.dissipation_power + force.dot(xd_err))
            self.port_energy += half * (self.port_power + self._port_force.dot(xd_err))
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
        self.stiffness_power = step / self.dt
        self.storage = 0.5 * (xd_err.dot(Lambda.dot(xd_err)) + spring)
        force = D.dot(xd_err)
        self._damping_force = force
        self._port_force = F_ext_hat.copy()
        self.dissipation_power = xd_err.dot(force)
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
