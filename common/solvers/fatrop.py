"""The kept yardstick (``--solver fatrop``): the reference's formulation of eq. 12–13, stage
ordered, solved by FATROP (CasADi's plugin: an interior point whose Newton steps are solved
by a Riccati recursion, the family of :mod:`.interior`).

Transcription: that of :mod:`.reference` (multiple shooting with the exact step of eq. 10 in
task coordinates, the terminal box eq. 13 as bounds on z_N), with the decision variables in
stage order x = [z_0; u_0; z_1; u_1; …; z_{N−1}; u_{N−1}; z_N], u_k = [v_k; ξ_k], and the
constraints as the gap-closing rows z_{k+1} − F(z_k, u_k) = 0, so that CasADi's structure
detection (``structure_detection = auto``, every row an equality) finds the stages; z_0 is a
variable pinned by equal bounds. The NLP and its solver are built once per (m, N) and reused.

FATROP has no wall-time option: a solve runs to its iteration cap, and one that ends after
``max_wall_s`` is not found. Some warm solves never end with libfatrop 1.1.8 (CasADi 3.8.2's
wheel); ``vicmpc bench mpc`` therefore runs this backend through :mod:`.bounded`.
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

#: FATROP's return flags (``stats()["fatrop"]["return_flag"]``, its IpSolverReturnFlag) in
#: the reference's (Ipopt's) words
RETURN_FLAGS = ("Solve_Succeeded", "Maximum_Iterations_Exceeded", "Stop_At_Tiny_Step",
                "Solved_To_Acceptable_Level", "Infeasible_Problem_Detected",
                "Feasible_Point_Found", "Diverging_Iterates", "Error_In_Step_Computation",
                "Invalid_Option", "Internal_Error", "Unknown")
#: the flags a plan may be found with (as the reference's ``Solve_Succeeded`` and
#: ``Solved_To_Acceptable_Level``)
_FOUND_FLAGS = (0, 3)


@lru_cache(maxsize=16)
def _build(m: int, N: int) -> dict:
    """The parametric stage-ordered NLP for task dimension m and N steps."""
    n = 2 * m
    steps, v_ref, xi_ref, w2, eta = symbols = plan_parameter_symbols(m, N)
    z = [ca.SX.sym(f"z{k}", n) for k in range(N + 1)]
    u = [ca.SX.sym(f"u{k}", n) for k in range(N)]
    x, g, objective = [], [], 0
    for k in range(N):
        v, xi = u[k][:m], u[k][m:]
        x += [z[k], u[k]]
        g.append(z[k + 1] - step_expression(z[k], v, xi, *split_step_parameters(steps[:, k], m)))
        objective += ca.dot(w2, (v - v_ref[:, k]) ** 2) + eta * ca.sumsqr(xi - xi_ref[:, k])
    x.append(z[N])
    return {"x": ca.vertcat(*x), "p": plan_parameter_vector(*symbols), "f": objective,
            "g": ca.vertcat(*g)}


def stage_ordered(z: np.ndarray, v: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """x = [z_0; v_0; ξ_0; …; z_N] from states (N + 1, 2m) and a plan (N, m) each."""
    N, m = v.shape
    stages = np.hstack([z[:N], v, xi])
    return np.concatenate([stages.ravel(), z[N]])


def plan_of(x: np.ndarray, m: int, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(v, ξ), each (N, m), of a stage-ordered x."""
    stages = x[: N * 4 * m].reshape(N, 4 * m)
    return stages[:, 2 * m : 3 * m].copy(), stages[:, 3 * m :].copy()


class FatropSolver(NlpSolver):
    """FATROP on the stage-ordered reference formulation (see the module docstring).

    Args:
        max_wall_s: a solve that takes longer in [s] is not found (FATROP cannot be stopped
            at a wall time; ``max_iter`` bounds it).
        max_iter: FATROP's iteration cap.
        options: extra FATROP options (``{"tol": 1e-9}``), merged over the defaults.
    """

    name = "fatrop"

    def __init__(self, max_wall_s: float = 1.0, max_iter: int = 1000,
                 options: dict | None = None):
        super().__init__(max_wall_s)
        self.fatrop_options = {"print_level": 0, "max_iter": int(max_iter), "tol": 1e-8}
        self.fatrop_options.update(options or {})

    def _make(self, m: int, N: int) -> ca.Function:
        nlp = _build(m, N)
        opts = {"structure_detection": "auto", "equality": [True] * nlp["g"].numel(),
                "fatrop": self.fatrop_options, "print_time": False,
                "error_on_fail": False, "show_eval_warnings": False}
        return ca.nlpsol(f"vicmpc_fatrop_{m}_{N}", "fatrop", nlp, opts)

    def solve(self, horizon: Horizon, warm: Solution | None = None,
              on_plan: OnPlan | None = None) -> Solution:
        """Solve the prepared problem from the shifted previous plan if given (primal only:
        CasADi's FATROP plugin takes no multipliers), else from the references."""
        p, m, N = horizon.problem, horizon.m, horizon.N
        solver = self._solver(m, N)
        v0, xi0 = initial_guess(horizon, warm)
        x0 = stage_ordered(predict(horizon, v0, xi0), v0, xi0)
        free = np.full(2 * m, np.inf)
        b = p.bounds
        xi_lo, xi_hi = np.full((N, m), b.xi_min), np.full((N, m), b.xi_max)
        states_lo = np.vstack([p.z0, np.tile(-free, (N, 1))])
        states_hi = np.vstack([p.z0, np.tile(free, (N, 1))])
        states_lo[N], states_hi[N] = horizon.target - p.eps, horizon.target + p.eps
        lbx = stage_ordered(states_lo, horizon.v_lower, xi_lo)
        ubx = stage_ordered(states_hi, horizon.v_upper, xi_hi)
        x, stats, wall = self._call(solver, x0, plan_parameters(horizon), lbx, ubx)
        flag = int(stats.get("fatrop", {}).get("return_flag", -1))
        v, xi = plan_of(x, m, N)
        late = wall > self.max_wall_s
        status = ("Maximum_WallTime_Exceeded" if late else RETURN_FLAGS[flag]
                  if 0 <= flag < len(RETURN_FLAGS) else f"fatrop return flag {flag}")
        return make_solution(
            horizon, v, xi, converged=flag in _FOUND_FLAGS and not late, status=status,
            solver=self.name,
            iterations=int(stats.get("iter_count", 0)), wall_s=wall,
        )
