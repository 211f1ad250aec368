"""The fast solver: a structure-exploiting SQP for eq. 12–13.

Why it is fast (the problem's structure, measured against the reference in ``vicmpc bench``):

- **Single shooting with the exact step.** The decision variables are only v and ξ (2mN);
  the prediction is the exact modal transition (:mod:`..oscillator`), so the state need not be
  a variable. The terminal state z_N and its Jacobian ∂z_N/∂(v, ξ) (2m rows) come from one
  CasADi SX function built once per (m, N).
- **Exact, separable cost.** Eq. 12 is a diagonal quadratic in (v, ξ); only the terminal box
  eq. 13 is nonlinear. Each SQP subproblem is a QP with a diagonal Hessian and 2m general rows,
  solved in its 2m-dimensional dual (:mod:`.dual_qp`) instead of over the 2mN primal variables.
- **Exact ℓ1 penalty on the box.** The subproblem is always feasible; a merit line search with
  a Levenberg–Marquardt proximal term keeps steps safe. The penalty grows when the box cannot
  be met yet.
- **Warm start.** The previous plan shifted to t_j (:func:`..ocp.initial_guess`) and the
  previous terminal multipliers.

Status (measured, see the README): the subproblem uses the exact Hessian of the cost but not
the curvature of the terminal constraint (Gauss–Newton), so convergence is linear. Warm
closed-loop solves of the FR3 problems take one or two iterations; cold solves up to ~150, and
the 1-DoF scenario A (N = 100) converges too slowly to be used. It is therefore not the
default; the rollout still runs in CasADi's SX virtual machine (no compiled code yet).

Scaling: v is optimised as a = v / v_ref (so every variable is O(1)) and each terminal row is
divided by its ε (so the box is [−1, 1]).
"""

from __future__ import annotations

import time
from functools import lru_cache

import casadi as ca
import numpy as np

from ..ocp import Horizon, Solution, initial_guess, make_solution
from .dual_qp import solve_dual_qp
from .transcription import RolloutSymbols, exact_step, pack_rollout


@lru_cache(maxsize=16)
def rollout_functions(m: int, N: int) -> tuple[ca.Function, ca.Function]:
    """(z_N(u, p), [z_N, ∂z_N/∂u](u, p)) with u = [vec(v); vec(ξ)] (v, ξ as m×N)."""
    sym = RolloutSymbols.make(m, N)
    v = ca.SX.sym("v", m, N)
    xi = ca.SX.sym("xi", m, N)
    z = sym.z0
    for i in range(N):
        z = exact_step(sym, i, z, v[:, i], xi[:, i])
    u = ca.vertcat(ca.vec(v), ca.vec(xi))
    p = sym.vector()
    final = ca.Function(f"vicmpc_final_{m}_{N}", [u, p], [z])
    with_jacobian = ca.Function(f"vicmpc_final_jac_{m}_{N}", [u, p], [z, ca.jacobian(z, u)])
    return final, with_jacobian


class FastSolver:
    """SQP on the condensed problem (see the module docstring).

    Args:
        max_wall_s: hard wall-time limit per solve in [s]; past it the solve is not found.
        max_iter: SQP iteration cap.
        tol: terminal-box violation accepted, as a fraction of ε.
        rel_tol: stop when the predicted cost change is below ``rel_tol`` · (1 + cost).
    """

    name = "fast"

    def __init__(
        self, max_wall_s: float = 1.0, max_iter: int = 100, tol: float = 1e-6,
        rel_tol: float = 1e-7,
    ):
        self.max_wall_s = float(max_wall_s)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.rel_tol = float(rel_tol)
        self._last_y: dict[tuple[int, int], np.ndarray] = {}

    def solve(self, horizon: Horizon, warm: Solution | None = None) -> Solution:
        """Solve the prepared problem, warm-started from the shifted previous plan if given."""
        start = time.perf_counter()
        p, m, N = horizon.problem, horizon.m, horizon.N
        final, with_jacobian = rollout_functions(m, N)
        params = pack_rollout(horizon)
        v0, xi0 = initial_guess(horizon, warm)
        v_ref = horizon.v_ref.ravel()
        xi_ref = p.xi_ref.ravel()
        n = N * m
        # scaled variables x = [a; ξ], a = v / v_ref
        x = np.concatenate([v0.ravel() / v_ref, xi0.ravel()])
        lower = np.concatenate([np.full(n, p.bounds.v_min_ratio), np.full(n, p.bounds.xi_min)])
        upper = np.concatenate([np.full(n, p.bounds.v_max_ratio), np.full(n, p.bounds.xi_max)])
        x = np.clip(x, lower, upper)
        w2 = np.tile(p.w**2, N)
        q = np.concatenate([2.0 * w2 * v_ref**2, np.full(n, 2.0 * p.eta)])
        q = np.maximum(q, 1e-9 * q.max())
        column_scale = np.concatenate([v_ref, np.ones(n)])
        eps, target = p.eps, horizon.target

        def unscale(x):
            return np.concatenate([x[:n] * v_ref, x[n:]])

        def cost(x):
            return float(w2 @ (v_ref * (x[:n] - 1.0)) ** 2 + p.eta * np.sum((x[n:] - xi_ref) ** 2))

        def gradient(x):
            return np.concatenate([2.0 * w2 * v_ref**2 * (x[:n] - 1.0),
                                   2.0 * p.eta * (x[n:] - xi_ref)])

        def residual(z):
            return (np.asarray(z).ravel() - target) / eps

        def violation(r):
            return float(np.sum(np.maximum(r - 1.0, 0.0) + np.maximum(-1.0 - r, 0.0)))

        z, J = with_jacobian(unscale(x), params)
        r = residual(z)
        G = np.asarray(J) * column_scale / eps[:, None]
        f = cost(x)
        rho = 10.0 * (1.0 + f)
        prox = 0.0
        y = self._last_y.get((m, N))
        status, converged, iterations = "Maximum_Iterations_Exceeded", False, 0
        for iterations in range(1, self.max_iter + 1):
            if time.perf_counter() - start > self.max_wall_s:
                status = "Maximum_WallTime_Exceeded"
                break
            grad = gradient(x)
            sub = solve_dual_qp(q + prox, grad, G, r, -np.ones(2 * m), np.ones(2 * m),
                                lower - x, upper - x, rho, y0=y)
            delta, y = sub.delta, sub.y
            linear = r + G @ delta
            viol, viol_linear = violation(r), violation(linear)
            if np.any(np.abs(y) >= rho * (1 - 1e-9)) and viol_linear > self.tol:
                rho *= 10.0  # the box is not reachable at this penalty yet
            merit = f + rho * viol
            slope = grad @ delta + rho * (viol_linear - viol)
            model_change = grad @ delta + 0.5 * delta @ ((q + prox) * delta)
            if viol <= self.tol and abs(model_change) <= self.rel_tol * (1.0 + f):
                status, converged = "Solve_Succeeded", True
                break
            alpha, accepted = 1.0, False
            for _ in range(12):
                x_trial = x + alpha * delta
                r_trial = residual(final(unscale(x_trial), params))
                f_trial = cost(x_trial)
                if f_trial + rho * violation(r_trial) <= merit + 1e-4 * alpha * min(slope, 0.0):
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                prox = max(10.0 * prox, 1e-6 * q.max())
                continue
            prox = 0.0 if alpha == 1.0 else prox
            x = x_trial
            z, J = with_jacobian(unscale(x), params)
            r = residual(z)
            G = np.asarray(J) * column_scale / eps[:, None]
            f = cost(x)
            if np.abs(alpha * delta).max() <= 1e-12 and violation(r) <= self.tol:
                status, converged = "Solve_Succeeded", True
                break
        if y is not None:
            self._last_y[(m, N)] = np.clip(y, -1e6, 1e6)
        wall = time.perf_counter() - start
        u = unscale(x)
        return make_solution(
            horizon,
            u[:n].reshape(N, m),
            u[n:].reshape(N, m),
            converged=converged and wall <= self.max_wall_s,
            status=status,
            solver=self.name,
            iterations=iterations,
            wall_s=wall,
        )
