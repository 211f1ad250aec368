"""The interior-point backend against the reference, and on the 1-DoF scenario A."""

import time
from dataclasses import replace

import numpy as np
import pytest

from vicmpc.common.horizon import predict, prepare, terminal_excess
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.solvers.interior import InteriorPointSolver
from vicmpc.common.solvers.reference import ReferenceSolver
from vicmpc.common.solvers.starts import MULTISTART, InteriorSettings

from .support.problems import fr3_like_problem


@pytest.mark.parametrize("seed", [3, 6, 8])
def test_interior_matches_reference_cost_and_meets_the_box(seed):
    rng = np.random.default_rng(seed)
    horizon = prepare(fr3_like_problem(rng, N=30, F=2 * rng.normal(size=6)))
    reference = ReferenceSolver(max_wall_s=30.0).solve(horizon)
    solver = InteriorPointSolver(max_wall_s=30.0)
    solution = solver.solve(horizon)
    assert reference.found and solution.found, solution.status
    assert solution.cost <= 1.01 * reference.cost
    assert np.all(terminal_excess(horizon, predict(horizon, solution.v, solution.xi)[-1]) <= 0)
    # warm from its own answer (multipliers included) it needs only a few iterations (the
    # warm start alone: no cold start after it)
    solver.settings = InteriorSettings(cold_starts_when_warm=0)
    again = solver.solve(horizon, solution)
    assert again.found and again.iterations <= 8
    assert again.cost <= solution.cost * (1 + 1e-4)


def _scenario_a(t0: float, z0, N: int = 100) -> OcpProblem:
    t = t0 + 10.0 * np.arange(N + 1) / N
    return OcpProblem(Lambda=[[10.0]], z0=z0, F_ext=[0.0],
                      K_ref=(12.0 + 10.0 * np.sin(t))[:, None, None], T=10.0, w=[1.0],
                      eta=20.0, xi_ref=0.5 / np.sqrt(120.0), eps=[1e-3, 1e-3], t0=t0)


def test_interior_solves_the_one_dof_scenario_in_closed_loop():
    """Scenario A (N = 100, T = 10 s): a sequence warm-started from the shifted plan."""
    solver, reference = InteriorPointSolver(max_wall_s=30.0), ReferenceSolver(max_wall_s=30.0)
    z = np.array([4.0, 8.0])
    previous = None
    for j in range(4):
        horizon = prepare(_scenario_a(0.1 * j, z))
        solution = solver.solve(horizon, previous)
        assert solution.found, solution.status
        assert solution.cost <= 1.01 * reference.solve(horizon).cost
        previous = solution
        z = predict(horizon, solution.v, solution.xi)[1]


@pytest.mark.parametrize("cold_starts_when_warm", [0, 1])
def test_a_warm_start_that_does_not_converge_is_retried_cold(cold_starts_when_warm):
    """Past ``max_iter_warm`` a warm start gives up and the solve starts again from the
    references (as a fall-back, or as it always does), within the same call: it ends where
    a cold solve ends."""
    rng = np.random.default_rng(3)
    horizon = prepare(fr3_like_problem(rng, N=30, F=2 * rng.normal(size=6)))
    one_start = InteriorSettings(cold_starts=((0.1, 10.0),))
    cold = InteriorPointSolver(max_wall_s=30.0, settings=one_start).solve(horizon)
    other = prepare(fr3_like_problem(np.random.default_rng(6), N=30, F=rng.normal(size=6)))
    settings = InteriorSettings(max_iter_warm=1, cold_starts=((0.1, 10.0),),
                                cold_starts_when_warm=cold_starts_when_warm)
    solver = InteriorPointSolver(max_wall_s=30.0, settings=settings)
    unrelated = solver.solve(other)  # a plan for another problem: a poor warm start
    retried = solver.solve(horizon, unrelated)
    assert cold.found and retried.found, retried.status
    assert retried.iterations == 1 + cold.iterations
    assert retried.cost == pytest.approx(cold.cost, rel=1e-9)


@pytest.mark.parametrize("values", [[3.0, 1.0, 2.0], [4.0, 1.0, 3.0, 2.0], [5.0]])
def test_the_partitioned_median_is_numpys(values):
    from vicmpc.common.solvers.interior import _median

    assert _median(np.array(values)) == np.median(values)
    assert _median(np.array([])) == 1.0


def test_every_cold_start_runs_and_the_lowest_cost_found_is_kept():
    """A closed-loop instant of the transient where the references' central path ends in a
    worse local optimum than another start's."""
    horizon = prepare(_scenario_a(14.0, [-0.00968, 0.00946], N=10))
    starts = ((0.1, 10.0), (1.0, 10.0), (0.1, 100.0))
    alone = [InteriorPointSolver(max_wall_s=30.0, settings=InteriorSettings(cold_starts=(start,)))
             .solve(horizon) for start in starts]
    assert all(s.found for s in alone)
    every = InteriorSettings(cold_starts=starts)
    together = InteriorPointSolver(max_wall_s=30.0, settings=every).solve(horizon)
    assert together.found
    assert together.cost == min(s.cost for s in alone)
    assert together.iterations == sum(s.iterations for s in alone)


@pytest.mark.parametrize("j", [4, 10])
def test_a_recentred_warm_start_follows_the_warm_start_and_the_lower_cost_is_kept(j):
    """Instants of the bench's m = 1, N = 10 sequence where the warm start stays in the
    previous plan's basin and the same plan re-centred (μ_0 = 0.1, multipliers μ /
    distance: what a solver without the previous multipliers starts from) ends lower."""
    from vicmpc.services.supervisor.bench_problems import closed_loop_problems

    problems = closed_loop_problems(1, 10, j + 1)
    first, second = prepare(problems[j - 1]), prepare(problems[j])
    plain = InteriorSettings(cold_starts=((0.1, 10.0),), max_iter_warm=200)

    def warm_solve(settings: InteriorSettings):
        solver = InteriorPointSolver(max_wall_s=30.0, settings=settings)
        previous = solver.solve(first)
        return solver.solve(second, previous), previous

    warm, previous = warm_solve(plain)
    recentred = InteriorPointSolver(max_wall_s=30.0, settings=plain).solve(second, previous)
    both, _ = warm_solve(replace(plain, recentred_warm=(0.1, 10.0)))
    assert warm.found and recentred.found and both.found
    assert recentred.cost < warm.cost / 1.01
    assert both.cost == recentred.cost
    assert both.iterations == warm.iterations + recentred.iterations


def test_no_start_for_a_lower_cost_begins_past_its_share_of_the_wall_limit():
    """With ``improve_within = 0`` only the first start runs once it has found a plan."""
    horizon = prepare(_scenario_a(14.0, [-0.00968, 0.00946], N=10))
    first = replace(MULTISTART, cold_starts=MULTISTART.cold_starts[:1])  # its bound_push too
    alone = InteriorPointSolver(max_wall_s=30.0, settings=first).solve(horizon)
    every = InteriorPointSolver(max_wall_s=30.0, settings=MULTISTART).solve(horizon)
    cut = InteriorPointSolver(max_wall_s=30.0,
                              settings=replace(MULTISTART, improve_within=0.0)).solve(horizon)
    assert alone.found and cut.found
    assert (cut.iterations, cut.cost) == (alone.iterations, alone.cost)
    assert every.iterations > alone.iterations and every.cost <= alone.cost


def test_the_first_plan_is_handed_on_once_while_starts_for_a_lower_cost_run():
    """``on_plan`` gets the first start's plan, once, before the next start; the solve's own
    plan is the same as without it and no costlier. A solve that runs no further start
    (one start; the others cut at ``improve_within``) hands nothing on."""
    horizon = prepare(_scenario_a(14.0, [-0.00968, 0.00946], N=10))
    first = replace(MULTISTART, cold_starts=MULTISTART.cold_starts[:1])
    alone = InteriorPointSolver(max_wall_s=30.0, settings=first).solve(horizon)
    plain = InteriorPointSolver(max_wall_s=30.0, settings=MULTISTART).solve(horizon)
    handed: list = []
    every = InteriorPointSolver(max_wall_s=30.0, settings=MULTISTART).solve(
        horizon, on_plan=handed.append)
    assert len(handed) == 1 and handed[0].found
    assert np.array_equal(handed[0].v, alone.v) and np.array_equal(handed[0].xi, alone.xi)
    assert handed[0].iterations == alone.iterations
    assert np.array_equal(every.v, plain.v) and np.array_equal(every.xi, plain.xi)
    assert every.iterations == plain.iterations > alone.iterations
    assert every.cost <= handed[0].cost
    for settings in (first, replace(MULTISTART, improve_within=0.0)):
        nothing: list = []
        InteriorPointSolver(max_wall_s=30.0, settings=settings).solve(horizon,
                                                                      on_plan=nothing.append)
        assert nothing == []


def test_a_plan_handed_on_in_time_stays_found_when_the_solve_ends_late():
    """A stall after the first plan (here in the caller's own ``on_plan``) past the wall-time
    limit: the later starts are not run, and the solve returns that plan found, its
    ``wall_s`` past the limit (the MPC counts it late)."""
    horizon = prepare(_scenario_a(14.0, [-0.00968, 0.00946], N=10))
    limit = 0.2
    handed: list = []

    def stall(plan):
        handed.append(plan)
        time.sleep(1.5 * limit)

    solution = InteriorPointSolver(max_wall_s=limit, settings=MULTISTART).solve(
        horizon, on_plan=stall)
    assert len(handed) == 1 and handed[0].found and handed[0].wall_s < limit
    assert solution.found and solution.wall_s > limit
    assert np.array_equal(solution.v, handed[0].v) and solution.cost == handed[0].cost


def test_rescue_starts_run_only_when_no_start_found_a_plan():
    """The bench's m = 1, N = 10 sequence: its first instant caps the references' start at
    200 iterations, a rescue start finds it; the next instant is found by the first start,
    which the rescue starts leave as it is."""
    from vicmpc.services.supervisor.bench_problems import closed_loop_problems

    first, second = (prepare(p) for p in closed_loop_problems(1, 10, 2))
    without = InteriorSettings(rescue_starts=())

    def solve(horizon, settings=None):
        return InteriorPointSolver(max_wall_s=30.0, settings=settings).solve(horizon)

    capped, rescued = solve(first, without), solve(first)
    assert not capped.found and capped.status == "Maximum_Iterations_Exceeded"
    assert rescued.found and rescued.iterations > capped.iterations
    plain, same = solve(second, without), solve(second)
    assert plain.found and (same.cost, same.iterations) == (plain.cost, plain.iterations)
    assert np.array_equal(same.v, plain.v)
