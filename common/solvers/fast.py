"""The fast solver: a structure-exploiting SQP for eq. 12–13.

Why it is fast (the problem's structure, measured against the reference in ``vicmpc bench``):

- **Single shooting with the exact step.** The decision variables are only v and ξ (2mN);
  the prediction is the exact modal transition (:mod:`..oscillator`), so the state need not be
  a variable. The terminal state z_N and its Jacobian ∂z_N/∂(v, ξ) (2m rows) come from a
  compiled forward/backward chain (:mod:`.kernels`), ~0.1 ms for m = 6, N = 30.
- **The references first.** If v_ref, ξ_ref already meet the terminal box they are the global
  optimum (the cost is zero there and positive elsewhere): one rollout decides it
  (:func:`.condensed.references_meet_box`).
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
closed-loop solves of the FR3 problems take a few iterations; cold solves up to ~150, and
the 1-DoF scenario A (N = 100) converges too slowly to be used (:mod:`.interior` solves it,
with exact Newton steps). It is therefore not the default.

Scaling: v is optimised as a = v / v_ref (so every variable is O(1)) and each terminal row is
divided by its ε (so the box is [−1, 1]).
"""

from __future__ import annotations

import time

import numpy as np

from ..ocp import Horizon, Solution, initial_guess
from .condensed import finish, references_meet_box, scaled_plan
from .dual_qp import solve_dual_qp
from .kernels import rollout_kernel


class FastSolver:
    """SQP on the condensed problem (see the module docstring).

    Args:
        max_wall_s: hard wall-time limit per solve in [s]; past it the solve is not found.
        max_iter: SQP iteration cap.
        tol: terminal-box violation accepted, as a fraction of ε.
        rel_tol: stop when the predicted cost change is below ``rel_tol`` · (1 + cost).
        compiled: use the compiled kernels (:mod:`.kernels`; falls back to CasADi's VM).
    """

    name = "fast"

    def __init__(
        self, max_wall_s: float = 1.0, max_iter: int = 100, tol: float = 1e-6,
        rel_tol: float = 1e-7, compiled: bool = True,
    ):
        self.compiled = compiled
        self.max_wall_s = float(max_wall_s)
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.rel_tol = float(rel_tol)
        self._last_y: dict[tuple[int, int], np.ndarray] = {}

    def build(self, m: int, N: int) -> None:
        """Build and compile the kernels of this shape (cached; outside the wall-time limit)."""
        rollout_kernel(m, N, self.compiled)

    def solve(self, horizon: Horizon, warm: Solution | None = None) -> Solution:
        """Solve the prepared problem, warm-started from the shifted previous plan if given."""
        p, m, N = horizon.problem, horizon.m, horizon.N
        kernel = rollout_kernel(m, N, self.compiled)
        start = time.perf_counter()  # the one-time kernel build is not part of a solve
        kernel.load(horizon)
        eps, target = p.eps, horizon.target

        def residual(z):
            return (z - target) / eps

        def violation(r):
            return float(np.sum(np.maximum(r - 1.0, 0.0) + np.maximum(-1.0 - r, 0.0)))

        if references_meet_box(kernel, horizon):
            return self._result(horizon, np.hstack([horizon.v_ref, p.xi_ref]), True,
                                "Solve_Succeeded", 0, start)

        plan = scaled_plan(horizon)
        v0, xi0 = initial_guess(horizon, warm)
        x = np.clip(np.hstack([v0 / horizon.v_ref, xi0]), plan.lower, plan.upper).ravel()
        lower, upper = plan.lower.ravel(), plan.upper.ravel()
        weight, centre, scale = plan.weight.ravel(), plan.centre.ravel(), plan.scale.ravel()
        q = 2.0 * weight
        q = np.maximum(q, 1e-9 * q.max())

        def unscale(x):
            return (x * scale).reshape(N, 2 * m)

        def cost(x):
            return float(weight @ (x - centre) ** 2)

        z, J = kernel.sensitivity(unscale(x))
        r = residual(z)
        G = J * scale / eps[:, None]
        f = cost(x)
        rho = 10.0 * (1.0 + f)
        prox = 0.0
        y = self._last_y.get((m, N))
        status, converged, iterations = "Maximum_Iterations_Exceeded", False, 0
        box_lo, box_hi = -np.ones(2 * m), np.ones(2 * m)
        for iterations in range(1, self.max_iter + 1):
            if time.perf_counter() - start > self.max_wall_s:
                status = "Maximum_WallTime_Exceeded"
                break
            grad = 2.0 * weight * (x - centre)
            sub = solve_dual_qp(q + prox, grad, G, r, box_lo, box_hi, lower - x, upper - x,
                                rho, y0=y)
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
                r_trial = residual(kernel.final(unscale(x_trial)))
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
            z, J = kernel.sensitivity(unscale(x))
            r = residual(z)
            G = J * scale / eps[:, None]
            f = cost(x)
            if np.abs(alpha * delta).max() <= 1e-12 and violation(r) <= self.tol:
                status, converged = "Solve_Succeeded", True
                break
        if y is not None:
            self._last_y[(m, N)] = np.clip(y, -1e6, 1e6)
        return self._result(horizon, unscale(x), converged, status, iterations, start)

    def _result(self, horizon, u, converged, status, iterations, start) -> Solution:
        return finish(horizon, u, solver=self.name, converged=converged, status=status,
                      iterations=iterations, start=start, max_wall_s=self.max_wall_s,
                      compiled=self.compiled)
