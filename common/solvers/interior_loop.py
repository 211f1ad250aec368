"""One start of the interior point of :mod:`.interior`: its iterations, in Python or in C.

From an iterate and its μ, an iteration evaluates the derivatives and the KKT error on the
:class:`.iteration_kernel.IterationKernel`, decreases μ monotonically (Fiacco–McCormick),
factors the Newton system with an inertia correction in the manner of Ipopt's
(:func:`_factor`) and moves to the next iterate by a filter line search with second-order
corrections (:func:`_line_search`, Wächter & Biegler 2006). With the hand-written kernels
the same loop runs in C (``vicmpc_solve``), taking the same decisions bit for bit
(``tests/test_native.py``); :func:`iterate` runs one or the other.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .boundary import KKT, STEP, VALUES
from .iteration_kernel import IterationKernel


@dataclass
class Iterate:
    """Primal w = [x.ravel(); s] (2mN + 2m), terminal multipliers y (2m,), and the
    multipliers zl, zu of w's lower and upper bounds (a start, or a solve's last iterate)."""

    w: np.ndarray
    y: np.ndarray
    zl: np.ndarray
    zu: np.ndarray


class _KktError:
    """Ipopt's scaled optimality error of the barrier problem, as a function of μ (μ = 0: of
    the NLP itself), from the kernel's scalars at the evaluated iterate; ``theta`` = ‖c‖₁."""

    def __init__(self, kkt: np.ndarray, n_bounds: int, n_multipliers: int):
        values = kkt.tolist()
        self.stationarity, self.feasibility = values[KKT.stationarity], values[KKT.feasibility]
        self.theta = values[KKT.theta]
        self.product_min, self.product_max = values[KKT.product_min], values[KKT.product_max]
        self.scale = max(1.0, values[KKT.multiplier_sum]
                         / (100.0 * (2 * n_bounds + n_multipliers)))

    def __call__(self, mu: float) -> float:
        complementarity = max(self.product_max - mu, mu - self.product_min)
        return max(self.stationarity / self.scale, self.feasibility,
                   complementarity / self.scale)


class _Filter:
    """The (θ, φ) pairs a trial point must not be dominated by (Wächter & Biegler 2006)."""

    def __init__(self):
        self._pairs: list[tuple[float, float]] = []

    def add(self, theta: float, phi: float) -> None:
        self._pairs.append((theta, phi))

    def dominates(self, theta: float, phi: float) -> bool:
        return any(theta >= t and phi >= p for t, p in self._pairs)


def iterate(kernel: IterationKernel, begin: tuple[Iterate, float], start: float, max_iter: int,
            wall_s: float, *, tol: float, max_corrections: int, in_c: bool):
    """At most ``max_iter`` interior-point iterations from an iterate and its μ, until
    ``wall_s`` in [s] after ``start``, to the tolerance ``tol`` with at most
    ``max_corrections`` second-order corrections an iteration; in C (``vicmpc_solve``) if
    ``in_c`` and the kernel is the hand-written one. Returns (last iterate, converged,
    status, iterations). The iterate lives in the kernel's arrays (``w``, ``y``, ``zl``,
    ``zu``) while it runs."""
    first, mu = begin
    kernel.w[:], kernel.y[:], kernel.zl[:], kernel.zu[:] = first.w, first.y, first.zl, first.zu
    if in_c and kernel.native:
        status, iterations, _ = kernel.solve(
            mu, max_iter, wall_s - (time.perf_counter() - start), tol, max_corrections)
        return _snapshot(kernel), status == "Solve_Succeeded", status, iterations
    status, converged, iterations = "Maximum_Iterations_Exceeded", False, 0
    filter_ = _Filter()
    theta_bounds: tuple[float, float] | None = None
    delta = 0.0
    parts: tuple[float, float] | None = None  # the iterate's objective and barrier
    for iterations in range(1, max_iter + 1):
        if time.perf_counter() - start > wall_s:
            status = "Maximum_WallTime_Exceeded"
            break
        kernel.evaluate()
        kkt = _KktError(kernel.kkt, kernel.w.size, kernel.y.size)
        if kkt(0.0) <= tol:
            status, converged = "Solve_Succeeded", True
            break
        while mu > tol / 10.0 and kkt(mu) <= 10.0 * mu:
            mu = max(tol / 10.0, min(0.2 * mu, mu**1.5))
            filter_ = _Filter()
        delta = _factor(kernel, mu, delta)
        if theta_bounds is None:
            theta_bounds = (1e4 * max(1.0, kkt.theta), 1e-4 * max(1.0, kkt.theta))
        parts = _line_search(kernel, parts, kkt.theta, mu, filter_, theta_bounds,
                             max_corrections)
    return _snapshot(kernel), converged, status, iterations


def _snapshot(kernel: IterationKernel) -> Iterate:
    return Iterate(w=kernel.w.copy(), y=kernel.y.copy(), zl=kernel.zl.copy(),
                   zu=kernel.zu.copy())


def _factor(kernel: IterationKernel, mu: float, delta_last: float) -> float:
    """Factor and solve the Newton system, with an inertia correction in the manner of
    Ipopt's: δ = δ_last / 3 first (0 if the last iteration needed none), then, while a
    pivot fails, δ grows by at least what the failed pivot lacks (and at least × 2).
    Returns the δ used."""
    tau = max(0.99, 1.0 - mu)
    delta = delta_last / 3.0 if delta_last > 1e-8 else 0.0
    while True:
        pivot = kernel.newton(mu, delta, tau)
        if pivot > 0.0 or delta > 1e20:
            return delta
        lacking = 1.25 * -pivot if np.isfinite(pivot) else 7.0 * delta
        delta = max(2.0 * delta, delta + lacking, 1e-8)


def _line_search(kernel: IterationKernel, parts, theta, mu, filter_, theta_bounds,
                 max_corrections: int) -> tuple[float, float] | None:
    """Filter line search with second-order corrections on the kernel's last step; moves
    the kernel's iterate to the accepted point and returns its (objective, barrier),
    from which φ_μ = objective + μ · barrier for any μ (None if no trial was accepted).
    ``parts`` is that pair at the current iterate if known, ``theta`` its ‖c‖₁."""
    theta_max, theta_min = theta_bounds
    tau = max(0.99, 1.0 - mu)
    info = kernel.step_info.tolist()
    slope, alpha_max = info[STEP.slope], info[STEP.alpha_primal]
    alpha_dual = info[STEP.alpha_dual]
    dw, w = kernel.dw, kernel.w
    if parts is not None and np.isfinite(parts[1]):
        phi_here = parts[0] + mu * parts[1]
    else:
        kernel.w_trial[:] = w
        phi_here = kernel.trial(mu)[0]

    def acceptable(alpha):
        """(accepted, f-type) of ``kernel.w_trial``: the filter's test (Wächter &
        Biegler 2006, §2.3)."""
        phi_t, theta_t = kernel.trial(mu)
        if not np.isfinite(phi_t) or theta_t > theta_max:
            return False, False
        if filter_.dominates(theta_t, phi_t):
            return False, False
        if slope < 0.0 and alpha * min(-slope, 1e100) ** 2.3 > theta**1.1 \
                and theta <= theta_min:
            return phi_t <= phi_here + 1e-8 * alpha * slope, True
        return theta_t <= (1.0 - 1e-5) * theta or phi_t <= phi_here - 1e-8 * theta, False

    def trial_point(alpha, direction):
        np.multiply(direction, alpha, out=kernel.w_trial)
        kernel.w_trial += w

    alpha = alpha_max
    trial_point(alpha, dw)
    accepted, f_type = acceptable(alpha)
    if not accepted:  # second-order corrections: same factors, corrected residual
        c_soc = alpha_max * kernel.c
        for _ in range(max_corrections):
            c_soc = c_soc + kernel.c_trial
            kernel.again(mu, tau, c_soc)
            alpha_soc = float(kernel.correction_info[STEP.alpha_primal])
            trial_point(alpha_soc, kernel.correction[0])
            accepted, f_type = acceptable(alpha_max)
            if accepted or alpha_soc < 0.5 * alpha_max:
                break
    while not accepted and alpha > 1e-10:
        alpha *= 0.5
        trial_point(alpha, dw)
        accepted, f_type = acceptable(alpha)
    if not f_type:
        filter_.add((1.0 - 1e-5) * theta, phi_here - 1e-8 * theta)
    values = kernel.trial_values
    accepted_parts = ((float(values[VALUES.objective]), float(values[VALUES.barrier]))
                      if accepted else None)
    kernel.accept(alpha, alpha_dual, mu)
    return accepted_parts
