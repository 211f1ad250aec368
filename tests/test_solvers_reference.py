"""The reference solver (CasADi + Ipopt) on the paper's problems."""

import numpy as np
import pytest

from vicmpc.common.horizon import cost, predict, prepare, terminal_excess
from vicmpc.common.solvers.reference import ReferenceSolver

from .support.problems import fr3_like_problem, infeasible_box_problem, scenario_a_problem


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
    # not "fewer iterations": Ipopt's path from the shifted plan changes with its version and
    # the processor's round-off (more iterations than cold on some)
    assert warm.cost <= cold.cost * (1 + 1e-6)
    assert cold.stiffness_plan().shape == (26, 6, 6)
    K0 = cold.stiffness_plan()[0]
    assert np.allclose(K0, cold.H[0] @ np.diag(cold.v[0]) @ cold.H[0].T)


def test_infeasible_box_is_not_found(rng):
    """Gains pinned near the references cannot bring a large error into the box in 50 ms."""
    solution = ReferenceSolver(max_wall_s=20.0).solve(prepare(infeasible_box_problem(rng)))
    assert not solution.found
