"""The MPC step as pure code: build eq. 12–13 at a sample instant t_j and solve it.

:class:`MpcController` is used in-process by the simulator and, later, inside the MPC
service: it owns the solver, warm-starts from the previous plan shifted to t_j and drops the
warm start after consecutive failures.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .horizon import prepare
from .kref import TimedSchedule
from .ocp import OcpBounds, OcpProblem
from .solution import OnPlan, Solution
from .solvers import DEFAULT_SOLVER, make_solver


@dataclass(frozen=True)
class MpcSettings:
    """Parameters of the optimiser (the paper's names).

    Attributes:
        T: horizon in [s].
        N: number of steps; Δt = T/N.
        period: time between sample instants t_j in [s].
        w: eigenvalue weights per slot (m,).
        eta: damping-ratio weight η.
        xi_ref: reference damping ratios (m,).
        eps: terminal box ε (2m,).
        bounds: decision-variable bounds.
        solver: backend name (see :mod:`vicmpc.common.solvers`).
        max_wall_s: hard wall-time limit per solve in [s].
        hold_first: apply only each plan's first element (the paper) instead of following it.
        cold_after_failures: consecutive failures after which the warm start is dropped.
    """

    T: float
    N: int
    period: float
    w: np.ndarray
    eta: float
    xi_ref: np.ndarray
    eps: np.ndarray
    bounds: OcpBounds = field(default_factory=OcpBounds)
    solver: str = DEFAULT_SOLVER
    max_wall_s: float = 1.0
    hold_first: bool = False
    cold_after_failures: int = 2

    def to_dict(self) -> dict:
        return {
            "T": self.T, "N": self.N, "period": self.period, "w": np.asarray(self.w).tolist(),
            "eta": self.eta, "xi_ref": np.asarray(self.xi_ref).tolist(),
            "eps": np.asarray(self.eps).tolist(), "solver": self.solver,
            "max_wall_s": self.max_wall_s, "hold_first": self.hold_first,
        }


def horizon_times(settings: MpcSettings, t_j: float) -> np.ndarray:
    """The instants t_j + iΔt, i = 0..N, of a horizon [s] (N+1,), Δt = T/N."""
    return t_j + np.arange(settings.N + 1) * (settings.T / settings.N)


def build_problem(
    settings: MpcSettings,
    t_j: float,
    x_err: np.ndarray,
    xd_err: np.ndarray,
    Lambda: np.ndarray,
    F_ext: np.ndarray,
    kref: TimedSchedule,
    H0: np.ndarray | None = None,
) -> OcpProblem:
    """Eq. 12–13 sampled at t_j: z0 = [x̃; x̃̇], K_ref at t_j + iΔt for i = 0..N."""
    times = horizon_times(settings, t_j)
    return OcpProblem(
        Lambda=Lambda,
        z0=np.concatenate([x_err, xd_err]),
        F_ext=F_ext,
        K_ref=kref.at_many(times),
        T=settings.T,
        w=settings.w,
        eta=settings.eta,
        xi_ref=np.asarray(settings.xi_ref, dtype=float),
        eps=settings.eps,
        bounds=settings.bounds,
        H0=H0,
        t0=t_j,
    )


class MpcController:
    """Solves at sample instants and keeps what the warm start needs.

    Args:
        settings: optimiser parameters.
    """

    def __init__(self, settings: MpcSettings):
        self.settings = settings
        self.solver = make_solver(settings.solver, max_wall_s=settings.max_wall_s)
        self.last_found: Solution | None = None
        self.consecutive_failures = 0
        self.solves = 0
        self.failures = 0

    def build(self, m: int) -> None:
        """Build the solver for task dimension m and the configured N (before the first solve)."""
        self.solver.build(m, self.settings.N)

    def solve(self, problem: OcpProblem, on_plan: OnPlan | None = None) -> Solution:
        """Solve one problem, warm-started from the last found plan unless it is stale;
        ``on_plan`` receives the first plan of a solve that goes on for a lower cost (the
        backend's, :class:`~.solvers.Solver`)."""
        warm = self.last_found
        if self.consecutive_failures >= self.settings.cold_after_failures:
            warm = None
        solution = self.solver.solve(prepare(problem), warm, on_plan=on_plan)
        self.solves += 1
        if solution.found:
            self.last_found = solution
            self.consecutive_failures = 0
        else:
            self.failures += 1
            self.consecutive_failures += 1
        return solution
