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
    horizon = prepare(later)
    assert np.allclose(v0[:24], np.clip(v[2:], horizon.v_lower[:24], horizon.v_upper[:24]))
    assert np.allclose(v0[24:], np.clip(v[-1], horizon.v_lower[24:], horizon.v_upper[24:]))


def test_a_warm_plan_outside_the_bounds_starts_on_them(rng):
    horizon = prepare(fr3_like_problem(rng))
    v = np.where(np.arange(horizon.problem.m) % 2 == 0, 10.0, 1e-3) * horizon.v_upper
    previous = make_solution(horizon, v, horizon.problem.xi_ref, converged=True, status="ok",
                             solver="test", iterations=1, wall_s=0.0)
    v0, _ = initial_guess(horizon, previous)
    assert np.array_equal(v0[:, ::2], horizon.v_upper[:, ::2])
    assert np.array_equal(v0[:, 1::2], np.maximum(v[:, 1::2], horizon.v_lower[:, 1::2]))
    assert np.all(v0 >= horizon.v_lower) and np.all(v0 <= horizon.v_upper)


def test_a_converged_plan_that_misses_the_box_is_not_found_and_says_why(rng):
    problem = fr3_like_problem(rng)
    horizon = prepare(problem)
    kept = make_solution(horizon, horizon.v_ref, problem.xi_ref, converged=True, status="ok",
                         solver="test", iterations=1, wall_s=0.0)
    tight = prepare(OcpProblem(**{**problem.__dict__, "eps": problem.eps * 1e-9}))
    missed = make_solution(tight, tight.v_ref, problem.xi_ref, converged=True, status="ok",
                           solver="test", iterations=1, wall_s=0.0)
    assert np.any(missed.terminal_excess > 1e-3 * tight.problem.eps)
    assert not missed.found and missed.status == "ok (terminal box violated under exact dynamics)"
    assert kept.found == bool(np.all(kept.terminal_excess <= 1e-3 * problem.eps))
    unconverged = make_solution(horizon, horizon.v_ref, problem.xi_ref, converged=False,
                                status="cap", solver="test", iterations=9, wall_s=0.0)
    assert not unconverged.found and unconverged.status == "cap"
