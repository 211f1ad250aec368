"""The problem sequences of ``vicmpc bench mpc`` (:mod:`.bench`).

Problem families, one per task dimension m, each a closed-loop sequence of OCPs for a grid of
horizon lengths N (the first problem is the scenario's start; each next one starts one step
later from the state the reference's plan predicts for it, so the sequence is what a
closed loop sampling every Δt would see):

- m = 1: the paper's 1-DoF example (scenario A: M = 10, K_ref = 12 + 10 sin t, T = 10 s);
- m = 3: the FR3's translations at home, K_ref = diag(600, 600 + 100 sin t, 600), T = 1 s,
  a 2 cm initial error;
- m = 6: the FR3 at scenario B's start, scenario B's K_ref and initial error, T = 1 s.

:func:`load_recorded` reads the recorded closed-loop problems of ``--problems FILE``.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from vicmpc.common.dynamics import PoseReference, TaskDynamics, TaskSpace
from vicmpc.common.horizon import predict, prepare
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.robot import FR3_HOME
from vicmpc.common.scenarios import make_scenario
from vicmpc.common.schedules import evaluate
from vicmpc.common.solution import Solution
from vicmpc.common.solvers import make_solver


def _family(m: int):
    """(Λ, z0, K_ref(t), T, w, η, ξ_ref, ε) of the family of task dimension m."""
    if m == 1:
        return (np.array([[10.0]]), np.array([4.0, 8.0]),
                lambda t: np.array([[12.0 + 10.0 * np.sin(t)]]), 10.0, np.array([1.0]), 20.0,
                0.5 / np.sqrt(120.0), 1e-3 * np.ones(2))
    if m == 3:
        scenario = make_scenario("paper-fr3-contact")
        dynamics = TaskDynamics(scenario.robot, TaskSpace(orientation=False))
        p, R = dynamics.pose(FR3_HOME)
        Lambda = dynamics.evaluate(FR3_HOME, np.zeros(7), PoseReference(p, rotation=R)).Lambda
        return (Lambda, np.array([0.02, -0.01, 0.015, 0, 0, 0]),
                lambda t: np.diag([600.0, 600.0 + 100.0 * np.sin(t), 600.0]), 1.0,
                np.array([0.01, 0.1, 0.1]), 1400.0, np.sqrt(0.5), 1e-3 * np.ones(6))
    scenario = make_scenario("paper-fr3")
    dynamics = TaskDynamics(scenario.robot, scenario.task)
    task = dynamics.evaluate(scenario.q0, scenario.qd0, scenario.reference.at(0.0))
    return (task.Lambda, np.concatenate([task.x_err, task.xd_err]),
            lambda t: evaluate(scenario.schedule, t), 1.0, scenario.mpc.w, scenario.mpc.eta,
            np.sqrt(0.5), scenario.mpc.eps)


def solve_timed(solver, horizon, warm: Solution | None) -> tuple[Solution, float]:
    """A solve, and the wall time [s] to its first plan: the one it hands on while it looks
    for a lower cost (``on_plan``), else its own."""
    early: list[Solution] = []
    solution = solver.solve(horizon, warm, on_plan=early.append)
    return solution, early[0].wall_s if early else solution.wall_s


def closed_loop(solver, m: int, N: int,
                count: int) -> list[tuple[OcpProblem, Solution, float]]:
    """``count`` problems of family m, each starting one step Δt later from the state that
    ``solver``'s plan predicts for it, with that solver's (warm-started) solutions and the
    time to each one's first plan [s] (:func:`solve_timed`)."""
    Lambda, z0, K_ref, T, w, eta, xi_ref, eps = _family(m)
    out, previous = [], None
    dt = T / N
    for j in range(count):
        t0 = j * dt
        K = np.stack([K_ref(t0 + i * dt) for i in range(N + 1)])
        H0 = previous.H[0] if previous is not None else None
        problem = OcpProblem(Lambda=Lambda, z0=z0, F_ext=np.zeros(m), K_ref=K, T=T, w=w,
                             eta=eta, xi_ref=xi_ref, eps=eps, H0=H0, t0=t0)
        horizon = prepare(problem)
        solution, first = solve_timed(solver, horizon, previous)
        out.append((problem, solution, first))
        previous = solution if solution.found else None
        plan = (solution.v, solution.xi) if solution.found else (horizon.v_ref, problem.xi_ref)
        z0 = predict(horizon, *plan)[1]
    return out


def closed_loop_problems(m: int, N: int, count: int) -> list[OcpProblem]:
    """The fixed sequence of family m: the closed loop of the reference solver."""
    reference = make_solver("reference", max_wall_s=60.0)
    return [problem for problem, _, _ in closed_loop(reference, m, N, count)]


def load_recorded(path: Path) -> list[OcpProblem]:
    """The closed-loop problems recorded in ``path`` (gzipped JSON, ``{"problems": [...]}``)."""
    with gzip.open(path, "rt") as f:
        data = json.load(f)["problems"]
    return [OcpProblem.from_dict({k: v for k, v in d.items() if k != "scenario"}) for d in data]
