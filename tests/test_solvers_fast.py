"""The fast (SQP) solver against the reference on FR3-like and recorded problems."""

from pathlib import Path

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


def test_fast_wall_time_limit():
    rng = np.random.default_rng(5)
    horizon = prepare(fr3_like_problem(rng, N=30, F=2 * rng.normal(size=6)))
    FastSolver().solve(horizon)  # build the functions first
    late = FastSolver(max_wall_s=1e-5).solve(horizon)
    assert not late.found and "WallTime" in late.status


RECORDED = Path(__file__).parent / "data" / "ocp_problems.json.gz"


@pytest.mark.slow
def test_recorded_closed_loop_problems_fast_is_no_worse_than_reference():
    """The fixed set recorded from scenarios B and C: cost ≤ 1.01 × the reference's (plus
    1e-8 for two zero costs) on ≥ 95 %, and the terminal box met under exact dynamics."""
    from vicmpc.services.supervisor.bench import load_recorded

    problems = load_recorded(RECORDED)
    assert len(problems) >= 50
    reference, fast = ReferenceSolver(max_wall_s=30.0), FastSolver(max_wall_s=30.0, max_iter=500)
    no_worse = 0
    for problem in problems:
        horizon = prepare(problem)
        r, f = reference.solve(horizon), fast.solve(horizon)
        assert r.found
        excess = terminal_excess(horizon, predict(horizon, f.v, f.xi)[-1])
        no_worse += f.found and f.cost <= 1.01 * r.cost + 1e-8 and np.all(excess <= 1e-6)
    assert no_worse >= 0.95 * len(problems)


def test_references_that_meet_the_box_are_returned_at_once():
    rng = np.random.default_rng(7)
    problem = fr3_like_problem(rng, N=30)
    problem = type(problem)(**{**problem.__dict__, "z0": np.zeros(12)})  # already at rest
    solution = FastSolver().solve(prepare(problem))
    assert solution.found and solution.iterations == 0 and solution.cost == 0.0
