"""The reference solver: the paper's formulation of eq. 12–13 in CasADi, solved by Ipopt.

Transcription (as in the paper, section III): decision variables are the transformed
eigenvalues v_i and damping ratios ξ_i of every step and, by multiple shooting, the predicted
error states z_1..z_N in task coordinates; each step is the exact transition of eq. 10 with
constant (v_i, ξ_i, H_i) (:mod:`vicmpc.common.oscillator`), written in task coordinates as
y ↦ H_i⁻ᵀ(step of H_iᵀ y). The terminal box eq. 13 bounds z_N directly. The NLP is built once
per (m, N) in SX with every step's H_i, F_ext and references as parameters, and cached.

This is the baseline the fast solvers are measured against: it is the paper's formulation with
an accurate discretisation, not a deliberately slow one.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ..horizon import Horizon, predict
from ..solution import OnPlan, Solution, initial_guess, make_solution
from .nlp import NlpSolver
from .transcription import (
    plan_parameter_symbols,
    plan_parameter_vector,
    plan_parameters,
    split_step_parameters,
    step_expression,
)

_SUCCESS = {"Solve_Succeeded", "Solved_To_Acceptable_Level"}


@lru_cache(maxsize=16)
def _build(m: int, N: int) -> dict:
    """The parametric NLP (multiple shooting) for task dimension m and N steps."""
    z0 = ca.SX.sym("z0", 2 * m)
    v = ca.SX.sym("v", m, N)
    xi = ca.SX.sym("xi", m, N)
    z = ca.SX.sym("z", 2 * m, N)  # z_1..z_N
    steps, v_ref, xi_ref, w2, eta_w = symbols = plan_parameter_symbols(m, N)
    g = []
    previous = z0
    for i in range(N):
        z_next = step_expression(previous, v[:, i], xi[:, i],
                                 *split_step_parameters(steps[:, i], m))
        g.append(z[:, i] - z_next)
        previous = z[:, i]
    objective = ca.sum1(ca.sum2(ca.diag(w2) @ (v - v_ref) ** 2)) + eta_w * ca.sumsqr(xi - xi_ref)
    x = ca.vertcat(ca.vec(v), ca.vec(xi), ca.vec(z))
    p = ca.vertcat(z0, plan_parameter_vector(*symbols))
    return {"x": x, "p": p, "f": objective, "g": ca.vertcat(*g)}


class ReferenceSolver(NlpSolver):
    """CasADi + Ipopt on the paper's formulation (see the module docstring).

    Args:
        max_wall_s: Ipopt's hard wall-time limit per solve in [s] (``max_wall_time``); a solve
            that reaches it returns ``found = False``.
        max_iter: Ipopt iteration cap.
        options: extra Ipopt options (``{"tol": 1e-9}``), merged over the defaults.
    """

    name = "reference"

    def __init__(self, max_wall_s: float = 1.0, max_iter: int = 1000, options: dict | None = None):
        super().__init__(max_wall_s)
        self.ipopt_options = {
            "print_level": 0,
            "sb": "yes",
            "max_iter": int(max_iter),
            "max_wall_time": self.max_wall_s,
            "tol": 1e-8,
            "constr_viol_tol": 1e-8,
            "mu_strategy": "adaptive",
        }
        self.ipopt_options.update(options or {})

    def _make(self, m: int, N: int) -> ca.Function:
        opts = {"ipopt": self.ipopt_options, "print_time": False, "error_on_fail": False}
        return ca.nlpsol(f"vicmpc_ref_{m}_{N}", "ipopt", _build(m, N), opts)

    def solve(self, horizon: Horizon, warm: Solution | None = None,
              on_plan: OnPlan | None = None) -> Solution:
        """Solve the prepared problem; warm-start from the shifted previous plan if given."""
        p, m, N = horizon.problem, horizon.m, horizon.N
        solver = self._solver(m, N)
        v0, xi0 = initial_guess(horizon, warm)
        z_guess = predict(horizon, v0, xi0)[1:]
        x0 = np.concatenate([v0.ravel(), xi0.ravel(), z_guess.ravel()])
        big = np.full(N * 2 * m, np.inf)
        z_lo, z_hi = -big.copy(), big.copy()
        z_lo[-2 * m :] = horizon.target - p.eps
        z_hi[-2 * m :] = horizon.target + p.eps
        b = p.bounds
        lbx = np.concatenate(
            [horizon.v_lower.ravel(), np.full(N * m, b.xi_min), z_lo]
        )
        ubx = np.concatenate(
            [horizon.v_upper.ravel(), np.full(N * m, b.xi_max), z_hi]
        )
        params = np.concatenate([p.z0, plan_parameters(horizon)])
        x, stats, wall = self._call(solver, x0, params, lbx, ubx)
        status = str(stats.get("return_status", "unknown"))
        v = x[: N * m].reshape(N, m)
        xi = x[N * m : 2 * N * m].reshape(N, m)
        return make_solution(
            horizon,
            v,
            xi,
            converged=status in _SUCCESS and wall <= self.max_wall_s,
            status=status,
            solver=self.name,
            iterations=int(stats.get("iter_count", 0)),
            wall_s=wall,
        )
