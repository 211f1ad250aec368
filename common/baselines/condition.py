"""``condition``: variable stiffness and damping that satisfy a state-independent sufficient
stability condition after Kronander & Billard, "Stability considerations for variable
impedance control", IEEE T-RO 32(5), 2016, enforced by limiting K̇_d and Ḋ_d.

Kronander & Billard show that M ẍ + D(t) ẋ + K(t) x = 0 (M constant, K, D SPD) is stable when
some α > 0 satisfies

    D(t) − α M ≻ 0   and   K̇(t) + α Ḋ(t) − 2α K(t) ≼ 0

(with W = ½ ẋᵀMẋ + ½ xᵀ(K + αD)x + α xᵀMẋ, positive definite when D ≻ αM, one finds
Ẇ = −ẋᵀ(D − αM)ẋ + ½ xᵀ(K̇ + αḊ − 2αK)x ≤ 0). Stiffness may fall at any rate and grow at
most like e^{2αt}; raising the damping costs stiffness growth.

For our loop (eq. 4) M is Λ(q); per tick, with the forward difference over Δt, the strategy
enforces

    D_k − α Λ_k ≻ 0   and   (K_k − K_k−1) + α (D_k − D_k−1) ≼ 2α Δt K_k−1

by moving (K, D) from the last tick's towards the targets (K_ref(t), D*) by the largest
common fraction s ∈ [0, 1] that keeps the second inequality: with A = ΔK* + αΔD* and
B = 2αΔt K_k−1 = L Lᵀ, s = min(1, 1/λ_max(L⁻¹ A L⁻ᵀ)). D* is the damping of eq. 9 at K_ref
with the ratios ξ_ref, each slot's modal damping 2ξ√v raised to at least (1 + margin) α, so
D* − αΛ = H diag(d* − α) Hᵀ ≻ 0; D_k, a convex combination of D_k−1 and D*, keeps the
first inequality up to the change of Λ over one tick (tests/test_condition.py checks both
at every tick). What the condition does not cover: Λ(q) varies, and the Coriolis term μ of
eq. 4 adds the state-dependent α x̃ᵀμᵀx̃̇ to Ẇ; on the arm it is the frozen-inertia condition.

Parameters: α [1/s], by default half the smallest modal damping at the start (so the
stiffness may grow at most at the rate 2α); ``margin``; ξ_ref, the scenario's MPC reference
damping ratios.
"""

from __future__ import annotations

import numpy as np

from ..diagonalisation import Modes, damping
from ..strategies import Gains, _nan


class ConditionStrategy:
    """K_d, D_d stepped towards K_ref(t) and D* under the condition (module docstring).

    Args:
        xi_ref: reference damping ratios per slot (m,).
        dt: the loop period Δt [s].
        alpha: α [1/s]; None: half the smallest modal damping at the start.
        margin: each slot's target modal damping is at least (1 + margin) α.
        initial: the gains applied when switched in (the start), or None (K_ref(0), D*).
    """

    name = "condition"

    def __init__(self, xi_ref: np.ndarray, dt: float, alpha: float | None = None,
                 margin: float = 0.05, initial: Gains | None = None):
        self.xi_ref = np.asarray(xi_ref, dtype=float)
        self.dt = float(dt)
        self.alpha = alpha
        self.margin = float(margin)
        self.limited_ticks = 0  #: ticks at which the step was limited (s < 1)
        self._K = None if initial is None else initial.K
        self._D = None if initial is None else initial.D

    def target_damping(self, modes: Modes) -> np.ndarray:
        """D* (m, m): eq. 9 at K_ref with ξ_ref, modal damping at least (1 + margin) α."""
        d = np.maximum(2.0 * self.xi_ref * np.sqrt(modes.v), (1.0 + self.margin) * self.alpha)
        return damping(modes.H, modes.v, d / (2.0 * np.sqrt(modes.v)))

    def _start(self, modes: Modes, K_ref: np.ndarray) -> None:
        if self.alpha is None:
            if self._D is None:
                d = 2.0 * self.xi_ref * np.sqrt(modes.v)
            else:  # the current damping's modal values, diag(H⁻¹ D H⁻ᵀ)
                H_inv = np.linalg.inv(modes.H)
                d = np.einsum("ij,jk,ik->i", H_inv, self._D, H_inv)
            self.alpha = 0.5 * float(d.min())
        if self._K is None:
            self._K, self._D = K_ref, self.target_damping(modes)

    def step_fraction(self, dK: np.ndarray, dD: np.ndarray) -> float:
        """The largest s ∈ [0, 1] with s (ΔK* + αΔD*) ≼ 2αΔt K_k−1."""
        L = np.linalg.cholesky(2.0 * self.alpha * self.dt * self._K)
        L_inv = np.linalg.inv(L)
        A = dK + self.alpha * dD
        largest = np.linalg.eigvalsh(L_inv @ (0.5 * (A + A.T)) @ L_inv.T)[-1]
        return 1.0 if largest <= 1.0 else 1.0 / largest

    def gains(self, t: float, modes: Modes, K_ref: np.ndarray) -> Gains:
        if self.alpha is None or self._K is None:
            self._start(modes, K_ref)
        else:
            D_target = self.target_damping(modes)
            dK, dD = K_ref - self._K, D_target - self._D
            s = self.step_fraction(dK, dD)
            if s == 1.0:
                self._K, self._D = K_ref, D_target
            else:
                self._K, self._D = self._K + s * dK, self._D + s * dD
                self.limited_ticks += 1
        m = len(modes.v)
        return Gains(self._K, self._D, _nan(m), _nan(m), "condition")

    def describe(self) -> dict:
        """Parameters (for run info)."""
        return {"alpha": self.alpha, "margin": self.margin, "limited_ticks": self.limited_ticks}
