"""The in-process closed loop in simulated time: plant, impedance law, observer and MPC.

Deterministic: time advances by the plant's step per tick; the MPC is solved at its sample
instants t_j = k · period from the loop's state at t_j, and its plan is applied from
t_j + latency on (latency 0 by default; a fixed value in [s], or ``"measured"`` to use each
solve's own wall time, which makes the run depend on the machine). The same per-tick code
(:class:`LoopCore`) is what the 1 kHz service runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .diagonalisation import ModeTracker
from .dynamics import TaskDynamics
from .errors import GainError, ScenarioError
from .guards import TorqueGuard
from .impedance import control_torque
from .mpc import MpcController, build_problem
from .observer import MomentumObserver
from .ocp import Solution
from .plant import MujocoPlant, PlantState
from .scenarios import Scenario
from .schedules import evaluate
from .strategies import ConstantStrategy, Gains, MpcStrategy, NaiveStrategy, Strategy

STRATEGIES = ("constant", "naive", "mpc")
SOURCES = ("initial", "constant", "reference", "plan", "hold")

#: A task-space inertia entry above this [kg or kg m²] means the arm is at a singularity.
SINGULAR_INERTIA = 1e4


def make_strategy(name: str, scenario: Scenario) -> Strategy:
    """A strategy by name for a scenario."""
    if name == "constant":
        return ConstantStrategy(scenario.naive_damping)
    if name == "naive":
        return NaiveStrategy(scenario.naive_damping)
    if name == "mpc":
        return MpcStrategy(scenario.mpc.xi_ref, hold_first=scenario.mpc.hold_first)
    raise ScenarioError(f"unknown strategy {name!r}: choose one of {', '.join(STRATEGIES)}")


@dataclass
class TickResult:
    """What one loop tick computed (for recording and publishing)."""

    tau: np.ndarray
    gains: Gains
    K_ref: np.ndarray
    v_ref: np.ndarray
    F_ext_hat: np.ndarray


class LoopCore:
    """One impedance-loop tick: eq. 2, eq. 6/14 (through the strategy), eq. 3, guards, observer.

    Args:
        scenario: what to control and how.
        strategy: the gain strategy.
    """

    def __init__(self, scenario: Scenario, strategy: Strategy):
        self.scenario = scenario
        self.strategy = strategy
        robot = scenario.robot
        self.dynamics = TaskDynamics(robot, scenario.task)
        self.tracker = ModeTracker()
        self.observer = MomentumObserver(robot.n, scenario.observer_gain, robot.dt)
        g0 = self.dynamics.evaluate(
            scenario.q0, np.zeros(robot.n), scenario.reference.at(0.0)
        ).gravity
        self.guard = TorqueGuard(robot.tau_max, robot.tau_rate_max, robot.dt, last=g0)
        self.F_ext_hat = np.zeros(scenario.task.m)
        self.state = None

    def sense(self, plant: PlantState):
        """Evaluate the task state at the plant's state (call before :meth:`act`)."""
        ref = self.scenario.reference.at(plant.t)
        self.state = self.dynamics.evaluate(plant.q, plant.qd, ref)
        self.ref = ref
        return self.state

    def act(self, plant: PlantState) -> TickResult:
        """Gains, torque (eq. 3) and guards at the sensed state; updates the observer."""
        state = self.state
        K_ref = evaluate(self.scenario.schedule, plant.t)
        modes = self.tracker.update(state.Lambda, K_ref)
        gains = self.strategy.gains(plant.t, modes, K_ref)
        tau = control_torque(
            state,
            plant.q,
            plant.qd,
            gains.K,
            gains.D,
            self.dynamics.reference_acceleration(self.ref),
            self.scenario.posture,
        )
        tau = self.guard(tau)
        residual = self.observer.update(state, plant.qd, tau)
        self.F_ext_hat = MomentumObserver.task_wrench(state, residual)
        return TickResult(tau, gains, K_ref, modes.v, self.F_ext_hat)


@dataclass
class RunResult:
    """A closed-loop run: the trace arrays (see the README) and what happened."""

    trace: dict[str, np.ndarray]
    info: dict = field(default_factory=dict)


def _latency_of(latency: float | str, solution: Solution) -> float:
    if latency == "measured":
        return solution.wall_s
    return float(latency)


def run(
    scenario: Scenario,
    strategy: str = "mpc",
    duration: float | None = None,
    latency: float | str = 0.0,
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    """Run a scenario in simulated time and record the trace.

    Args:
        scenario: the scenario.
        strategy: ``constant``, ``naive`` or ``mpc``.
        duration: run length in [s] (default: the scenario's).
        latency: modelled solve latency: seconds, or ``"measured"`` (each solve's wall time).
        progress: called with the simulated time about once per simulated second.
    """
    duration = scenario.duration if duration is None else float(duration)
    robot = scenario.robot
    dt = robot.dt
    ticks = int(round(duration / dt)) + 1
    m, n = scenario.task.m, robot.n
    plant = MujocoPlant(robot, scenario.q0, scenario.qd0, friction=scenario.friction)
    chosen = make_strategy(strategy, scenario)
    core = LoopCore(scenario, chosen)
    mpc = MpcController(scenario.mpc) if strategy == "mpc" else None
    period_ticks = max(1, int(round(scenario.mpc.period / dt)))
    pending: list[tuple[float, Solution]] = []

    rec = {
        "t": np.zeros(ticks), "x_err": np.zeros((ticks, m)), "xd_err": np.zeros((ticks, m)),
        "K_d": np.zeros((ticks, m, m)), "D_d": np.zeros((ticks, m, m)),
        "K_ref": np.zeros((ticks, m, m)), "tau": np.zeros((ticks, n)), "q": np.zeros((ticks, n)),
        "qd": np.zeros((ticks, n)), "F_ext": np.zeros((ticks, m)),
        "F_ext_hat": np.zeros((ticks, m)), "wrench": np.zeros((ticks, 6)),
        "v": np.zeros((ticks, m)), "xi": np.zeros((ticks, m)), "v_ref": np.zeros((ticks, m)),
        "ee_position": np.zeros((ticks, 3)), "gain_source": np.zeros(ticks, dtype=np.int8),
    }
    solves: dict[str, list] = {k: [] for k in (
        "solve_t", "solve_wall_s", "solve_found", "solve_cost", "solve_iterations",
        "solve_status")}
    terminated = None
    state = plant.state()
    k = -1
    for k in range(ticks):
        try:
            task = core.sense(state)
            if not np.all(np.isfinite(task.x_err)) or np.abs(task.Lambda).max() > SINGULAR_INERTIA:
                raise GainError("the arm reached a singular configuration (Λ diverges)")
            if mpc is not None and k % period_ticks == 0:
                problem = build_problem(
                    scenario.mpc, state.t, task.x_err, task.xd_err, task.Lambda,
                    core.F_ext_hat, scenario.schedule, core.tracker.H,
                )
                solution = mpc.solve(problem)
                for name, value in (
                    ("solve_t", state.t), ("solve_wall_s", solution.wall_s),
                    ("solve_found", solution.found), ("solve_cost", solution.cost),
                    ("solve_iterations", solution.iterations), ("solve_status", solution.status),
                ):
                    solves[name].append(value)
                pending.append((state.t + _latency_of(latency, solution), solution))
            if pending:
                due = [p for p in pending if p[0] <= state.t + 1e-12]
                pending = [p for p in pending if p[0] > state.t + 1e-12]
                for _, solution in due:
                    chosen.accept(solution)
            tick = core.act(state)
        except (GainError, np.linalg.LinAlgError) as exc:
            terminated = {"t": state.t, "reason": str(exc)}
            break
        wrench = scenario.wrench_at(state.t)
        rec["t"][k] = state.t
        rec["x_err"][k] = task.x_err
        rec["xd_err"][k] = task.xd_err
        rec["K_d"][k] = tick.gains.K
        rec["D_d"][k] = tick.gains.D
        rec["K_ref"][k] = tick.K_ref
        rec["tau"][k] = tick.tau
        rec["q"][k] = state.q
        rec["qd"][k] = state.qd
        if wrench.any():
            rec["F_ext"][k] = core.dynamics.wrench_to_task(task, wrench)
        rec["F_ext_hat"][k] = tick.F_ext_hat
        rec["wrench"][k] = wrench
        rec["v"][k] = tick.gains.v
        rec["xi"][k] = tick.gains.xi
        rec["v_ref"][k] = tick.v_ref
        rec["ee_position"][k] = task.position
        rec["gain_source"][k] = SOURCES.index(tick.gains.source)
        plant.set_wrench(wrench)
        state = plant.step(tick.tau)
        if progress is not None and k % 1000 == 0:
            progress(state.t)
    recorded = k if terminated is not None else ticks
    trace = {name: arr[:recorded] for name, arr in rec.items()}
    trace.update({name: np.asarray(values) for name, values in solves.items()})
    if not solves["solve_t"]:
        trace["solve_status"] = np.asarray([], dtype=str)
    info = {
        "scenario": scenario.name,
        "strategy": strategy,
        "duration": duration,
        "dt": dt,
        "friction": scenario.friction,
        "latency": latency,
        "mpc": scenario.mpc.to_dict(),
        "terminated": terminated,
        "guard": core.guard.counters.as_dict(),
        "tau_max": robot.tau_max.tolist(),
        "tau_rate_max": robot.tau_rate_max,
        "axis_names": scenario.task.axis_names(),
        "pushes": [
            {"start": p.start, "duration": p.duration, "wrench": p.wrench.tolist()}
            for p in scenario.pushes
        ],
    }
    if isinstance(chosen, MpcStrategy):
        info["watchdog_transitions"] = chosen.transitions
    return RunResult(trace=trace, info=info)
