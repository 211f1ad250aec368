"""The result of one solve, shared by every solver backend, and the next solve's start from it.

:func:`make_solution` assembles a :class:`Solution` with eq. 13 re-checked under the exact
dynamics of :mod:`.horizon`; :func:`initial_guess` shifts a previous plan to the next
problem's t_j (or starts from the references without one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .diagonalisation import damping, stiffness
from .horizon import Horizon, cost, predict, terminal_excess


@dataclass(frozen=True)
class Solution:
    """Result of one solve, in the style of qpsolvers' ``Solution``.

    Attributes:
        found: True only if the solver converged *and* the plan meets the terminal box under
            the exact dynamics. A failed or late solve is never ``found``.
        status: the backend's status string (e.g. Ipopt's ``Solve_Succeeded``).
        solver: backend name.
        v: the whole plan of transformed eigenvalues v_0..v_{N−1} per slot (N, m).
        xi: the whole plan of damping ratios ξ_0..ξ_{N−1} per slot (N, m).
        H: the slot-ordered H_i the plan refers to (N, m, m).
        t0: the sample time t_j the plan starts at, in [s].
        dt: the plan's step Δt in [s].
        cost: objective of eq. 12 at the plan.
        iterations: solver iterations.
        wall_s: solve wall time in [s].
        terminal_excess: |z_N − target| − ε under the exact dynamics (2m,).
    """

    found: bool
    status: str
    solver: str
    v: np.ndarray
    xi: np.ndarray
    H: np.ndarray
    t0: float
    dt: float
    cost: float
    iterations: int
    wall_s: float
    terminal_excess: np.ndarray

    @property
    def N(self) -> int:
        return self.v.shape[0]

    def stiffness_plan(self) -> np.ndarray:
        """K_i = H_i diag(v_i) H_iᵀ (eq. 8) for every step (N, m, m)."""
        return np.stack([stiffness(H, v) for H, v in zip(self.H, self.v, strict=True)])

    def damping_plan(self) -> np.ndarray:
        """D_i = 2 H_i diag(ξ_i ⊙ √v_i) H_iᵀ (eq. 9) for every step (N, m, m)."""
        return np.stack(
            [damping(H, v, xi) for H, v, xi in zip(self.H, self.v, self.xi, strict=True)]
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON printed by ``vicmpc solve``."""
        return {
            "found": self.found,
            "status": self.status,
            "solver": self.solver,
            "v": self.v.tolist(),
            "xi": self.xi.tolist(),
            "cost": self.cost,
            "iterations": self.iterations,
            "wall_s": self.wall_s,
            "t0": self.t0,
            "dt": self.dt,
            "terminal_excess": self.terminal_excess.tolist(),
            "K": self.stiffness_plan().tolist(),
            "D": self.damping_plan().tolist(),
        }


#: What a solve hands an interim plan to (``solve(..., on_plan=...)``): a found plan the
#: caller may use while the solve's further starts look for a lower cost.
OnPlan = Callable[[Solution], None]


def make_solution(
    horizon: Horizon,
    v: np.ndarray,
    xi: np.ndarray,
    *,
    converged: bool,
    status: str,
    solver: str,
    iterations: int,
    wall_s: float,
    final_state=None,
) -> Solution:
    """Assemble a :class:`Solution`, re-checking eq. 13 with the exact dynamics.

    ``final_state`` is an optional callable (v, ξ) ↦ z_N that replaces
    :func:`.horizon.predict` for the check, e.g. a solver's compiled exact rollout (tested
    equal to :func:`.horizon.predict`).
    """
    finite = bool(np.all(np.isfinite(v)) and np.all(np.isfinite(xi)))
    if finite:
        z_N = final_state(v, xi) if final_state is not None else predict(horizon, v, xi)[-1]
        excess = terminal_excess(horizon, z_N)
        objective = cost(horizon, v, xi)
    else:
        excess = np.full(2 * horizon.m, np.inf)
        objective = float("inf")
    in_bounds = finite and bool(np.all(v > 0))
    found = converged and in_bounds and bool(np.all(excess <= 1e-3 * horizon.problem.eps))
    if converged and not found:
        status = f"{status} (terminal box violated under exact dynamics)"
    return Solution(
        found=found,
        status=status,
        solver=solver,
        v=np.asarray(v, dtype=float),
        xi=np.asarray(xi, dtype=float),
        H=horizon.H[:-1].copy(),
        t0=horizon.problem.t0,
        dt=horizon.dt,
        cost=objective,
        iterations=int(iterations),
        wall_s=float(wall_s),
        terminal_excess=excess,
    )


def plan_shift(horizon: Horizon, warm: Solution) -> int:
    """Whole steps Δt from the previous plan's t_j to this problem's (0 ≤ shift < N)."""
    p = horizon.problem
    shift = int(round((p.t0 - warm.t0) / p.dt)) if warm.dt > 0 else 0
    return min(max(shift, 0), p.N - 1)


def shift_rows(per_step: np.ndarray, shift: int) -> np.ndarray:
    """Per-step rows moved ``shift`` steps earlier, the last row repeated into the tail."""
    return np.concatenate([per_step[shift:], np.repeat(per_step[-1:], shift, axis=0)])


def initial_guess(horizon: Horizon, warm: Solution | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plan to start a solver from: the previous plan shifted to t_j, else the references.

    The previous plan is shifted by the whole steps between its t_j and this one, its tail
    repeated, and clipped into the bounds.
    """
    p = horizon.problem
    if warm is None or warm.v.shape != (p.N, p.m):
        return horizon.v_ref.copy(), p.xi_ref.copy()
    shift = plan_shift(horizon, warm)
    v = np.clip(shift_rows(warm.v, shift), horizon.v_lower, horizon.v_upper)
    xi = shift_rows(warm.xi, shift)
    xi = np.clip(xi, p.bounds.xi_min, p.bounds.xi_max)
    return v, xi
