"""A backend in a kept worker process: a hung FATROP solve is cut and counted, a normal one is
the direct solve."""

import json
from pathlib import Path

import numpy as np

from vicmpc.common.horizon import Horizon, prepare
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.solution import Solution
from vicmpc.common.solvers.bounded import TIMED_OUT, BoundedSolver
from vicmpc.common.solvers.fatrop import FatropSolver

from .support.problems import fr3_like_problem

HANG = Path(__file__).parent / "data" / "fatrop_hang.json"


def _hang() -> tuple[Horizon, Solution]:
    """The recorded problem and the warm plan FATROP does not return from (HANG's "about")."""
    data = json.loads(HANG.read_text())
    horizon = prepare(OcpProblem.from_dict(data["problem"]))
    warm = data["warm"]
    # FATROP starts from the plan shifted by its times alone (initial_guess)
    plan = Solution(found=True, status="Solve_Succeeded", solver="fatrop",
                    v=np.array(warm["v"]), xi=np.array(warm["xi"]), H=np.array(warm["H"]),
                    t0=warm["t0"], dt=warm["dt"], cost=float("nan"), iterations=0,
                    wall_s=0.0, terminal_excess=np.zeros(2 * horizon.m))
    return horizon, plan


def test_a_hung_solve_is_cut_counted_and_the_next_solve_has_a_new_worker():
    horizon, warm = _hang()
    bounded = BoundedSolver("fatrop", max_wall_s=30.0, timeout_s=2.0)
    try:
        bounded.build(horizon.m, horizon.N)  # outside the timeout
        first = bounded._worker[0].pid
        cut = bounded.solve(horizon, warm)
        assert cut.status == TIMED_OUT, (
            f"FATROP returned ({cut.status}) from the solve {HANG} records as hanging: "
            "record one it does not return from, or drop the bound if none is left")
        assert not cut.found and cut.cost == np.inf and np.all(np.isnan(cut.v))
        assert cut.wall_s >= 2.0 and bounded.timeouts == 1 and bounded._worker is None
        cold = bounded.solve(horizon)  # a new worker builds again, then solves
        assert cold.found, cold.status
        assert bounded.timeouts == 1 and bounded._worker[0].pid != first
    finally:
        bounded.close()
    assert bounded._worker is None


def test_a_solve_through_the_bound_is_the_direct_solve_in_one_kept_worker():
    horizon = prepare(fr3_like_problem(np.random.default_rng(2), N=10))
    direct, bounded = FatropSolver(max_wall_s=30.0), BoundedSolver("fatrop", max_wall_s=30.0)
    try:
        cold = direct.solve(horizon)
        pairs = [(cold, bounded.solve(horizon))]
        worker = bounded._worker[0].pid
        pairs.append((direct.solve(horizon, cold), bounded.solve(horizon, pairs[0][1])))
        assert bounded._worker[0].pid == worker and bounded.timeouts == 0
    finally:
        bounded.close()
    for ours, theirs in pairs:
        assert ours.found and theirs.found, theirs.status
        assert (theirs.status, theirs.iterations, theirs.cost, theirs.solver) == (
            ours.status, ours.iterations, ours.cost, ours.solver)
        assert np.array_equal(theirs.v, ours.v) and np.array_equal(theirs.xi, ours.xi)
