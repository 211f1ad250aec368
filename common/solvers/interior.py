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
from .kernels import RolloutKernel, rollout_kernel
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
    adaptive_mu: bool = False


@dataclass
class _Iterate:
    """Primal w = [x.ravel(); s] (2mN + 2m), terminal multipliers y (2m,), and the
    multipliers zl, zu of w's lower and upper bounds."""

    w: np.ndarray
    y: np.ndarray
    zl: np.ndarray
    zu: np.ndarray


@dataclass
class _Step:
    """A primal–dual Newton step and what the line search reuses of its system.

    Attributes:
        dw, dy, dzl, dzu: the directions of w, y, zl, zu.
        slope: ∇φ_μ · dw, the barrier function's directional derivative.
        c: the terminal residual r(x) − s the step was computed at.
        r_s, sigma_s: the slack rows of the barrier gradient and of Σ (for corrections).
        d_lower, d_upper: w − lower and upper − w at the iterate.
    """

    dw: np.ndarray
    dy: np.ndarray
    dzl: np.ndarray
    dzu: np.ndarray
    slope: float
    c: np.ndarray
    r_s: np.ndarray
    sigma_s: np.ndarray
    d_lower: np.ndarray
    d_upper: np.ndarray


class _Problem:
    """The scaled problem of one horizon: objective, bounds, terminal residual.

    The primal vector is w = [x.ravel(); s] with x the scaled plan (N, 2m) and s the slack of
    the terminal rows; its bounds are those of v/v_ref and ξ, and −1 ≤ s ≤ 1. Everything
    per variable is flat (the hot loop avoids reshapes and concatenations).
    """

    def __init__(self, horizon: Horizon, settings: InteriorSettings, compiled: bool,
                 rollout: RolloutKernel):
        m, N = horizon.m, horizon.N
        plan = scaled_plan(horizon)
        self.shape = (N, 2 * m)
        self.nx = 2 * m * N
        self.eps, self.target = horizon.problem.eps, horizon.target
        self.scale = plan.scale
        self.centre = plan.centre.ravel()
        ones = np.ones(2 * m)
        self.lower = np.concatenate([plan.lower.ravel(), -ones])
        self.upper = np.concatenate([plan.upper.ravel(), ones])
        weight = plan.weight.ravel()
        positive = weight[weight > 0]
        median = float(np.median(positive)) if positive.size else 1.0
        self.weight = weight * (settings.objective_curvature / (2.0 * median))
        self.rollout = rollout  # loaded with this horizon by the caller
        self.newton = newton_kernel(m, N, compiled)
        self.newton.load(horizon, self.scale)

    def plan(self, w: np.ndarray) -> np.ndarray:
        """The scaled plan x (N, 2m) of a primal vector (a view)."""
        return w[: self.nx].reshape(self.shape)

    def slack(self, w: np.ndarray) -> np.ndarray:
        return w[self.nx:]

    def objective(self, w: np.ndarray) -> float:
        d = w[: self.nx] - self.centre
        return float(d @ (self.weight * d))

    def residual(self, w: np.ndarray) -> np.ndarray:
        """c = r(x) − s with r(x) = (z_N − target)/ε under the exact dynamics."""
        z_N = self.rollout.final(self.plan(w) * self.scale)
        return (z_N - self.target) / self.eps - w[self.nx:]

    def violation(self, w: np.ndarray) -> float:
        """θ = ‖r(x) − s‖₁."""
        return float(np.abs(self.residual(w)).sum())

    def barrier(self, w: np.ndarray, mu: float) -> float:
        """φ_μ: the objective plus the log barriers of all bounds (w strictly inside).

        One logarithm per variable: log d_l + log d_u = log(d_l d_u), and d_l + d_u > 0
        means the product is ≤ 0 exactly when w is on or outside a bound.
        """
        product = (w - self.lower) * (self.upper - w)
        if product.min() <= 0.0:
            return np.inf
        return self.objective(w) - mu * float(np.log(product).sum())


class _KktError:
    """Ipopt's scaled optimality error of the barrier problem at one iterate, as a function
    of μ (μ = 0: of the NLP itself); the pieces are computed once."""

    def __init__(self, it: _Iterate, d_lower: np.ndarray, d_upper: np.ndarray,
                 dual_residual: np.ndarray, c: np.ndarray):
        total = it.zl.sum() + it.zu.sum() + np.abs(it.y).sum()  # zl, zu > 0
        self.scale = max(1.0, total / (100.0 * (2 * it.zl.size + it.y.size)))
        self.stationarity = float(np.abs(dual_residual).max())
        self.lower_products = it.zl * d_lower
        self.upper_products = it.zu * d_upper
        self.feasibility = float(np.abs(c).max())

    def __call__(self, mu: float) -> float:
        complementarity = max(float(np.abs(self.lower_products - mu).max()),
                              float(np.abs(self.upper_products - mu).max()))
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
        problem = _Problem(horizon, self.settings, self.compiled, rollout)
        previous = self._last[1] if self._last is not None and warm is self._last[0] else None
        mu = self.settings.mu_warm if previous is not None else self.settings.mu_cold
        it = self._starting_point(horizon, problem, warm, previous, mu)
        status, converged, iterations = "Maximum_Iterations_Exceeded", False, 0
        filter_ = _Filter()
        theta_bounds: tuple[float, float] | None = None
        delta = 0.0
        kernel, nx, tol = problem.newton, problem.nx, self.settings.tol
        free, history, mu_start = self.settings.adaptive_mu and previous is not None, [], mu
        for iterations in range(1, self.settings.max_iter + 1):
            if time.perf_counter() - start > self.max_wall_s:
                status = "Maximum_WallTime_Exceeded"
                break
            x = problem.plan(it.w)
            kernel.x[:] = x
            np.divide(it.y, problem.eps, out=kernel.lam_N)
            kernel.derivatives()
            c = (kernel.z_N - problem.target) / problem.eps - problem.slack(it.w)
            grad_cost = 2.0 * problem.weight * (it.w[:nx] - problem.centre)
            d_lower, d_upper = it.w - problem.lower, problem.upper - it.w
            dual_residual = it.zu - it.zl
            dual_residual[:nx] += grad_cost + kernel.gradient.ravel()
            dual_residual[nx:] -= it.y
            kkt = _KktError(it, d_lower, d_upper, dual_residual, c)
            kkt0 = kkt(0.0)
            if kkt0 <= tol:
                status, converged = "Solve_Succeeded", True
                break
            if free and (delta > 0.0 or (len(history) >= 4 and kkt0 > 0.9 * history[-4])):
                # non-convex, or no progress: the monotone mode from the starting μ
                free, mu, filter_ = False, mu_start, _Filter()
            if free:
                history.append(kkt0)
                mu_next, delta = self._probe_mu(problem, it, grad_cost, c, delta, d_lower,
                                                d_upper, kkt)
                if mu_next != mu:
                    filter_ = _Filter()
                mu = mu_next
            else:
                while mu > tol / 10.0 and kkt(mu) <= 10.0 * mu:
                    mu = max(tol / 10.0, min(0.2 * mu, mu**1.5))
                    filter_ = _Filter()
            step, delta = self._newton_step(problem, it, grad_cost, c, mu, delta,
                                            d_lower, d_upper, refactor=not free)
            theta = float(np.abs(c).sum())
            if theta_bounds is None:
                theta_bounds = (1e4 * max(1.0, theta), 1e-4 * max(1.0, theta))
            it = self._line_search(problem, it, step, theta, mu, filter_, theta_bounds)
        return self._result(horizon, problem.plan(it.w) * problem.scale, converged, status,
                            iterations, start, it)

    def _starting_point(self, horizon, problem, warm, previous, mu) -> _Iterate:
        """The shifted plan (or the references) strictly inside the bounds; the previous
        solve's multipliers shifted alike, else μ / distance."""
        push = self.settings.bound_push
        v0, xi0 = initial_guess(horizon, warm)
        x = np.hstack([v0 / horizon.v_ref, xi0])
        z_N = problem.rollout.final(x * problem.scale)
        w = np.concatenate([x.ravel(), (z_N - problem.target) / problem.eps])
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

    def _probe_mu(self, problem, it, grad_cost, c, delta_last, d_lower, d_upper, kkt):
        """Mehrotra's probing: factor, take the affine (μ = 0) step, μ = σ μ_avg with
        σ = (μ_aff / μ_avg)³. Leaves the factorisation in the kernel; returns (μ, δ)."""
        step, delta = self._newton_step(problem, it, grad_cost, c, 0.0, delta_last, d_lower,
                                        d_upper)
        alpha_p = _max_step(d_lower, d_upper, step.dw, 1.0)
        alpha_d = min(_max_step(it.zl, None, step.dzl, 1.0), _max_step(it.zu, None, step.dzu, 1.0))
        n = d_lower.size
        mu_avg = _average_complementarity(kkt)
        mu_aff = (float((it.zl + alpha_d * step.dzl) @ (d_lower + alpha_p * step.dw))
                  + float((it.zu + alpha_d * step.dzu) @ (d_upper - alpha_p * step.dw))) / (2 * n)
        sigma = min(1.0, (max(mu_aff, 0.0) / mu_avg) ** 3)
        return max(self.settings.tol / 10.0, sigma * mu_avg), delta

    def _newton_step(self, problem, it, grad_cost, c, mu, delta_last, d_lower, d_upper,
                     refactor=True):
        """The primal–dual Newton step and the δ used."""
        kernel, eps, nx = problem.newton, problem.eps, problem.nx
        sigma_lower, sigma_upper = it.zl / d_lower, it.zu / d_upper
        sigma = sigma_lower + sigma_upper
        barrier_gradient = mu / d_upper - mu / d_lower
        sigma_s = sigma[nx:]
        r_s = barrier_gradient[nx:] - it.y
        np.add(grad_cost, barrier_gradient[:nx], out=kernel.r.reshape(-1))
        np.divide(sigma_s, eps**2, out=kernel.P_N)
        kernel.p_N[:] = (it.y + sigma_s * c + r_s) / eps
        hessian = (2.0 * problem.weight + sigma[:nx]).reshape(problem.shape)
        # inertia correction: δ = 0 first unless the last step needed one
        if refactor:
            delta = delta_last / 3.0 if delta_last > 1e-8 else 0.0
            while True:
                np.add(hessian, delta, out=kernel.R)
                if kernel.solve() > 0.0 or delta > 1e20:
                    break
                delta = max(delta_last / 3.0, 1e-8) if delta == 0.0 else 8.0 * delta
        else:
            delta = delta_last
            kernel.resolve()
        dw = self._primal_direction(problem, c)
        gradient = np.concatenate([kernel.r.ravel(), r_s + it.y])
        step = _Step(dw=dw, dy=sigma_s * dw[nx:] + r_s,
                     dzl=mu / d_lower - it.zl - sigma_lower * dw,
                     dzu=mu / d_upper - it.zu + sigma_upper * dw,
                     slope=float(gradient @ dw), c=c, r_s=r_s, sigma_s=sigma_s,
                     d_lower=d_lower, d_upper=d_upper)
        return step, delta

    @staticmethod
    def _primal_direction(problem, c) -> np.ndarray:
        """[δx; δs] from the kernel's last Riccati solve (δs = δz_N/ε + c)."""
        kernel = problem.newton
        return np.concatenate([kernel.dx.ravel(), kernel.dz_N / problem.eps + c])

    def _line_search(self, problem, it, step, theta, mu, filter_, theta_bounds) -> _Iterate:
        """Filter line search with second-order corrections; returns the next iterate.

        ``theta`` is ‖c‖₁ at the current iterate."""
        theta_max, theta_min = theta_bounds
        tau = max(0.99, 1.0 - mu)
        phi = problem.barrier(it.w, mu)
        dw, slope = step.dw, step.slope

        def acceptable(w, alpha):
            """(accepted, f-type): the filter's test (Wächter & Biegler 2006, §2.3)."""
            phi_t = problem.barrier(w, mu)
            if not np.isfinite(phi_t):
                return False, False
            theta_t = problem.violation(w)
            if theta_t > theta_max or filter_.dominates(theta_t, phi_t):
                return False, False
            if slope < 0.0 and alpha * min(-slope, 1e100) ** 2.3 > theta**1.1 \
                    and theta <= theta_min:
                return phi_t <= phi + 1e-8 * alpha * slope, True
            return theta_t <= (1.0 - 1e-5) * theta or phi_t <= phi - 1e-8 * theta, False

        alpha_max = _max_step(step.d_lower, step.d_upper, dw, tau)
        alpha = alpha_max
        w = it.w + alpha * dw
        accepted, f_type = acceptable(w, alpha)
        if not accepted:  # second-order corrections: same factors, corrected residual
            kernel, c_soc = problem.newton, alpha_max * step.c
            for _ in range(self.settings.max_corrections):
                c_soc = c_soc + problem.residual(w)
                kernel.p_N[:] = (it.y + step.sigma_s * c_soc + step.r_s) / problem.eps
                kernel.resolve()
                dw_soc = self._primal_direction(problem, c_soc)
                alpha_soc = _max_step(step.d_lower, step.d_upper, dw_soc, tau)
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
        alpha_dual = min(_max_step(it.zl, None, step.dzl, tau),
                         _max_step(it.zu, None, step.dzu, tau))
        # keep the bound multipliers within a factor of μ / distance (Ipopt's κ_Σ = 1e10)
        zl = _within(it.zl + alpha_dual * step.dzl, mu / (w - problem.lower))
        zu = _within(it.zu + alpha_dual * step.dzu, mu / (problem.upper - w))
        return _Iterate(w=w, y=it.y + alpha * step.dy, zl=zl, zu=zu)

    def _result(self, horizon, u, converged, status, iterations, start, iterate) -> Solution:
        solution = finish(horizon, u, solver=self.name, converged=converged, status=status,
                          iterations=iterations, start=start, max_wall_s=self.max_wall_s,
                          compiled=self.compiled)
        self._last = (solution, iterate) if iterate is not None else None
        return solution


def _within(z: np.ndarray, central: np.ndarray, factor: float = 1e10) -> np.ndarray:
    """z clipped to [central / factor, factor · central] (in place)."""
    np.maximum(z, central / factor, out=z)
    return np.minimum(z, factor * central, out=z)


def _average_complementarity(kkt: _KktError) -> float:
    return (float(kkt.lower_products.sum()) + float(kkt.upper_products.sum())) / (
        2 * kkt.lower_products.size)


def _max_step(d_lower: np.ndarray, d_upper: np.ndarray | None, step: np.ndarray,
              tau: float) -> float:
    """Largest α ≤ 1 keeping d_lower + α·step ≥ (1 − τ)·d_lower and (if ``d_upper`` is
    given) d_upper − α·step ≥ (1 − τ)·d_upper: the fraction to the boundary.

    Branch-free: the most negative step/distance ratio limits α (d > 0 throughout)."""
    fastest = -float((np.minimum(step, 0.0) / d_lower).min())
    if d_upper is not None:
        fastest = max(fastest, float((np.maximum(step, 0.0) / d_upper).max()))
    return 1.0 if fastest <= tau else tau / fastest
