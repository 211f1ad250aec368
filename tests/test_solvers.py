"""What every backend behind make_solver shares: names, the build step, the wall-time limit;
and the fast backend on the fixed set of problems recorded from closed loops of B and C."""

from pathlib import Path

import numpy as np
import pytest

from vicmpc.common.errors import ProblemError
from vicmpc.common.horizon import predict, prepare, terminal_excess
from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES, make_solver

from .support.problems import fr3_like_problem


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
    from vicmpc.services.supervisor.bench_problems import load_recorded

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


def _as_robust_as_fatrop(ours: list, fatrop: list) -> float:
    """The share of problems where ours is no worse than FATROP's (cost ≤ 1.01 × FATROP's,
    ``bench._cost_ratio``'s 1e-9), after asserting it found wherever FATROP found (each a
    ``bench.Record``)."""
    pairs = list(zip(ours, fatrop, strict=True))
    assert all(mine.found or not theirs.found for mine, theirs in pairs)
    return float(np.mean([mine.found and mine.cost + 1e-9 <= 1.01 * (theirs.cost + 1e-9)
                          for mine, theirs in pairs]))


@pytest.mark.parametrize("m, N, count, warm", [(1, 10, 21, False), (1, 10, 21, True),
                                                (6, 30, 8, False), (6, 30, 8, True)],
                         ids=["m1-N10-cold", "m1-N10-warm", "m6-N30-transient-cold",
                              "m6-N30-transient-warm"])
def test_fast_multistart_is_as_robust_as_fatrop_on_closed_loop_sequences(m, N, count, warm):
    """The bench's closed-loop families (the reference's sequence from the scenario's start):
    found wherever FATROP finds, and cost ≤ 1.01 × FATROP's on ≥ 95 % (a subset of the
    problems of ``vicmpc bench mpc``; warm: after the first, as the bench counts them)."""
    from vicmpc.services.supervisor.bench import _solve_all, _warm_part
    from vicmpc.services.supervisor.bench_problems import closed_loop_problems

    problems = closed_loop_problems(m, N, count)
    fatrop, fast = (_warm_part(_solve_all(make_solver(name, max_wall_s=30.0), problems, warm),
                               warm) for name in ("fatrop", "fast-multistart"))
    assert _as_robust_as_fatrop(fast, fatrop) >= 0.95


def test_fast_multistart_in_its_own_closed_loop_is_as_robust_as_fatrop():
    """As in the MPC: each plan moves the state and warm-starts the next solve (m = 1,
    N = 10, where plain ``fast``'s warm starts stay in worse basins); FATROP solves the same
    problems warm."""
    from vicmpc.services.supervisor.bench import _record, _solve_all, _warm_part
    from vicmpc.services.supervisor.bench_problems import closed_loop

    loop = closed_loop(make_solver("fast-multistart", max_wall_s=30.0), 1, 10, 21)
    ours = _warm_part([_record(*solved) for solved in loop], True)
    fatrop = _warm_part(_solve_all(make_solver("fatrop", max_wall_s=30.0),
                                   [problem for problem, _, _ in loop], True), True)
    assert _as_robust_as_fatrop(ours, fatrop) >= 0.95


def test_fast_multistart_matches_fatrop_on_instants_where_one_start_does_not():
    """Instants where the default start's central path ends at 2–5 × FATROP's cost: cold, the
    bench's m = 1, N = 10 problem 14 and m = 6, N = 30 problem 5; warm from its own plan of
    the problem before, the recorded N = 26 problem 4 (scenario B's transient; cold, its
    starts end at 2.8 × FATROP's there too: the one problem of that family they miss)."""
    from vicmpc.services.supervisor.bench_problems import closed_loop_problems, load_recorded

    recorded = [p for p in load_recorded(RECORDED) if p.N == 26]
    fatrop, fast = (make_solver(name, max_wall_s=30.0) for name in ("fatrop", "fast-multistart"))
    before = fast.solve(prepare(recorded[3]))
    assert before.found, before.status
    for problem, warm in ((recorded[4], before), (closed_loop_problems(1, 10, 15)[14], None),
                          (closed_loop_problems(6, 30, 6)[5], None)):
        horizon = prepare(problem)
        theirs, ours = fatrop.solve(horizon), fast.solve(horizon, warm)
        assert theirs.found and ours.found, ours.status
        assert ours.cost <= 1.01 * theirs.cost
