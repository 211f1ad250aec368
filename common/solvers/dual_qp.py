"""The SQP subproblem of the fast solver, solved through its few dual variables.

    minimise   ½ δᵀ diag(q) δ + gᵀδ
    subject to lo ≤ r + G δ ≤ hi           (the linearised terminal box of eq. 13, p rows)
               δ_lower ≤ δ ≤ δ_upper       (the bounds on v and ξ, n variables)

with q > 0 and p ≪ n. For a set of primal variables fixed at their bounds, the free ones are
δ_F = −(g_F + G_Fᵀ y)/q_F and the linearised terminal state is t = c − M y with
M = G_F diag(1/q_F) G_Fᵀ (p×p) and c = r + G_B δ_B − G_F (g_F/q_F). The multipliers y solve a
p-dimensional complementarity problem: y_j = 0 where lo_j ≤ t_j ≤ hi_j, t_j = hi_j with
y_j > 0, t_j = lo_j with y_j < 0. Both that active set and the set of bounded primal variables
are found by a few exchanges, warm-started from the previous solve; each exchange is one p×p
solve. Multipliers are capped at ±ρ, which turns an unreachable box into an exact ℓ1 penalty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DualQpResult:
    """δ: primal step (n,); y: terminal multipliers (p,); iterations; converged."""

    delta: np.ndarray
    y: np.ndarray
    iterations: int
    converged: bool


def _terminal_multipliers(M, c, lo, hi, active_sign, rho):
    """Solve the p-dimensional complementarity problem by active-set exchanges."""
    p = c.size
    sign = active_sign.copy()  # +1: t_j = hi_j, −1: t_j = lo_j, 0: y_j = 0
    y = np.zeros(p)
    regular = 1e-12 * max(np.trace(M), 1e-300)
    for _ in range(4 * p + 4):
        active = sign != 0
        y[:] = 0.0
        if active.any():
            bound = np.where(sign[active] > 0, hi[active], lo[active])
            Ma = M[np.ix_(active, active)] + regular * np.eye(int(active.sum()))
            y[active] = np.linalg.solve(Ma, c[active] - bound)
        y = np.clip(y, -rho, rho)
        t = c - M @ y
        wrong_sign = active & (sign * y < 0)
        above = ~active & (t > hi + 1e-12 * (1 + np.abs(hi)))
        below = ~active & (t < lo - 1e-12 * (1 + np.abs(lo)))
        if not (wrong_sign.any() or above.any() or below.any()):
            return y, sign, True
        # drop one wrong-signed constraint, else add the most violated one
        if wrong_sign.any():
            sign[np.flatnonzero(wrong_sign)[np.argmin((sign * y)[wrong_sign])]] = 0
        else:
            excess = np.where(above, t - hi, np.where(below, lo - t, 0.0))
            j = int(np.argmax(excess))
            sign[j] = 1 if above[j] else -1
    return y, sign, False


def solve_dual_qp(
    q: np.ndarray,
    g: np.ndarray,
    G: np.ndarray,
    r: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rho: float,
    y0: np.ndarray | None = None,
    max_iter: int = 30,
) -> DualQpResult:
    """Solve the subproblem of the module docstring (``y0`` warm-starts the active set)."""
    p = r.size
    sign = np.zeros(p, dtype=int) if y0 is None else np.sign(np.asarray(y0)).astype(int)
    inv_q = 1.0 / q
    unconstrained = -g * inv_q
    fixed = (unconstrained <= lower) | (unconstrained >= upper)
    delta = np.clip(unconstrained, lower, upper)
    y = np.zeros(p)
    converged = False
    iterations = 0
    for iterations in range(1, max_iter + 1):
        free = ~fixed
        Gf = G[:, free]
        M = (Gf * inv_q[free]) @ Gf.T
        c = r + G[:, fixed] @ delta[fixed] + Gf @ unconstrained[free]
        y, sign, solved = _terminal_multipliers(M, c, lo, hi, sign, rho)
        step = -(g + G.T @ y) * inv_q
        new_delta = np.clip(step, lower, upper)
        # a fixed variable whose unconstrained step points back inside is released
        new_fixed = (step <= lower) | (step >= upper)
        if solved and np.array_equal(new_fixed, fixed):
            delta = new_delta
            converged = True
            break
        fixed, delta = new_fixed, new_delta
    return DualQpResult(delta=delta, y=y, iterations=iterations, converged=converged)
