"""The benchmark's rows and statistics, and each solver in its own closed loop."""

import numpy as np
import pytest

from vicmpc.common.horizon import predict, prepare
from vicmpc.common.solvers import make_solver
from vicmpc.common.solvers.bounded import SOLVE_TIMEOUT_S, TIMED_OUT
from vicmpc.services.supervisor.bench import (
    Record,
    _own_closed_loops,
    _ratios,
    _row,
    _scaling,
    _solve_all,
    robustness,
)
from vicmpc.services.supervisor.bench_problems import closed_loop, closed_loop_problems


def test_rows_compare_against_the_reference_and_fit_the_growth():
    problems = closed_loop_problems(3, 10, 2)
    results = _solve_all(make_solver("reference", max_wall_s=60.0), problems, warm=True)
    row = _row("reference", "closed-loop", 3, 10, "warm", results, results)
    assert row["cost_ratio_median"] == 1.0 and row["no_worse_fraction"] == 1.0
    assert row["terminal_ok_fraction"] == 1.0 and row["problems"] == 2
    worse = [r._replace(cost=2.0 * r.cost + 1.0) for r in results]
    assert _row("x", "closed-loop", 3, 10, "warm", worse, results)["no_worse_fraction"] == 0.0
    linear = [{"solver": "s", "family": "f", "m": 1, "start": "cold", "N": N,
               "median_ms": 0.5 * N} for N in (10, 30, 100)]
    assert _scaling(linear)[0]["exponent"] == pytest.approx(1.0)


def test_speedups_are_reported_for_every_solver_against_the_reference():
    rows = [{"solver": s, "family": "f", "m": 6, "N": 30, "start": "warm", "median_ms": t}
            for s, t in (("reference", 60.0), ("fast", 2.0), ("candidate", 3.0))]
    speedups = {r["solver"]: r["speedup_median"] for r in _ratios(rows)}
    assert speedups == pytest.approx({"fast": 30.0, "candidate": 20.0})


def test_own_closed_loop_follows_the_solvers_plan_and_is_compared_on_the_same_problems():
    fast = make_solver("fast", max_wall_s=60.0)
    loop = closed_loop(fast, 3, 10, 3)
    first, plan, _ = loop[0]
    assert plan.found
    assert np.allclose(loop[1][0].z0, predict(prepare(first), plan.v, plan.xi)[1], atol=1e-12)
    instances = {"reference": make_solver("reference", max_wall_s=60.0), "fast": fast}
    rows = _own_closed_loops(instances, 3, 10, 3, log=lambda _: None)
    assert [(r["solver"], r["start"]) for r in rows] == [("fast", "own"),
                                                           ("reference", "own-fast")]
    assert all(r["problems"] == 3 for r in rows)  # 4 solved, the cold first not reported
    # the fast solver's own loop stays feasible, and the reference solved those problems too
    assert rows[0]["found_fraction"] == 1.0 and rows[0]["terminal_ok_fraction"] == 1.0
    assert rows[1]["found_fraction"] == 1.0 and rows[0]["no_worse_fraction"] == 1.0
    speedups = _ratios(rows)
    assert [s["start"] for s in speedups] == ["own"] and speedups[0]["speedup_median"] > 0


def test_rows_compare_against_fatrop_when_it_runs():
    problems = closed_loop_problems(3, 10, 2)
    records = _solve_all(make_solver("reference", max_wall_s=60.0), problems, warm=False)
    lost = [r._replace(found=False) for r in records[:1]] + records[1:]
    worse = [r._replace(cost=3.0 * r.cost + 1.0) for r in records]
    row = _row("fast", "closed-loop", 3, 10, "cold", lost, records, yardstick=records)
    assert row["found_where_fatrop_found"] == 0.5 and row["no_worse_fatrop_fraction"] == 0.5
    assert row["cost_ratio_fatrop_median"] == 1.0
    row = _row("fast", "closed-loop", 3, 10, "cold", worse, records, yardstick=records)
    assert row["no_worse_fatrop_fraction"] == 0.0 and row["found_where_fatrop_found"] == 1.0
    assert row["better_than_fatrop_fraction"] == 0.0
    assert _row("fast", "closed-loop", 3, 10, "cold", records, records,
                yardstick=worse)["better_than_fatrop_fraction"] == 1.0
    assert robustness([row, {**row, "solver": "fatrop"}]) == [{
        key: row[key] for key in ("solver", "family", "m", "N", "start", "problems",
                                  "found_where_fatrop_found", "no_worse_fatrop_fraction",
                                  "better_than_fatrop_fraction", "fatrop_timeouts",
                                  "median_ms", "first_median_ms")}]
    assert "no_worse_fatrop_fraction" not in _row("fast", "f", 3, 10, "cold", records, records)


def test_fatrop_solves_cut_at_the_timeout_are_counted_on_its_rows_and_the_rows_against_it():
    """A cut solve (its status says so; one at its iteration cap that took half the timeout
    is not one) is not found and has no plan (cost inf)."""
    ours = [Record(0.001, 8, 1.0, True, True, "Solve_Succeeded", 0.001)] * 3
    fatrop = [Record(0.002, 12, 1.0, True, True, "Solve_Succeeded", 0.002),
              Record(SOLVE_TIMEOUT_S + 0.01, 0, np.inf, False, False, TIMED_OUT,
                     SOLVE_TIMEOUT_S + 0.01),
              Record(0.5 * SOLVE_TIMEOUT_S, 1000, 2.0, False, True,
                     "Maximum_Iterations_Exceeded", 0.5 * SOLVE_TIMEOUT_S)]
    row = _row("fatrop", "closed-loop", 1, 10, "own-fast", fatrop, ours, yardstick=fatrop)
    assert row["timeouts"] == 1 and row["fatrop_timeouts"] == 1
    versus = _row("fast", "closed-loop", 1, 10, "own", ours, ours, yardstick=fatrop)
    assert "timeouts" not in versus and versus["fatrop_timeouts"] == 1
    assert versus["found_where_fatrop_found"] == 1.0 and versus["no_worse_fatrop_fraction"] == 1.0
    assert robustness([versus])[0]["fatrop_timeouts"] == 1


def test_speedups_against_fatrop_are_reported():
    rows = [{"solver": s, "family": "f", "m": 6, "N": 30, "start": "warm", "median_ms": t}
            for s, t in (("reference", 60.0), ("fatrop", 30.0), ("fast", 2.0))]
    ratios = {r["solver"]: r for r in _ratios(rows)}
    assert ratios["fast"]["speedup_vs_fatrop_median"] == pytest.approx(15.0)
    assert "speedup_vs_fatrop_median" not in ratios["fatrop"]
