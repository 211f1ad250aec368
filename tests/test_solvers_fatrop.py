"""The FATROP backend against the reference, its stage structure and its strict ``found``."""

import numpy as np
import pytest

from vicmpc.common.horizon import predict, prepare, terminal_excess
from vicmpc.common.solvers.fatrop import FatropSolver, plan_of, stage_ordered
from vicmpc.common.solvers.reference import ReferenceSolver

from .support.problems import fr3_like_problem, infeasible_box_problem, scenario_a_problem


@pytest.fixture(scope="module")
def solvers():
    return FatropSolver(max_wall_s=30.0), ReferenceSolver(max_wall_s=30.0)


def _same_optimum(horizon, ours, theirs):
    assert ours.found and theirs.found, ours.status
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-5, abs=1e-9)
    assert np.allclose(ours.v, theirs.v, rtol=1e-4)
    assert np.allclose(ours.xi, theirs.xi, atol=1e-5)
    z = predict(horizon, ours.v, ours.xi)
    assert np.all(terminal_excess(horizon, z[-1]) <= 1e-3 * horizon.problem.eps)


@pytest.mark.parametrize("seed", [2, 5, 8])
def test_fr3_problems_have_the_references_optimum(solvers, seed):
    rng = np.random.default_rng(seed)
    horizon = prepare(fr3_like_problem(rng, N=26, F=2 * rng.normal(size=6)))
    ours, theirs = (solver.solve(horizon) for solver in solvers)
    _same_optimum(horizon, ours, theirs)
    assert ours.solver == "fatrop" and ours.iterations > 0


def test_scenario_a_has_the_references_optimum(solvers):
    horizon = prepare(scenario_a_problem())
    ours, theirs = (solver.solve(horizon) for solver in solvers)
    _same_optimum(horizon, ours, theirs)
    assert ours.cost > 0  # the box is active: the references alone miss it


def test_the_stages_are_detected_and_the_solver_is_built_once(solvers):
    fatrop = solvers[0]
    horizon = prepare(fr3_like_problem(np.random.default_rng(2), N=10))
    fatrop.solve(horizon)
    built = fatrop._solvers[(6, 10)]
    stats = built.stats()
    # N stages of 2m states and 2m controls each, the last state alone
    assert stats["N"] == 10
    assert stats["nx"] == [12] * 11 and stats["nu"] == [12] * 10 + [0]
    again = fatrop.solve(horizon, fatrop.solve(horizon))
    assert fatrop._solvers[(6, 10)] is built and len(fatrop._solvers) >= 1
    assert again.found


def test_the_stage_order_round_trips():
    rng = np.random.default_rng(1)
    z, v, xi = rng.normal(size=(5, 4)), rng.normal(size=(4, 2)), rng.normal(size=(4, 2))
    x = stage_ordered(z, v, xi)
    assert x.size == 4 * 8 + 4
    assert np.array_equal(x[:4], z[0]) and np.array_equal(x[4:6], v[0])
    assert np.array_equal(x[-4:], z[4])
    v_back, xi_back = plan_of(x, 2, 4)
    assert np.array_equal(v_back, v) and np.array_equal(xi_back, xi)


def test_an_infeasible_box_is_not_found(rng):
    """Gains pinned near the references cannot bring a large error into the box in 50 ms."""
    solution = FatropSolver(max_wall_s=20.0).solve(prepare(infeasible_box_problem(rng)))
    assert not solution.found
    assert np.any(solution.terminal_excess > 0)


def test_an_unconverged_solve_is_not_found():
    horizon = prepare(scenario_a_problem())
    solution = FatropSolver(max_wall_s=20.0, max_iter=2).solve(horizon)
    assert not solution.found and solution.status == "Maximum_Iterations_Exceeded"
