"""``tank``: energy-tank variable stiffness after Ferraguti, Secchi & Fantuzzi, "A tank-based
approach to impedance control with variable stiffness", ICRA 2013.

Ferraguti et al. split the stiffness into a constant, passive part and a variable part whose
power is drawn from a tank; the tank stores the energy the damping dissipates, is bounded
above (inflow stops at T̄) and switches the variable part off when it is depleted (T ≤ ε).
The robot plus the tank is then passive whatever K(t) is asked for.

Here the same accounts run in the storage form of :mod:`..passivity` (V includes the whole
spring ½ x̃ᵀK_d x̃): the gains are held over each period, so at tick k the stiffness held
from tick k − 1 is the passive part and the change towards K_ref(t) is the variable part,
whose energy is exactly the jump

    S_k(s) = ½ x̃_kᵀ (K_k − K_k−1) x̃_k,   K_k = K_k−1 + s (K_ref(t_k) − K_k−1),  s ∈ [0, 1]

known before it is applied. The tank T [J] evolves as

    T_k = min(T̄, T_k−1 + Δt x̃̇_k−1ᵀ D_d,k−1 x̃̇_k−1) − S_k(s)    (a negative S refills it, ≤ T̄)

with s = 1 when the tank can pay down to its floor ε, else s = (T − ε)/S_k(1) (the step is
paid down to ε) — the switch-off: a depleted tank holds the stiffness (a constant K is
passive) until dissipation refills it. So T ≥ ε at every tick and the energy stiffness
variation injects is at most T(0) − ε plus what the tank stored. Deviation from the paper:
Ferraguti et al. drain the tank by the variable spring's port power x̃̇ᵀK_v x̃ (the tank then
also holds the variable spring's potential) and in discrete time can overdraw by one tick's
work; paying S_k beforehand makes the floor exact. The damping is the scenario's rule at the
applied stiffness.

Parameters (:class:`TankSettings`): T(0), T̄ and ε, in [J]. T̄ bounds what stiffness
variation can inject at once; ε keeps a reserve (Ferraguti et al.'s ε > 0 keeps the tank
state x_t = √(2T) away from the singular 1/x_t of their tank dynamics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..diagonalisation import Modes
from ..errors import ScenarioError
from ..strategies import DampingRule, Gains, _nan


@dataclass(frozen=True)
class TankSettings:
    """The tank's energy levels in [J].

    Attributes:
        initial: T(0), what it holds when the strategy starts.
        maximum: T̄, the upper bound (dissipated energy beyond it is not stored).
        floor: ε, the level it never goes below (the variable part switches off there).
    """

    initial: float = 0.5
    maximum: float = 1.0
    floor: float = 0.01

    def __post_init__(self):
        if not 0.0 <= self.floor <= self.initial <= self.maximum:
            raise ScenarioError(f"tank levels must satisfy 0 ≤ floor ≤ initial ≤ maximum "
                                f"(got {self.floor}, {self.initial}, {self.maximum} J)")


class TankStrategy:
    """Stiffness towards K_ref(t) as far as the tank pays for it (the module docstring).

    Reads the loop's task state and its passivity monitor (:meth:`attach`).

    Args:
        rule: the scenario's damping rule, D_d at the applied stiffness.
        settings: the tank's levels.
        initial: the gains applied when switched in (the tank pays the way to K_ref from
            them), or None (a run starts at K_ref(0), free).
    """

    name = "tank"

    def __init__(self, rule: DampingRule, settings: TankSettings = TankSettings(),
                 initial: Gains | None = None):
        self.rule = rule
        self.settings = settings
        self.energy = settings.initial  #: T [J]
        self.stored = 0.0  #: energy the tank took in (dissipation and refunds) [J]
        self.injected = 0.0  #: energy it paid for stiffness increases [J]
        self.depleted_ticks = 0  #: ticks at which it could not pay the whole step
        self._K = None if initial is None else initial.K
        self._core = None

    def attach(self, core) -> None:
        """The loop core whose task state and monitor the tank reads."""
        self._core = core

    def _store(self, energy: float) -> None:
        room = self.settings.maximum - self.energy
        taken = min(energy, room)
        if taken > 0.0:
            self.energy += taken
            self.stored += taken

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        core = self._core
        monitor = core.monitor
        self._store(monitor.dt * monitor.dissipation_power)  # the period just ended
        m = len(modes.v)
        if self._K is None:
            self._K = K_ref
            D = self.rule.damping_for(modes, K_ref, K_is_reference=True)
            return Gains(K_ref, D, _nan(m), _nan(m), "tank")
        x, K_last = core.state.x_err, self._K
        full = 0.5 * x.dot((K_ref - K_last).dot(x))
        available = self.energy - self.settings.floor
        if full <= available:
            K, cost = K_ref, full
            D = self.rule.damping_for(modes, K, K_is_reference=True)
        else:
            s = available / full
            K, cost = K_last + s * (K_ref - K_last), available
            D = self.rule.damping_for(modes, K, K_is_reference=False)
            self.depleted_ticks += 1
        if cost > 0.0:
            self.energy -= cost
            self.injected += cost
        else:
            self._store(-cost)
        self._K = K
        return Gains(K, D, _nan(m), _nan(m), "tank")

    def describe(self) -> dict:
        """Parameters and accounts (for run info): levels, what it stored and paid [J]."""
        return {**asdict(self.settings), "energy_left": self.energy, "stored": self.stored,
                "injected": self.injected, "depleted_ticks": self.depleted_ticks}
