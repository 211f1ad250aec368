"""The single-shooting form of eq. 12–13 that the fast backend (:mod:`.interior`) solves.

It optimises only the plan, in scaled variables x_k = [v_k / v_ref,k; ξ_k] (so every
variable is O(1)), with the state given by the exact compiled rollout (:mod:`.kernels`):

- :func:`scaled_plan`: the scale, bounds, cost weights and centre of eq. 12 in x;
- :func:`references_meet_box`: the exact shortcut — if v_ref, ξ_ref already meet the
  terminal box of eq. 13 they are the global optimum;
- :func:`finish`: the :class:`~vicmpc.common.solution.Solution`, late solves never found, the
  terminal box re-checked with the compiled exact rollout.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..horizon import Horizon
from ..solution import Solution, make_solution
from .kernels import RolloutKernel, rollout_kernel


@dataclass(frozen=True)
class ScaledPlan:
    """Eq. 12 in the scaled variables x (every array (N, 2m), row k = [v part, ξ part]).

    Attributes:
        scale: u = x ⊙ scale, u = [v; ξ] ([v_ref,k; 1]).
        lower, upper: the bounds of x.
        weight: cost = Σ weight ⊙ (x − centre)² ([w² v_ref²; η]).
        centre: the references in x ([1; ξ_ref]).
    """

    scale: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    weight: np.ndarray
    centre: np.ndarray


def scaled_plan(horizon: Horizon) -> ScaledPlan:
    """The scaled form of a prepared problem's cost and bounds."""
    p, m, N = horizon.problem, horizon.m, horizon.N
    b = p.bounds
    v_lower, v_upper = b.ratio_box(horizon.v_ref)

    def per_step(v_part, xi_part):
        out = np.empty((N, 2 * m))
        out[:, :m] = v_part
        out[:, m:] = xi_part
        return out

    return ScaledPlan(
        scale=per_step(horizon.v_ref, 1.0),
        lower=per_step(v_lower, b.xi_min),
        upper=per_step(v_upper, b.xi_max),
        weight=per_step(p.w**2 * horizon.v_ref**2, p.eta),
        centre=per_step(1.0, p.xi_ref),
    )


def references_meet_box(kernel: RolloutKernel, horizon: Horizon) -> bool:
    """Whether v_ref, ξ_ref meet eq. 13 (``kernel`` loaded with ``horizon``): then they are
    the global optimum (cost 0 there, positive elsewhere)."""
    z_N = kernel.final(np.hstack([horizon.v_ref, horizon.problem.xi_ref]))
    return bool(np.all(np.abs(z_N - horizon.target) <= horizon.problem.eps))


def finish(horizon: Horizon, u: np.ndarray, *, solver: str, converged: bool, status: str,
           iterations: int, start: float, max_wall_s: float, compiled: bool) -> Solution:
    """The solution of plan ``u`` (N, 2m); not found if later than ``max_wall_s`` after
    ``start`` (a :func:`time.perf_counter` reading) or if the box fails the exact check
    (the task-coordinate rollout of :mod:`.kernels`, independent of the solver's modal
    one; its time is not part of ``wall_s``, like the reference's check)."""
    wall = time.perf_counter() - start
    m = horizon.m
    rollout = rollout_kernel(m, horizon.N, compiled)
    rollout.load(horizon)
    return make_solution(
        horizon, u[:, :m].copy(), u[:, m:].copy(),
        converged=converged and wall <= max_wall_s, status=status, solver=solver,
        iterations=iterations, wall_s=wall, final_state=rollout.plan_final,
    )
