"""The reference solver (CasADi + Ipopt) on the paper's problems."""

import numpy as np
import pytest

from vicmpc.common.ocp import OcpBounds, OcpProblem, cost, predict, prepare, terminal_excess
from vicmpc.common.solvers.reference import ReferenceSolver

from .test_ocp import fr3_like_problem


def scenario_a_problem():
    N, T = 100, 10.0
    t = np.arange(N + 1) * T / N
    return OcpProblem(
        Lambda=[[10.0]], z0=[4.0, 8.0], F_ext=[0.0], K_ref=(12 + 10 * np.sin(t)).reshape(-1, 1, 1),
        T=T, w=[1.0], eta=20.0, xi_ref=0.5 / np.sqrt(120.0), eps=[1e-3, 1e-3],
    )


@pytest.fixture(scope="module")
def solver():
    return ReferenceSolver(max_wall_s=20.0)


def _check_plan(horizon, solution):
    assert solution.found, solution.status
    assert solution.v.shape == (horizon.N, horizon.m) and solution.xi.shape == solution.v.shape
    b = horizon.problem.bounds
    # Ipopt relaxes bounds by 1e-8 (its bound_relax_factor)
    assert np.all(solution.v >= horizon.v_lower * (1 - 1e-7) - 1e-7)
    assert np.all(solution.v <= horizon.v_upper * (1 + 1e-7) + 1e-7)
    assert np.all(solution.xi >= b.xi_min - 1e-8) and np.all(solution.xi <= b.xi_max + 1e-8)
    z = predict(horizon, solution.v, solution.xi)
    assert np.all(terminal_excess(horizon, z[-1]) <= 1e-6)
    assert solution.cost == pytest.approx(cost(horizon, solution.v, solution.xi))
    assert solution.iterations > 0 and solution.wall_s > 0


def test_scenario_a_is_solved_and_meets_the_terminal_box(solver):
    horizon = prepare(scenario_a_problem())
    solution = solver.solve(horizon)
    _check_plan(horizon, solution)
    # the references alone miss the box (otherwise the problem would be trivial)
    z_ref = predict(horizon, horizon.v_ref, horizon.problem.xi_ref)
    assert np.any(terminal_excess(horizon, z_ref[-1]) > 0)
    assert solution.cost > 0


def test_fr3_problem_is_solved_and_warm_start_is_not_worse(solver, rng):
    horizon = prepare(fr3_like_problem(rng, F=np.array([3.0, 0, 0, 0, 0, 0])))
    cold = solver.solve(horizon)
    _check_plan(horizon, cold)
    warm = solver.solve(horizon, cold)
    _check_plan(horizon, warm)
    assert warm.cost <= cold.cost * (1 + 1e-6)
    assert warm.iterations <= cold.iterations
    assert cold.stiffness_plan().shape == (26, 6, 6)
    K0 = cold.stiffness_plan()[0]
    assert np.allclose(K0, cold.H[0] @ np.diag(cold.v[0]) @ cold.H[0].T)


def test_infeasible_box_is_not_found(rng):
    """Gains pinned near the references cannot bring a large error into the box in 50 ms."""
    problem = fr3_like_problem(rng)
    pinned = OcpBounds(v_min_ratio=0.99, v_max_ratio=1.01, xi_min=0.70, xi_max=0.71)
    problem = OcpProblem(**{**problem.__dict__, "T": 0.05, "bounds": pinned,
                            "z0": np.r_[0.2 * np.ones(6), np.zeros(6)]})
    solution = ReferenceSolver(max_wall_s=20.0).solve(prepare(problem))
    assert not solution.found
