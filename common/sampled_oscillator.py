"""The modal oscillator as the loop samples it: the cap on v that keeps it stable, with margin.

The loop computes each torque from one period's state and holds it for the period h, so a stiff
enough element (v, ξ) diverges at the loop's rate. :func:`sampled_cap` is that cap, derived;
the loop checks every received plan against it (:class:`.safety.PlanLimits`) and the
scenarios bound the OCP's v by it (:func:`sampled_v_max`).
"""

from __future__ import annotations

import numpy as np


def sampled_cap(xi, h: float, margin: float):
    """The largest v [1/s²] whose modal oscillator, sampled every h [s], keeps its margin.

    In modal coordinates η = Hᵀx̃ (Λ = H Hᵀ, K_d = H diag(v) Hᵀ, D_d = 2 H diag(ξ ⊙ √v) Hᵀ,
    eq. 8–9) the closed loop of eq. 4 is, per slot (μ and F_ext left out),

        η̈ + 2ξω η̇ + ω² η = 0,    ω = √v [rad/s].

    The loop computes the torque from (η_k, η̇_k) and holds it for one period h; the emulator
    integrates semi-implicitly (MuJoCo's ``implicitfast`` takes the command as a constant):

        η̇_{k+1} = η̇_k + h (−ω² η_k − 2ξω η̇_k),    η_{k+1} = η_k + h η̇_{k+1},

    so z_{k+1} = A z_k, A = [[1 − y², h (1 − 2ξy)], [−y²/h, 1 − 2ξy]] with y = ωh, and

        p(λ) = det(λI − A) = λ² − (2 − y² − 2ξy) λ + (1 − 2ξy).

    p(1) = y² > 0 and det A = 1 − 2ξy < 1: sampling destabilises only through −1, by a real
    root (the period-2 "flip", heavy damping) or a pair turning towards ±π (light damping).
    The margin keeps every root's real part at or above −r, r = 1 − margin:

        p(−r) ≥ 0:     r y² + 2ξ (1 + r) y ≤ (1 + r)²   ⟺  y ≤ (1 + r) / (ξ + √(ξ² + r))
        Re λ ≥ −r:     y² + 2ξ y ≤ 2 (1 + r)            ⟺  y ≤ 2 (1 + r) / (ξ + √(ξ² + 2(1 + r)))

    and v ≤ (min of the two / h)². With r = 1 these are the stability boundary
    y² + 4ξy < 4. Both fall as ξ rises, so the cap for every ξ ≤ ξ_max is the one at ξ_max
    (:func:`sampled_v_max`). The margin is not asked of the roots near +1: as y → 0 they
    are the continuous oscillator's own slow decay, which no sampling rate changes.

    Args:
        xi: damping ratios ξ ≥ 0 (any shape).
        h: the loop's period [s].
        margin: 0 < margin < 1.
    """
    r = 1.0 - margin
    xi = np.asarray(xi, dtype=float)
    flip = (1.0 + r) / (xi + np.sqrt(xi * xi + r))
    pair = 2.0 * (1.0 + r) / (xi + np.sqrt(xi * xi + 2.0 * (1.0 + r)))
    return (np.minimum(flip, pair) / h) ** 2


def sampled_v_max(h: float, xi_max: float, margin: float) -> float:
    """The cap on v [1/s²] that holds for every ξ ≤ ξ_max (:func:`sampled_cap` at ξ_max)."""
    return float(sampled_cap(xi_max, h, margin))

