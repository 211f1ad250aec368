"""The benchmark's problem sequences (services/supervisor/bench_problems.py)."""

import numpy as np
import pytest

from vicmpc.common.horizon import predict, prepare
from vicmpc.common.solvers import make_solver
from vicmpc.services.supervisor.bench_problems import closed_loop_problems


def test_closed_loop_sequence_follows_the_reference_plan():
    problems = closed_loop_problems(3, 10, 3)
    assert [p.t0 for p in problems] == pytest.approx([0.0, 0.1, 0.2])
    first = prepare(problems[0])
    plan = make_solver("reference", max_wall_s=60.0).solve(first)
    assert plan.found
    assert np.allclose(problems[1].z0, predict(first, plan.v, plan.xi)[1], atol=1e-7)
    assert problems[1].K_ref[0] == pytest.approx(problems[0].K_ref[1])  # shifted by one step
