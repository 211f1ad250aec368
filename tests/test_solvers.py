"""What every backend behind make_solver shares: names, the build step, the wall-time limit;
and the fast backend on the fixed set of problems recorded from closed loops of B and C."""

from pathlib import Path

import numpy as np
import pytest

from vicmpc.common.errors import ProblemError
from vicmpc.common.ocp import predict, prepare, terminal_excess
from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES, make_solver

from .test_ocp import fr3_like_problem


def test_make_solver_names():
    assert [make_solver(name).name for name in SOLVER_NAMES] == list(SOLVER_NAMES)
    with pytest.raises(ProblemError, match="unknown solver"):
        make_solver("magic")


@pytest.mark.parametrize("name", SOLVER_NAMES)
def test_wall_time_limit_makes_a_solve_not_found(name):
    """The one-time build is outside the limit; the solve itself is not found when late."""
    rng = np.random.default_rng(5)
    horizon = prepare(fr3_like_problem(rng, N=30, F=2 * rng.normal(size=6)))
    make_solver(name).build(6, 30)
    late = make_solver(name, max_wall_s=1e-5).solve(horizon)
    assert not late.found and "Wall" in late.status
    on_time = make_solver(name, max_wall_s=60.0).solve(horizon)
    assert on_time.found, on_time.status


RECORDED = Path(__file__).parent / "data" / "ocp_problems.json.gz"


def test_the_default_is_the_fast_backend():
    assert DEFAULT_SOLVER == "fast" and make_solver().name == "fast"


@pytest.mark.slow
def test_recorded_closed_loop_problems_are_solved_no_worse_than_the_reference():
    """The fixed set recorded from scenarios B and C: cost ≤ 1.01 × the reference's (plus
    1e-8 for two zero costs) on ≥ 95 %, and the terminal box met under exact dynamics."""
    from vicmpc.services.supervisor.bench import load_recorded

    problems = load_recorded(RECORDED)
    assert len(problems) >= 50
    reference = make_solver("reference", max_wall_s=30.0)
    solver = make_solver("fast", max_wall_s=30.0)
    no_worse = 0
    for problem in problems:
        horizon = prepare(problem)
        r, s = reference.solve(horizon), solver.solve(horizon)
        assert r.found
        excess = terminal_excess(horizon, predict(horizon, s.v, s.xi)[-1])
        no_worse += s.found and s.cost <= 1.01 * r.cost + 1e-8 and np.all(excess <= 1e-6)
    assert no_worse >= 0.95 * len(problems)
