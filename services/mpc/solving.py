"""What the MPC service does with a state sample: the schedules it solves for (fetched from
the loop when they changed), the solve and the plans it publishes. A mixin of
:class:`~.main.MpcService`."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.errors import ProblemError, ScheduleError
from vicmpc.common.loop_settings import LoopSettings
from vicmpc.common.mpc import MpcController, build_problem
from vicmpc.common.solution import Solution

#: A solve's own plan follows its first one only where it is cheaper by more than this share:
#: most later starts that end lower reach the first plan's optimum again, to round-off.
IMPROVEMENT = 1e-6


class Solving:
    """The schedules, the solve and its plans (for :class:`~.main.MpcService`)."""

    def _controller(self, settings: LoopSettings) -> MpcController:
        """A controller for the loop's settings with this MPC's solver and deadline, built
        (compiled before the first deadline)."""
        mpc = replace(settings.mpc, solver=self.args.solver,
                      max_wall_s=self.args.max_wall or settings.mpc.period)
        controller = MpcController(mpc)
        controller.build(settings.m)
        return controller

    def _adopt(self, settings: LoopSettings) -> None:
        """Solve for ``settings`` from now on; a new controller when the problem changed
        beyond K_ref (another scenario), else the warm start carries on."""
        if self.controller is None or self._problem_key != settings.problem_key():
            self.controller = self._controller(settings)
        self._problem_key = settings.problem_key()
        self.counts["settings_fetched"] += 1

    def _current(self, state: dict) -> bool:
        """Whether the MPC holds the loop's schedules as of ``state`` (fetching them when
        not); a sample it may not solve is counted as ``stale_schedules``."""
        if self.link.current(state["sender"], state["kref_version"]):
            return True
        settings = self.link.fetch(state["sender"])
        if settings is None:
            self.counts["stale_schedules"] += 1
            return False
        self._adopt(settings)
        return True

    def solve(self, state: dict) -> None:
        """Solve eq. 12–13 for ``state`` and publish the plan, if the MPC holds the loop's
        schedules as of it. Off the sim clock, a solve that looks for a lower cost after its
        first plan (``fast-multistart``) publishes that plan at once, and its own after it
        only where that is cheaper by more than :data:`IMPROVEMENT` (``improved_plans``)."""
        if not self._current(state):
            return
        settings, controller = self.settings, self.controller
        try:
            problem = build_problem(
                controller.settings, state["t"], state["x_err"], state["xd_err"],
                state["Lambda"], state["F_ext_hat"], settings.kref, state["H"],
            )
        except (ProblemError, ScheduleError) as exc:
            self.rejections[f"state:problem ({type(exc).__name__})"] += 1
            return
        self.guard.started_at = time.monotonic()
        early: list[Solution] = []

        def publish_early(plan: Solution) -> None:  # the loop follows it meanwhile
            early.append(plan)
            self._publish_plan(plan, state)

        try:  # the sim clock's request gets one plan, the solve's: a run is the same anywhere
            solution = controller.solve(problem,
                                        None if self.args.clock == "sim" else publish_early)
        finally:
            self.guard.started_at = None
        self.wall.add(solution.wall_s)
        self.first_wall.add(early[0].wall_s if early else solution.wall_s)
        self.counts["solves"] += 1
        self.counts["found" if solution.found else "not_found"] += 1
        if solution.wall_s > controller.settings.max_wall_s:
            self.counts["late"] += 1
        self.last_status = solution.status
        self.last_t0 = state["t"]
        if early:  # the solve's plan is found: the first one at least (found when it ended)
            self.counts["early_plans"] += 1
            if solution.cost >= early[0].cost * (1.0 - IMPROVEMENT):
                return  # the plan published, or its optimum reached again by another start
            self.counts["improved_plans"] += 1
        self._publish_plan(solution, state)

    def _publish_plan(self, solution: Solution, state: dict) -> None:
        """Put a solve's plan (found or not) for the state sample it was solved for."""
        self.seq += 1
        self.gains_pub.put(P.encode(
            "gains", seq=self.seq, t=state["t"], sender=self.sender, t0=solution.t0,
            dt=solution.dt, N=solution.N, m=self.settings.m, v=solution.v, xi=solution.xi,
            found=solution.found, status=solution.status, solver=solution.solver,
            wall_s=solution.wall_s, iterations=solution.iterations,
            cost=solution.cost if np.isfinite(solution.cost) else -1.0,
            state_seq=state["seq"],
        ))
