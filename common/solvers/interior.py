"""The fast backend (``--solver fast``): an interior point for eq. 12–13 whose exact Newton
steps are solved by a Riccati recursion.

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
- **Warm start** from the previous plan shifted to t_j, its multipliers and a small μ.
- **Several starts** (:data:`.starts.MULTISTART`). The problem is not convex: in the
  transient the central path from the references may end in a worse local optimum than
  FATROP's (:mod:`.fatrop`, the yardstick) or Ipopt's, and a warm start stays in the basin of
  the previous plan after another one has become better. Other starts reach other optima:
  from the references with other first barriers μ_0 and objective scalings, and from the
  shifted plan re-centred (a larger μ_0, multipliers μ / distance instead of the previous
  ones); the lowest cost found is kept (:class:`.starts.InteriorSettings`). While no start
  has found a plan, the rescue starts follow (:data:`.starts.REFERENCE_STARTS`); the starts
  that only look for a lower cost end within a share of the wall-time limit
  (``improve_within``), so they never make a found plan late, and the first plan found can
  be handed on before they run (``on_plan``).
- **Compiled iterations.** One iteration is a few calls of compiled code (:mod:`.iteration`:
  derivatives and KKT error; the Newton step; trial points; the step to the next iterate),
  hand-written C where a compiler is present (:mod:`.native`), with the control flow (μ
  update, inertia correction, filter) in :func:`.interior_loop.iterate`. With the
  hand-written kernels that loop runs in C as well (``vicmpc_solve``), taking the same
  decisions bit for bit (``tests/test_native.py``).

``vicmpc bench mpc`` measures it against Ipopt and FATROP on the same problems; the README
gives the figures.
"""

from __future__ import annotations

import time

import numpy as np

from ..horizon import Horizon
from ..solution import OnPlan, Solution
from .condensed import finish, references_meet_box, scaled_plan
from .interior_loop import Iterate, iterate
from .iteration_kernel import iteration_kernel
from .kernels import rollout_kernel
from .starts import InteriorSettings, runs, starting_point


class _Problem:
    """The scaled problem of one horizon, for the iteration kernel (:meth:`load`).

    The primal vector is w = [x.ravel(); s] with x the scaled plan (N, 2m) and s the slack of
    the terminal rows; its bounds are those of v/v_ref and ξ, and −1 ≤ s ≤ 1; the objective
    is Σ weight (x − centre)², scaled so that its median curvature is ``curvature``.
    """

    def __init__(self, horizon: Horizon, compiled: bool, curvature: float):
        m, N = horizon.m, horizon.N
        plan = scaled_plan(horizon)
        self.shape = (N, 2 * m)
        self.nx = 2 * m * N
        self.eps, self.target = horizon.problem.eps, horizon.target
        self.scale = plan.scale
        ones = np.ones(2 * m)
        self.lower = np.concatenate([plan.lower.ravel(), -ones])
        self.upper = np.concatenate([plan.upper.ravel(), ones])
        weight = plan.weight.ravel()
        median = _median(weight[weight > 0])
        #: the objective's factor (multipliers scale with it)
        self.objective_scale = curvature / (2.0 * median)
        self._data = (horizon, self.scale, self.lower, self.upper,
                      weight * self.objective_scale, plan.centre.ravel())
        self.kernel = iteration_kernel(m, N, compiled)

    def load(self) -> None:
        """Write this problem into the kernel (shared by the problems of one shape)."""
        self.kernel.load(*self._data)

    def plan(self, w: np.ndarray) -> np.ndarray:
        """The scaled plan x (N, 2m) of a primal vector (a view)."""
        return w[: self.nx].reshape(self.shape)

    def slack(self, w: np.ndarray) -> np.ndarray:
        return w[self.nx:]


class InteriorPointSolver:
    """Primal–dual interior point with Riccati-based Newton steps (module docstring).

    Args:
        max_wall_s: hard wall-time limit per solve in [s]; a plan not converged within it
            is not found.
        settings: tolerances, starting rules and scaling.
        compiled: use compiled kernels (falls back to CasADi's virtual machine).
        loop_in_c: with the hand-written kernels, run the loop of
            :func:`.interior_loop.iterate` in C too (``vicmpc_solve``, the same method);
            else in Python.
    """

    name = "fast"

    def __init__(self, max_wall_s: float = 1.0, settings: InteriorSettings | None = None,
                 compiled: bool = True, loop_in_c: bool = True):
        self.max_wall_s = float(max_wall_s)
        self.settings = settings or InteriorSettings()
        self.compiled = compiled
        self.loop_in_c = loop_in_c
        self._last: tuple[Solution, Iterate] | None = None  # last plan, its final iterate

    def build(self, m: int, N: int) -> None:
        """Build and compile the kernels of this shape (cached; outside the wall-time limit)."""
        rollout_kernel(m, N, self.compiled)  # the exact check of :func:`.condensed.finish`
        iteration_kernel(m, N, self.compiled)

    def solve(self, horizon: Horizon, warm: Solution | None = None,
              on_plan: OnPlan | None = None) -> Solution:
        """Solve the prepared problem, warm-started from the shifted previous plan if given,
        and from the references by each of ``settings.cold_starts`` (see
        :class:`InteriorSettings`), all within the wall-time limit; the lowest cost found
        is kept. ``on_plan`` is called once, with the first plan found, when further starts
        look for a lower cost (a caller can use that plan while they run; the plan returned
        is then the lowest-cost plan found, that one or a cheaper one, found as it was when
        its start ended)."""
        self.build(horizon.m, horizon.N)
        start = time.perf_counter()  # the one-time kernel build is not part of a solve
        rollout = rollout_kernel(horizon.m, horizon.N, self.compiled)
        rollout.load(horizon)  # also the exact check's (:func:`.condensed.finish`)
        if references_meet_box(rollout, horizon):
            return self._result(horizon, np.hstack([horizon.v_ref, horizon.problem.xi_ref]),
                                True, "Solve_Succeeded", 0, start, None)
        settings = self.settings
        previous = self._last[1] if self._last is not None and warm is self._last[0] else None
        problems: dict[float, _Problem] = {}
        attempts: list[tuple[Solution, Iterate, float]] = []  # and the objective's scale
        iterations = 0
        for guess, duals, mu, curvature, cap, rescue in runs(settings, warm):
            found = [attempt[0] for attempt in attempts if attempt[0].found]
            wall = settings.improve_within * self.max_wall_s if found else self.max_wall_s
            if attempts and (time.perf_counter() - start > wall or (rescue and found)):
                break
            if found and on_plan is not None:  # only starts for a lower cost follow
                on_plan(found[0])
                on_plan = None
            if curvature not in problems:
                problems[curvature] = _Problem(horizon, self.compiled, curvature)
            problem = problems[curvature]
            problem.load()
            it, converged, status, more = iterate(
                problem.kernel, starting_point(settings, horizon, problem, guess,
                                               previous if duals else None, mu),
                start, cap, wall, tol=settings.tol, max_corrections=settings.max_corrections,
                in_c=self.loop_in_c)
            iterations += more
            if found and status == "Maximum_WallTime_Exceeded":
                break  # a start for a lower cost cut at its share of the limit: dropped
            attempts.append((finish(horizon, problem.plan(it.w) * problem.scale,
                                    solver=self.name, converged=converged, status=status,
                                    iterations=iterations, start=start,
                                    max_wall_s=self.max_wall_s, compiled=self.compiled),
                             it, problem.objective_scale))
        plans = [attempt for attempt in attempts if attempt[0].found]
        best, it, scale = min(plans, key=lambda a: a[0].cost) if plans else attempts[0]
        ratio = problems[settings.cold_starts[0][1]].objective_scale / scale \
            if settings.cold_starts[0][1] in problems else 1.0
        final = Iterate(w=it.w, y=it.y * ratio, zl=it.zl * ratio, zu=it.zu * ratio)
        # found or not within the limit as its start ended: a stall after a cut start for a
        # lower cost does not undo a plan already handed on
        return self._result(horizon, np.hstack([best.v, best.xi]), best.found,
                            best.status, iterations, start, final, max_wall_s=np.inf)

    def _result(self, horizon, u, converged, status, iterations, start, final,
                max_wall_s: float | None = None) -> Solution:
        solution = finish(horizon, u, solver=self.name, converged=converged, status=status,
                          iterations=iterations, start=start,
                          max_wall_s=self.max_wall_s if max_wall_s is None else max_wall_s,
                          compiled=self.compiled)
        self._last = (solution, final) if final is not None else None
        return solution


def _median(values: np.ndarray) -> float:
    """np.median of a 1-D array (1 if empty) by partitioning, cheaper than np.median on
    these small arrays (the README's profile)."""
    n = values.size
    if n == 0:
        return 1.0
    middle = np.partition(values, [(n - 1) // 2, n // 2])
    return 0.5 * float(middle[(n - 1) // 2] + middle[n // 2])
