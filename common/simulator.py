"""The in-process closed loop in simulated time: plant, impedance law, observer and MPC.

Deterministic: time advances by the plant's step per tick; the MPC is solved at its sample
instants t_j = k · period from the loop's state at t_j, and its plan is applied from
t_j + latency on (latency 0 by default; a fixed value in [s], or ``"measured"`` to use each
solve's own wall time, which makes the run depend on the machine). The same per-tick code
(:class:`.loopcore.LoopCore`) is what the 1 kHz service runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .errors import GainError
from .loopcore import LoopCore, make_strategy
from .mpc import MpcController, build_problem
from .plant import MujocoPlant
from .scenarios import Scenario
from .solution import Solution
from .strategies import MpcStrategy
from .trace import TraceBuilder, tick_fields


@dataclass
class RunResult:
    """A closed-loop run: the trace arrays (see the README) and what happened."""

    trace: dict[str, np.ndarray]
    info: dict = field(default_factory=dict)


def _latency_of(latency: float | str, solution: Solution) -> float:
    if latency == "measured":
        return solution.wall_s
    return float(latency)


@dataclass
class _Optimiser:
    """The run's MPC: a solve at each sample instant t_j, its plan handed to the strategy
    from t_j + latency on."""

    controller: MpcController
    latency: float | str
    on_solve: Callable[[object, Solution], None] | None
    pending: list[tuple[float, Solution]] = field(default_factory=list)

    def sample(self, core: LoopCore, t: float, trace: TraceBuilder) -> None:
        """Solve eq. 12–13 from the prepared task state at ``t`` [s] and book the plan."""
        task = core.state
        problem = build_problem(self.controller.settings, t, task.x_err, task.xd_err,
                                task.Lambda, core.F_ext_hat, core.kref, core.modes.H)
        solution = self.controller.solve(problem)
        if self.on_solve is not None:
            self.on_solve(problem, solution)
        trace.add_solve(t, solution.wall_s, solution.found, solution.cost,
                        solution.iterations, solution.status)
        self.pending.append((t + _latency_of(self.latency, solution), solution))

    def deliver(self, t: float, strategy: MpcStrategy) -> None:
        """Hand the strategy, in order, the plans whose latency has passed at ``t`` [s]."""
        if not self.pending:
            return
        due = [p for p in self.pending if p[0] <= t + 1e-12]
        self.pending = [p for p in self.pending if p[0] > t + 1e-12]
        for _, solution in due:
            strategy.accept(solution)


def run(
    scenario: Scenario,
    strategy: str = "mpc",
    duration: float | None = None,
    latency: float | str = 0.0,
    progress: Callable[[float], None] | None = None,
    on_solve: Callable[[object, Solution], None] | None = None,
) -> RunResult:
    """Run a scenario in simulated time and record the trace.

    Args:
        scenario: the scenario.
        strategy: one of :data:`.loopcore.STRATEGIES`.
        duration: run length in [s] (default: the scenario's).
        latency: modelled solve latency: seconds, or ``"measured"`` (each solve's wall time).
        progress: called with the simulated time about once per simulated second.
        on_solve: called with each OCP problem and its solution (e.g. to record problems).
    """
    duration = scenario.duration if duration is None else float(duration)
    robot = scenario.robot
    ticks = int(round(duration / robot.dt)) + 1
    plant = MujocoPlant(robot, scenario.q0, scenario.qd0, friction=scenario.friction)
    chosen = make_strategy(strategy, scenario)
    core = LoopCore(scenario, chosen)
    mpc = (_Optimiser(MpcController(scenario.mpc), latency, on_solve) if strategy == "mpc"
           else None)
    period_ticks = max(1, int(round(scenario.mpc.period / robot.dt)))
    trace = TraceBuilder()
    terminated = None
    state = plant.state()
    for k in range(ticks):
        try:
            core.prepare(state)
            if mpc is not None:
                if k % period_ticks == 0:
                    mpc.sample(core, state.t, trace)
                mpc.deliver(state.t, chosen)
            tick = core.act(state)
        except (GainError, np.linalg.LinAlgError) as exc:
            terminated = {"t": state.t, "reason": str(exc)}
            break
        wrench = scenario.wrench_at(state.t)
        trace.add_tick(tick_fields(core, state, tick, wrench))
        plant.hold_wrench(wrench)  # set (and checked) only when it changes
        state = plant.step(tick.tau)
        if progress is not None and k % 1000 == 0:
            progress(state.t)
    return RunResult(trace=trace.arrays(), info=_info(scenario, strategy, duration, latency,
                                                      terminated, core, chosen))


def _info(scenario: Scenario, strategy: str, duration: float, latency: float | str,
          terminated: dict | None, core: LoopCore, chosen) -> dict:
    """A run's ``info``: the scenario's (:meth:`.Scenario.run_info`), the strategy, duration
    [s], latency, MPC settings, termination, the guard's counters and the strategy's own."""
    info = {**scenario.run_info(), "strategy": strategy, "duration": duration,
            "latency": latency, "mpc": scenario.mpc.to_dict(), "terminated": terminated,
            "guard": core.guard.counters.as_dict()}
    if isinstance(chosen, MpcStrategy):
        info["watchdog_transitions"] = chosen.transitions
    describe = getattr(chosen, "describe", None)
    if describe is not None:
        info["strategy_parameters"] = describe()
    return info
