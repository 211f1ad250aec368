"""``filtered``: K_ref(t) through the first-order gain filter of franka_ros's Cartesian
impedance example (``franka_example_controllers``, ``cartesian_impedance_example_controller``).

That controller, once per 1 kHz control cycle and after it has computed the cycle's torque
with the current gains, moves its gains towards their targets:

    K ← a K_target + (1 − a) K,   D ← a D_target + (1 − a) D,   a = ``filter_params_`` = 0.005

so the torque of cycle k uses the gains filtered up to cycle k − 1 (a one-cycle delay). A
period Δt other than 1 ms gets the same time constant, a(Δt) = 1 − (1 − 0.005)^(Δt/1 ms)
(τ = −1 ms / ln 0.995 ≈ 0.2 s). Targets here: K_target = K_ref(t), D_target the scenario's
damping rule at K_ref(t) (franka_ros uses damping ratio 1 per axis). Deviation: franka_ros
starts its gains at zero; this filter starts at the gains applied when it is switched in, or
at K_ref(0) and its damping at the start of a run. A convex combination of SPD matrices is
SPD, so K_d stays SPD; nothing bounds the energy ½ x̃ᵀK̇_d x̃ injects, only its rate.
"""

from __future__ import annotations

import numpy as np

from ..diagonalisation import Modes
from ..strategies import DampingRule, Gains, _nan

#: franka_ros's ``filter_params_`` (per control cycle) and the cycle it is meant for [s].
FRANKA_FILTER = 0.005
FRANKA_CYCLE = 1e-3


def filter_gain(dt: float) -> float:
    """The per-tick filter constant a(Δt) with franka_ros's time constant (Δt in [s])."""
    return 1.0 - (1.0 - FRANKA_FILTER) ** (dt / FRANKA_CYCLE)


class FilteredStrategy:
    """K_d, D_d: the franka_ros filter of K_ref(t) and its damping, applied one tick late.

    Args:
        rule: the scenario's damping rule, giving D_target from K_ref(t).
        dt: the loop period Δt [s].
        initial: the gains applied when switched in (the filter's start), or None.
    """

    name = "filtered"

    def __init__(self, rule: DampingRule, dt: float, initial: Gains | None = None):
        self.rule = rule
        self.a = filter_gain(dt)
        self._K = None if initial is None else initial.K
        self._D = None if initial is None else initial.D

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        D_target = self.rule.damping_for(modes, K_ref, K_is_reference=True)
        if self._K is None:
            self._K, self._D = K_ref, D_target
        K, D, a = self._K, self._D, self.a
        self._K = K + a * (K_ref - K)  # for the next tick (franka_ros: after the torque)
        self._D = D + a * (D_target - D)
        m = len(modes.v)
        return Gains(K, D, _nan(m), _nan(m), "filtered")

    def describe(self) -> dict:
        """The filter's parameters (for run info)."""
        return {"filter_per_tick": self.a, "franka_filter_params": FRANKA_FILTER}
