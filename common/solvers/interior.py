"""The interior-point backend: exact Newton steps by a Riccati recursion, for eq. 12–13.

The method (a compact relative of Ipopt that knows the problem's structure):

- **The references first.** If v_ref, ξ_ref already meet the terminal box they are the global
  optimum (the cost is zero there and positive elsewhere): one rollout decides it
  (:func:`.condensed.references_meet_box`).
- **Single shooting with the exact step.** The variables are only the scaled plan
  x_k = [v_k / v_ref,k; ξ_k] (2mN); the state follows from the exact modal step, so every
  iterate satisfies eq. 11 and only the terminal box eq. 13 is a nonlinear constraint, written
  with a slack: r(x) − s = 0, r = (z_N − target)/ε, −1 ≤ s ≤ 1.
- **Log barriers** on the bounds of x and s with primal–dual multipliers; μ decreases
  monotonically (Fiacco–McCormick, as Ipopt's default).
- **Exact Newton steps in O(N).** The Newton system of the barrier problem, with the exact
  Hessian (cost, barriers, and the curvature of the terminal constraint through the
  costates), reduced to the plan, is a linear–quadratic problem solved by the Riccati
  recursion of :mod:`.riccati` (compiled C). A non-convex system (a Cholesky pivot ≤ 0) is
  regularised by δI as in Ipopt's inertia correction.
- **Filter line search** (Wächter & Biegler 2006) with second-order corrections against the
  Maratos effect, and a fraction τ to the boundary.
- **Warm start** from the previous plan shifted to t_j, its terminal multipliers and a small μ.

Status (measured, see the README): in the closed loops of scenarios A, B and C
(``vicmpc sim ... --solver interior``) it finds 99.7–100 % of the solves with the reference's
tracking results, at medians of 0.1–2.5 ms; in the large transients of the benchmark's m = 6
sequences it needs 8–30 iterations of ~0.5 ms (Riccati factorisation ~0.19 ms, second
derivatives ~0.13 ms, the rest numpy). It is selectable, not the default, until it meets the
fast-solver bar everywhere.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..ocp import Horizon, Solution, initial_guess, plan_shift, shift_rows
from .condensed import finish, references_meet_box, scaled_plan
from .kernels import rollout_kernel
from .riccati import newton_kernel


@dataclass(frozen=True)
class InteriorSettings:
    """Settings of :class:`InteriorPointSolver`.

    Attributes:
        tol: convergence tolerance on the scaled KKT conditions (the box is [−1, 1]).
        max_iter: iteration cap.
        mu_cold: initial barrier parameter from the references.
        mu_warm: initial barrier parameter from a shifted previous plan.
        bound_push: how far a starting point is moved inside its bounds (relative).
        objective_curvature: the objective is scaled so that its median curvature is this.
        max_corrections: second-order corrections per iteration.
        warm_duals: warm-start the bound multipliers too (shifted like the plan), not only
            the terminal multipliers.
    """

    tol: float = 1e-8
    max_iter: int = 100
    mu_cold: float = 1e-1
    mu_warm: float = 1e-6
    bound_push: float = 1e-2
    objective_curvature: float = 10.0
    max_corrections: int = 4
    warm_duals: bool = True


@dataclass
class _Iterate:
    """Primal w = [x.ravel(); s] (2mN + 2m), terminal multipliers y (2m,), and the
    multipliers zl, zu of w's lower and upper bounds."""

    w: np.ndarray
    y: np.ndarray
    zl: np.ndarray
    zu: np.ndarray


class _Problem:
    """The scaled problem of one horizon: objective, bounds, terminal residual.

    The primal vector is w = [x.ravel(); s] with x the scaled plan (N, 2m) and s the slack of
    the terminal rows; its bounds are those of v/v_ref and ξ, and −1 ≤ s ≤ 1.
    """

    def __init__(self, horizon: Horizon, settings: InteriorSettings, compiled: bool):
        m, N = horizon.m, horizon.N
        plan = scaled_plan(horizon)
        self.shape = (N, 2 * m)
        self.nx = 2 * m * N
        self.eps, self.target = horizon.problem.eps, horizon.target
        self.scale, self.centre = plan.scale, plan.centre
        self.lower = np.concatenate([plan.lower.ravel(), -np.ones(2 * m)])
        self.upper = np.concatenate([plan.upper.ravel(), np.ones(2 * m)])
        positive = plan.weight[plan.weight > 0]
        median = float(np.median(positive)) if positive.size else 1.0
        self.weight = plan.weight * settings.objective_curvature / (2.0 * median)
        self.rollout = rollout_kernel(m, N, compiled)  # loaded with this horizon by the caller
        self.newton = newton_kernel(m, N, compiled)
        self.newton.load(horizon, self.scale)

    def plan(self, w: np.ndarray) -> np.ndarray:
        """The scaled plan x (N, 2m) of a primal vector (a view)."""
        return w[: self.nx].reshape(self.shape)

    def slack(self, w: np.ndarray) -> np.ndarray:
        return w[self.nx:]

    def objective(self, w: np.ndarray) -> float:
        return float(np.sum(self.weight * (self.plan(w) - self.centre) ** 2))

    def violation(self, w: np.ndarray) -> float:
        """θ = ‖r(x) − s‖₁ with r(x) = (z_N − target)/ε under the exact dynamics."""
        z_N = self.rollout.final(self.plan(w) * self.scale)
        return float(np.abs((z_N - self.target) / self.eps - self.slack(w)).sum())

    def barrier(self, w: np.ndarray, mu: float) -> float:
        """φ_μ: the objective plus the log barriers of all bounds (w strictly inside)."""
        distance = np.concatenate([w - self.lower, self.upper - w])
        if distance.min() <= 0.0:
            return np.inf
        return self.objective(w) - mu * float(np.log(distance).sum())


class _KktError:
    """Ipopt's scaled optimality error of the barrier problem at one iterate, as a function
    of μ (μ = 0: of the NLP itself); the pieces are computed once."""

    def __init__(self, problem: _Problem, it: _Iterate, grad_w: np.ndarray, c: np.ndarray):
        dual_scale = max(1.0, (np.abs(it.zl).sum() + np.abs(it.zu).sum() + np.abs(it.y).sum())
                         / (100.0 * (2 * it.zl.size + it.y.size)))
        self.scale = dual_scale
        self.stationarity = float(np.abs(grad_w - it.zl + it.zu).max())
        self.products = np.concatenate([it.zl * (it.w - problem.lower),
                                        it.zu * (problem.upper - it.w)])
        self.feasibility = float(np.abs(c).max())

    def __call__(self, mu: float) -> float:
        complementarity = float(np.abs(self.products - mu).max())
        return max(self.stationarity / self.scale, self.feasibility,
                   complementarity / self.scale)


class _Filter:
    """The (θ, φ) pairs a trial point must not be dominated by (Wächter & Biegler 2006)."""

    def __init__(self):
        self._theta: list[float] = []
        self._phi: list[float] = []

    def add(self, theta: float, phi: float) -> None:
        self._theta.append(theta)
        self._phi.append(phi)

    def dominates(self, theta: float, phi: float) -> bool:
        if not self._theta:
            return False
        return bool(np.any((theta >= np.asarray(self._theta)) & (phi >= np.asarray(self._phi))))


class InteriorPointSolver:
    """Primal–dual interior point with Riccati-based Newton steps (module docstring).

    Args:
        max_wall_s: hard wall-time limit per solve in [s]; past it the solve is not found.
        settings: tolerances, starting rules and scaling.
        compiled: use compiled kernels (falls back to CasADi's virtual machine).
    """

    name = "interior"

    def __init__(self, max_wall_s: float = 1.0, settings: InteriorSettings | None = None,
                 compiled: bool = True):
        self.max_wall_s = float(max_wall_s)
        self.settings = settings or InteriorSettings()
        self.compiled = compiled
        self._last: tuple[Solution, _Iterate] | None = None  # last plan, its final iterate

    def build(self, m: int, N: int) -> None:
        """Build and compile the kernels of this shape (cached; outside the wall-time limit)."""
        rollout_kernel(m, N, self.compiled)
        newton_kernel(m, N, self.compiled)

    def solve(self, horizon: Horizon, warm: Solution | None = None) -> Solution:
        """Solve the prepared problem, warm-started from the shifted previous plan if given."""
        self.build(horizon.m, horizon.N)
        start = time.perf_counter()  # the one-time kernel build is not part of a solve
        rollout = rollout_kernel(horizon.m, horizon.N, self.compiled)
        rollout.load(horizon)
        if references_meet_box(rollout, horizon):
            return self._result(horizon, np.hstack([horizon.v_ref, horizon.problem.xi_ref]),
                                True, "Solve_Succeeded", 0, start, None)
        problem = _Problem(horizon, self.settings, self.compiled)
        previous = self._last[1] if self._last is not None and warm is self._last[0] else None
        mu = self.settings.mu_warm if previous is not None else self.settings.mu_cold
        it = self._starting_point(horizon, problem, warm, previous, mu)
        status, converged, iterations = "Maximum_Iterations_Exceeded", False, 0
        filter_ = _Filter()
        theta_bounds: tuple[float, float] | None = None
        delta = 0.0
        kernel = problem.newton
        for iterations in range(1, self.settings.max_iter + 1):
            if time.perf_counter() - start > self.max_wall_s:
                status = "Maximum_WallTime_Exceeded"
                break
            kernel.x[:] = problem.plan(it.w)
            kernel.lam_N[:] = it.y / problem.eps
            kernel.derivatives()
            c = (kernel.z_N - problem.target) / problem.eps - problem.slack(it.w)
            grad_cost = 2.0 * problem.weight * (problem.plan(it.w) - problem.centre)
            grad_w = np.concatenate([(grad_cost + kernel.gradient).ravel(), -it.y])
            kkt = _KktError(problem, it, grad_w, c)
            if kkt(0.0) <= self.settings.tol:
                status, converged = "Solve_Succeeded", True
                break
            while mu > self.settings.tol / 10.0 and kkt(mu) <= 10.0 * mu:
                mu = max(self.settings.tol / 10.0, min(0.2 * mu, mu**1.5))
                filter_ = _Filter()
            step, delta = self._newton_step(problem, it, grad_cost, c, mu, delta)
            theta = float(np.abs(c).sum())
            if theta_bounds is None:
                theta_bounds = (1e4 * max(1.0, theta), 1e-4 * max(1.0, theta))
            it = self._line_search(problem, it, step, c, mu, filter_, theta_bounds)
        return self._result(horizon, problem.plan(it.w) * problem.scale, converged, status,
                            iterations, start, it)

    def _starting_point(self, horizon, problem, warm, previous, mu) -> _Iterate:
        """The shifted plan (or the references) strictly inside the bounds; the previous
        solve's multipliers shifted alike, else μ / distance."""
        push = self.settings.bound_push
        v0, xi0 = initial_guess(horizon, warm)
        x = np.hstack([v0 / horizon.v_ref, xi0]).ravel()
        z_N = problem.rollout.final(x.reshape(problem.shape) * problem.scale)
        w = np.concatenate([x, (z_N - problem.target) / problem.eps])
        lower, upper = problem.lower, problem.upper
        margin = push * np.minimum(np.maximum(1.0, np.abs(lower)), upper - lower)
        w = np.clip(w, lower + margin, upper - margin)
        zl, zu = mu / (w - lower), mu / (upper - w)
        if previous is None:
            return _Iterate(w=w, y=np.zeros(problem.eps.size), zl=zl, zu=zu)
        y = previous.y.copy()
        if self.settings.warm_duals:
            shift = plan_shift(horizon, warm)

            def shifted(z):
                return np.concatenate([shift_rows(problem.plan(z), shift).ravel(),
                                       problem.slack(z)])

            zl = np.maximum(shifted(previous.zl), 1e-3 * zl)
            zu = np.maximum(shifted(previous.zu), 1e-3 * zu)
        return _Iterate(w=w, y=y, zl=zl, zu=zu)

    def _newton_step(self, problem, it, grad_cost, c, mu, delta_last):
        """The primal–dual Newton step (a dict of its pieces) and the δ used."""
        kernel, eps, nx = problem.newton, problem.eps, problem.nx
        d_lower, d_upper = it.w - problem.lower, problem.upper - it.w
        sigma = it.zl / d_lower + it.zu / d_upper
        barrier_gradient = mu / d_upper - mu / d_lower
        sigma_s = sigma[nx:]
        r_s = -it.y + barrier_gradient[nx:]
        kernel.r[:] = grad_cost + problem.plan(barrier_gradient)
        kernel.P_N[:] = sigma_s / eps**2
        kernel.p_N[:] = (it.y + sigma_s * c + r_s) / eps
        hessian = 2.0 * problem.weight + problem.plan(sigma)
        # inertia correction: δ = 0 first unless the last step needed one
        delta = delta_last / 3.0 if delta_last > 1e-8 else 0.0
        while True:
            kernel.R[:] = hessian + delta
            if kernel.solve() > 0.0 or delta > 1e20:
                break
            delta = max(delta_last / 3.0, 1e-8) if delta == 0.0 else 8.0 * delta
        step = {"gradient": np.concatenate([kernel.r.ravel(), r_s + it.y]), "r_s": r_s,
                "sigma_s": sigma_s, "mu": mu, "d_lower": d_lower, "d_upper": d_upper}
        step["dw"] = self._primal_direction(problem, c)
        step["dy"] = sigma_s * problem.slack(step["dw"]) + r_s
        step["dzl"] = mu / d_lower - it.zl - it.zl / d_lower * step["dw"]
        step["dzu"] = mu / d_upper - it.zu + it.zu / d_upper * step["dw"]
        return step, delta

    @staticmethod
    def _primal_direction(problem, c) -> np.ndarray:
        """[δx; δs] from the kernel's last Riccati solve (δs = δz_N/ε + c)."""
        kernel = problem.newton
        return np.concatenate([kernel.dx.ravel(), kernel.dz_N / problem.eps + c])

    def _line_search(self, problem, it, step, c, mu, filter_, theta_bounds) -> _Iterate:
        """Filter line search with second-order corrections; returns the next iterate."""
        theta_max, theta_min = theta_bounds
        tau = max(0.99, 1.0 - mu)
        theta, phi = float(np.abs(c).sum()), problem.barrier(it.w, mu)
        dw = step["dw"]
        slope = float(step["gradient"] @ dw)  # ∇φ_μ · d

        distance = np.concatenate([step["d_lower"], step["d_upper"]])

        def primal_limit(d):
            return _max_step(distance, np.concatenate([d, -d]), tau)

        def acceptable(w, alpha):
            """(accepted, f-type): the filter's test (Wächter & Biegler 2006, §2.3)."""
            theta_t, phi_t = problem.violation(w), problem.barrier(w, mu)
            if not np.isfinite(phi_t) or theta_t > theta_max:
                return False, False
            if filter_.dominates(theta_t, phi_t):
                return False, False
            if slope < 0.0 and alpha * (-slope) ** 2.3 > theta**1.1 and theta <= theta_min:
                return phi_t <= phi + 1e-8 * alpha * slope, True
            return theta_t <= (1.0 - 1e-5) * theta or phi_t <= phi - 1e-8 * theta, False

        alpha_max = primal_limit(dw)
        alpha = alpha_max
        w = it.w + alpha * dw
        accepted, f_type = acceptable(w, alpha)
        if not accepted:  # second-order corrections: same factors, corrected residual
            kernel, c_soc = problem.newton, alpha_max * c
            for _ in range(self.settings.max_corrections):
                z_N = problem.rollout.final(problem.plan(w) * problem.scale)
                c_soc = c_soc + (z_N - problem.target) / problem.eps - problem.slack(w)
                kernel.p_N[:] = (it.y + step["sigma_s"] * c_soc + step["r_s"]) / problem.eps
                kernel.resolve()
                dw_soc = self._primal_direction(problem, c_soc)
                alpha_soc = primal_limit(dw_soc)
                w = it.w + alpha_soc * dw_soc
                accepted, f_type = acceptable(w, alpha_max)
                if accepted or alpha_soc < 0.5 * alpha_max:
                    break
        while not accepted and alpha > 1e-10:
            alpha *= 0.5
            w = it.w + alpha * dw
            accepted, f_type = acceptable(w, alpha)
        if not f_type:
            filter_.add((1.0 - 1e-5) * theta, phi - 1e-8 * theta)
        alpha_dual = _max_step(np.concatenate([it.zl, it.zu]),
                               np.concatenate([step["dzl"], step["dzu"]]), tau)
        d_lower, d_upper = w - problem.lower, problem.upper - w
        # keep the bound multipliers within a factor of μ / distance (Ipopt's κ_Σ = 1e10)
        zl = np.clip(it.zl + alpha_dual * step["dzl"], mu / (1e10 * d_lower), 1e10 * mu / d_lower)
        zu = np.clip(it.zu + alpha_dual * step["dzu"], mu / (1e10 * d_upper), 1e10 * mu / d_upper)
        return _Iterate(w=w, y=it.y + alpha * step["dy"], zl=zl, zu=zu)

    def _result(self, horizon, u, converged, status, iterations, start, iterate) -> Solution:
        solution = finish(horizon, u, solver=self.name, converged=converged, status=status,
                          iterations=iterations, start=start, max_wall_s=self.max_wall_s,
                          compiled=self.compiled)
        self._last = (solution, iterate) if iterate is not None else None
        return solution


def _max_step(distance: np.ndarray, step: np.ndarray, tau: float) -> float:
    """Largest α ≤ 1 with distance + α·step ≥ (1 − τ)·distance (fraction to the boundary)."""
    shrinking = step < 0.0
    if not shrinking.any():
        return 1.0
    return float(min(1.0, (-tau * distance[shrinking] / step[shrinking]).min()))
