"""The next solve's start from a previous solution."""

import numpy as np

from vicmpc.common.horizon import prepare
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.solution import initial_guess, make_solution

from .support.problems import fr3_like_problem


def test_warm_start_shifts_by_elapsed_steps(rng):
    first = prepare(fr3_like_problem(rng))
    v = first.v_ref * (1 + np.arange(26)[:, None] / 100)
    previous = make_solution(first, v, first.problem.xi_ref, converged=True, status="ok",
                             solver="test", iterations=1, wall_s=0.0)
    later = OcpProblem(**{**first.problem.__dict__, "t0": 2 * first.dt})
    v0, _ = initial_guess(prepare(later), previous)
    assert np.allclose(v0[:24], np.clip(v[2:], None, None))
    assert np.allclose(v0[24:], v[-1])
