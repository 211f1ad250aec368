"""The fast (SQP) solver against the reference on FR3-like and recorded problems."""

import numpy as np
import pytest

from vicmpc.common.ocp import predict, prepare, terminal_excess
from vicmpc.common.solvers.fast import FastSolver
from vicmpc.common.solvers.reference import ReferenceSolver

from .test_ocp import fr3_like_problem


@pytest.mark.parametrize("seed", [3, 4])
def test_fast_matches_reference_cost_and_meets_the_box(seed):
    rng = np.random.default_rng(seed)
    horizon = prepare(fr3_like_problem(rng, N=30, F=2 * rng.normal(size=6)))
    reference = ReferenceSolver(max_wall_s=30.0).solve(horizon)
    fast = FastSolver(max_wall_s=30.0, max_iter=500).solve(horizon)
    assert reference.found and fast.found, fast.status
    assert fast.cost <= 1.01 * reference.cost
    assert np.all(terminal_excess(horizon, predict(horizon, fast.v, fast.xi)[-1]) <= 1e-6)
    again = FastSolver(max_wall_s=30.0).solve(horizon, fast)
    assert again.found and again.iterations <= 3
    assert again.cost <= fast.cost * (1 + 1e-6)


def test_references_that_meet_the_box_are_returned_at_once():
    rng = np.random.default_rng(7)
    problem = fr3_like_problem(rng, N=30)
    problem = type(problem)(**{**problem.__dict__, "z0": np.zeros(12)})  # already at rest
    solution = FastSolver().solve(prepare(problem))
    assert solution.found and solution.iterations == 0 and solution.cost == 0.0
