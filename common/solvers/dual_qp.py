"""The SQP subproblem of the fast solver, solved in its dual.

    minimise   ½ δᵀ diag(q) δ + gᵀδ + ρ Σ_j dist(r_j + G_j δ, [lo_j, hi_j])
    subject to δ_lower ≤ δ ≤ δ_upper

with q > 0 (n variables) and few rows G (p ≪ n): the linearised terminal box of eq. 13 as an
exact ℓ1 penalty, so the subproblem is always feasible. Its dual over y ∈ [−ρ, ρ]^p,

    ψ(y) = min_δ∈box [½ δᵀ diag(q) δ + (g + Gᵀy)ᵀδ] + yᵀr − Σ_j σ_j(y_j),
    σ_j(y) = y·hi_j (y > 0), y·lo_j (y < 0),

is concave with δ(y) = clip(−(g + Gᵀy)/q, box) in closed form. A projected Newton method on
the p dual variables (their sign is kept per orthant, y = 0 is a breakpoint) needs only p×p
solves; an iteration costs O(n p²).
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


def _primal(q, g, G, y, lower, upper):
    return np.clip(-(g + G.T @ y) / q, lower, upper)


def _dual_value(q, g, G, r, lo, hi, y, delta):
    support = np.where(y > 0, y * hi, y * lo)
    return 0.5 * delta @ (q * delta) + (g + G.T @ y) @ delta + y @ r - support.sum()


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
    tol: float = 1e-10,
    max_iter: int = 50,
) -> DualQpResult:
    """Solve the subproblem of the module docstring from the dual start ``y0``."""
    p = r.size
    y = np.zeros(p) if y0 is None else np.clip(np.asarray(y0, dtype=float), -rho, rho)
    inv_q = 1.0 / q
    converged = False
    iterations = 0
    delta = _primal(q, g, G, y, lower, upper)
    value = _dual_value(q, g, G, r, lo, hi, y, delta)
    for iterations in range(1, max_iter + 1):
        t = r + G @ delta
        up, down = t - hi, t - lo  # ∂ψ/∂y_j for y_j > 0 and for y_j < 0
        grad = np.where(y > 0, up, np.where(y < 0, down, 0.0))
        at_zero = y == 0
        grad = np.where(at_zero & (up > 0), up, grad)
        grad = np.where(at_zero & (down < 0), down, grad)
        fixed = (at_zero & (up <= 0) & (down >= 0)) | ((y >= rho) & (grad > 0)) | (
            (y <= -rho) & (grad < 0))
        free = ~fixed
        scale = 1.0 + np.abs(hi - lo).max()
        if np.all(np.abs(grad[free]) <= tol * scale):
            converged = True
            break
        inside = (delta > lower) & (delta < upper)
        Gf = G[free][:, inside]
        curvature = (Gf * inv_q[inside]) @ Gf.T
        curvature += (1e-12 * np.trace(curvature) + 1e-300) * np.eye(curvature.shape[0])
        direction = np.zeros(p)
        try:
            direction[free] = np.linalg.solve(curvature, grad[free])
        except np.linalg.LinAlgError:
            direction[free] = grad[free]
        # keep each y_j in its orthant (0 is a breakpoint: leave it along the gradient)
        sign = np.where(y != 0, np.sign(y), np.sign(grad))
        direction = np.where((y == 0) & (direction * sign < 0), 0.0, direction)
        accepted = False
        for candidate in (direction, grad / np.maximum(np.diag(curvature).max(), 1e-300)):
            alpha = 1.0
            for _ in range(40):
                trial = y + alpha * candidate
                trial = np.where(sign > 0, np.clip(trial, 0.0, rho), np.clip(trial, -rho, 0.0))
                trial_delta = _primal(q, g, G, trial, lower, upper)
                trial_value = _dual_value(q, g, G, r, lo, hi, trial, trial_delta)
                if trial_value >= value + 1e-4 * grad @ (trial - y) - 1e-13 * abs(value):
                    accepted = True
                    break
                alpha *= 0.5
            if accepted:
                break
        if not accepted:
            break
        if np.array_equal(trial, y):
            converged = True
            break
        y, delta, value = trial, trial_delta, trial_value
    return DualQpResult(delta=delta, y=y, iterations=iterations, converged=converged)
