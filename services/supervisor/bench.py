"""``vicmpc bench mpc``: the solver backends side by side, in one process.

The problems are closed-loop sequences of OCPs, a family per task dimension m, each for a grid
of horizon lengths N (:mod:`.bench_problems`).

Every solver solves every problem cold (from the references) and warm (in sequence order,
from its own previous plan shifted by one step; the first problem of a sequence has no
previous plan, so the warm rows report the problems after it). The fixed sequence follows
the reference's plans, so another solver's warm start may not predict the next state (it
found a different local optimum); rows with ``start = "own"`` therefore also run each
solver in its own closed loop (its plan moves the state), with the reference (and FATROP,
for the other solvers' loops) solving the same problems warm as ``start = "own-<solver>"``.
Cost ratios compare a solver's cost with the reference's on the same problem and start
((c + 1e-9) / (c_ref + 1e-9), so two zero costs compare as 1) and, when ``fatrop`` runs,
with FATROP's (the yardstick of ``fast``: the ``*_fatrop`` fields and :func:`robustness`);
``terminal_ok`` re-simulates each plan with the exact dynamics; ``first_median_ms`` and
``first_p90_ms`` time a solve's first plan (the one a backend hands on while it looks for a
cheaper one, else its own). With
``--problems FILE`` (default ``tests/data/ocp_problems.json.gz`` when present) the recorded
closed-loop problems are solved too (rows with ``family = recorded``).

FATROP runs in a worker process of its own whose solves are cut after
:data:`~vicmpc.common.solvers.bounded.SOLVE_TIMEOUT_S` (libfatrop 1.1.8 never returns from
some warm solves: :mod:`vicmpc.common.solvers.bounded`): a cut solve is not found and has no
plan (cost inf), and the rows count them (``timeouts`` on FATROP's rows, ``fatrop_timeouts``
on the rows compared with FATROP).
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from vicmpc.common.horizon import predict, prepare, terminal_excess
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.solution import Solution
from vicmpc.common.solvers import make_solver
from vicmpc.common.solvers.bounded import SOLVE_TIMEOUT_S, TIMED_OUT, BoundedSolver

from .bench_problems import closed_loop, closed_loop_problems, load_recorded, solve_timed

GRID_N = (10, 26, 30, 50, 100)
GRID_M = (1, 3, 6)
WALL_S = 60.0  # every backend's wall-time limit of one solve [s]


class Record(NamedTuple):
    """One solve of the bench."""

    wall_s: float  #: the solve's wall time [s]
    iterations: int
    cost: float
    found: bool
    terminal_ok: bool  #: the terminal box met under the exact dynamics
    status: str
    first_s: float  #: wall time to its first plan [s] (:func:`.bench_problems.solve_timed`)


def _record(problem: OcpProblem, solution: Solution, first_s: float) -> Record:
    horizon = prepare(problem)
    excess = terminal_excess(horizon, predict(horizon, solution.v, solution.xi)[-1])
    return Record(solution.wall_s, solution.iterations, solution.cost, solution.found,
                  bool(np.all(excess <= 1e-3 * problem.eps)), solution.status, first_s)


def _solve_all(solver, problems: list[OcpProblem], warm: bool) -> list[Record]:
    out, previous = [], None
    for problem in problems:
        solution, first = solve_timed(solver, prepare(problem), previous if warm else None)
        if warm:
            previous = solution if solution.found else None
        out.append(_record(problem, solution, first))
    return out


def _cost_ratio(results, other) -> np.ndarray:
    """(c + 1e-9) / (c_other + 1e-9) per problem; NaN where both are inf (neither has a plan:
    neither is no worse)."""
    with np.errstate(invalid="ignore"):
        return ((np.array([r.cost for r in results]) + 1e-9)
                / (np.array([r.cost for r in other]) + 1e-9))


def _row(solver: str, family: str, m: int, N: int, start: str, results, reference,
         yardstick=None) -> dict:
    """One row; ``yardstick``: FATROP's records on the same problems, if it ran."""
    wall = 1e3 * np.array([r.wall_s for r in results])
    first = 1e3 * np.array([r.first_s for r in results])
    ratio = _cost_ratio(results, reference)
    found = np.array([r.found for r in results])
    row = {
        "solver": solver, "family": family, "m": m, "N": N, "start": start,
        "problems": len(results),
        "median_ms": float(np.median(wall)), "p90_ms": float(np.percentile(wall, 90)),
        "p99_ms": float(np.percentile(wall, 99)), "max_ms": float(wall.max()),
        "first_median_ms": float(np.median(first)),
        "first_p90_ms": float(np.percentile(first, 90)),
        "iterations_median": float(np.median([r.iterations for r in results])),
        "cost_ratio_median": float(np.median(ratio)),
        "no_worse_fraction": float(np.mean(ratio <= 1.01)),
        "found_fraction": float(np.mean(found)),
        "terminal_ok_fraction": float(np.mean([r.terminal_ok for r in results])),
    }
    if solver == "fatrop":
        row["timeouts"] = _timeouts(results)
    if yardstick is not None:
        versus = _cost_ratio(results, yardstick)
        fatrop_found = np.array([r.found for r in yardstick])
        row.update({
            "cost_ratio_fatrop_median": float(np.median(versus)),
            "no_worse_fatrop_fraction": float(np.mean(found & (versus <= 1.01))),
            "better_than_fatrop_fraction": float(np.mean(found & (versus < 0.99))),
            "found_where_fatrop_found": float(np.mean(found | ~fatrop_found)),
            "fatrop_timeouts": _timeouts(yardstick),
        })
    return row


def _timeouts(fatrop) -> int:
    """FATROP's solves cut at SOLVE_TIMEOUT_S among its records (their status says so)."""
    return int(sum(r.status == TIMED_OUT for r in fatrop))


def run_bench(quick: bool, solvers: list[str], problems_file: Path | None,
              log=print) -> dict:
    instances = {name: BoundedSolver(name, max_wall_s=WALL_S) if name == "fatrop"
                 else make_solver(name, max_wall_s=WALL_S) for name in solvers}
    try:
        rows = _run_families(instances, quick, problems_file, log)
    finally:
        for solver in instances.values():
            if isinstance(solver, BoundedSolver):
                solver.close()
    return {"machine": _machine(), "rows": rows, "scaling": _scaling(rows),
            "ratios": _ratios(rows), "robustness": robustness(rows)}


def _run_families(instances: dict, quick: bool, problems_file: Path | None, log) -> list[dict]:
    """Every family's rows: cold and warm, then (closed loops) each solver's own loop."""
    grid_m = (1, 6) if quick else GRID_M
    grid_n = (10, 30) if quick else GRID_N
    count = 5 if quick else 20  # warm-started problems per sequence (after its cold first)
    rows = []
    families = [(f"closed-loop m={m}", m, N, None) for m in grid_m for N in grid_n]
    if problems_file is not None and problems_file.exists():
        recorded = load_recorded(problems_file)
        for N in sorted({p.N for p in recorded}):
            families.append(("recorded", 6, N, [p for p in recorded if p.N == N]))
    for family, m, N, given in families:
        problems = given if given is not None else closed_loop_problems(m, N, count + 1)
        for solver in instances.values():  # the first call builds (and compiles) per shape
            _solve_all(solver, problems[:1], warm=False)
        for start in ("cold", "warm"):
            results = {name: _warm_part(_solve_all(solver, problems, warm=start == "warm"),
                                        start == "warm")
                       for name, solver in instances.items()}
            reference = results.get("reference", next(iter(results.values())))
            for name in instances:
                row = _row(name, family.split(" ")[0], m, N, start, results[name], reference,
                           results.get("fatrop"))
                rows.append(row)
                log(_format(row))
        if given is None and "reference" in instances:
            rows += _own_closed_loops(instances, m, N, count, log)
    return rows


def _warm_part(results: list, warm: bool) -> list:
    """A warm-started sequence's records without its first, which had no previous plan (it is
    a cold solve; the cold rows measure those)."""
    return results[1:] if warm and len(results) > 1 else results


def _own_closed_loops(instances: dict, m: int, N: int, count: int, log) -> list[dict]:
    """Rows ``start = "own"``: each solver in its own closed loop (its plan moves the state, so
    its warm start is consistent), against the reference (and FATROP, if it runs) warm on the
    same problems (``start = "own-<solver>"``)."""
    rows = []
    for name, solver in instances.items():
        if name == "reference":
            continue
        loop = closed_loop(solver, m, N, count + 1)
        problems = [p for p, _, _ in loop]
        own = _warm_part([_record(*solved) for solved in loop], True)
        others = {other: _warm_part(_solve_all(instances[other], problems, warm=True), True)
                  for other in ("reference", "fatrop") if other in instances and other != name}
        yardstick = others.get("fatrop")
        found = [_row(name, "closed-loop", m, N, "own", own, others["reference"], yardstick)]
        found += [_row(other, "closed-loop", m, N, f"own-{name}", records, others["reference"],
                       yardstick) for other, records in others.items()]
        for row in found:
            rows.append(row)
            log(_format(row))
    return rows


def _format(row: dict) -> str:
    return (f"{row['solver']:<10}{row['family']:<12}m={row['m']:<2} N={row['N']:<4}"
            f"{row['start']:<14} median {row['median_ms']:9.3f} ms  p90 {row['p90_ms']:9.3f}  "
            f"p99 {row['p99_ms']:9.3f}  max {row['max_ms']:9.3f}  "
            f"first {row['first_median_ms']:9.3f}  it {row['iterations_median']:5.0f}"
            f"  found {row['found_fraction']:.2f}"
            f"  cost ratio {row['cost_ratio_median']:.4f}  no worse {row['no_worse_fraction']:.2f}"
            f"  terminal ok {row['terminal_ok_fraction']:.2f}"
            + (f"  cut {row['timeouts']}" if "timeouts" in row else "") + (
                f"  vs fatrop {row['cost_ratio_fatrop_median']:.4f} no worse "
                f"{row['no_worse_fatrop_fraction']:.2f}" if "cost_ratio_fatrop_median" in row
                else ""))


def _ratios(rows: list[dict]) -> list[dict]:
    """reference median / solver median for every other solver and (family, m, N, start), and
    FATROP's median / the solver's where FATROP ran the same problems."""
    out = []
    by_key = {(r["solver"], r["family"], r["m"], r["N"], r["start"]): r for r in rows}
    for (solver, family, m, N, start), row in by_key.items():
        other_start = f"own-{solver}" if start == "own" else start
        if solver == "reference" or ("reference", family, m, N, other_start) not in by_key:
            continue
        ref = by_key[("reference", family, m, N, other_start)]
        ratio = {"solver": solver, "family": family, "m": m, "N": N, "start": start,
                 "speedup_median": ref["median_ms"] / row["median_ms"]}
        fatrop = by_key.get(("fatrop", family, m, N, other_start))
        if fatrop is not None and solver != "fatrop":
            ratio["speedup_vs_fatrop_median"] = fatrop["median_ms"] / row["median_ms"]
        out.append(ratio)
    return out


def robustness(rows: list[dict], solvers: tuple[str, ...] = ("fast", "fast-multistart")
               ) -> list[dict]:
    """Each of ``solvers`` against FATROP per family (m, N, start): where FATROP found, it
    found too, how often its cost is ≤ 1.01 × FATROP's (the bar: 1.0 and ≥ 0.95) and how
    often < 0.99 × (the problems are not convex: each solver's warm path reaches optima of
    its own, better or worse)."""
    return [{key: r[key] for key in ("solver", "family", "m", "N", "start", "problems",
                                     "found_where_fatrop_found", "no_worse_fatrop_fraction",
                                     "better_than_fatrop_fraction", "fatrop_timeouts",
                                     "median_ms", "first_median_ms")}
            for r in rows if r["solver"] in solvers and "no_worse_fatrop_fraction" in r]


def _scaling(rows: list[dict]) -> list[dict]:
    """Fitted exponent k of median time ∝ N^k per solver, family, m and start."""
    out = []
    keys = {(r["solver"], r["family"], r["m"], r["start"])
            for r in rows if r["family"] != "recorded"}
    for solver, family, m, start in sorted(keys):
        points = [(r["N"], r["median_ms"]) for r in rows
                  if (r["solver"], r["family"], r["m"], r["start"]) == (solver, family, m, start)]
        if len(points) >= 2:
            n, t = np.log([p[0] for p in points]), np.log([p[1] for p in points])
            out.append({"solver": solver, "family": family, "m": m, "start": start,
                        "exponent": float(np.polyfit(n, t, 1)[0])})
    return out


def _machine() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(),
            "processor": platform.processor() or "unknown", "cpus": os.cpu_count(),
            "casadi": ca.__version__, "date": time.strftime("%Y-%m-%d")}


def cmd_bench(args) -> int:
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    problems = Path(args.problems) if args.problems else Path("tests/data/ocp_problems.json.gz")
    report = run_bench(args.quick, solvers, problems)
    print("\nspeed-up (reference median / solver median):")
    for r in report["ratios"]:
        versus = (f"  (FATROP median / solver median {r['speedup_vs_fatrop_median']:.1f}×)"
                  if "speedup_vs_fatrop_median" in r else "")
        print(f"  {r['solver']:<10}{r['family']:<12} m={r['m']:<2} N={r['N']:<4} "
              f"{r['start']:<5} {r['speedup_median']:8.1f}×{versus}")
    print("median time vs N (fitted exponent k in t ∝ N^k):")
    for r in report["scaling"]:
        print(f"  {r['solver']:<10} m={r['m']:<2} {r['start']:<5} k = {r['exponent']:.2f}")
    if report["robustness"]:
        print("fast and fast-multistart against FATROP (found where FATROP found; cost ≤ "
              f"1.01 × FATROP's; FATROP's solves cut at {SOLVE_TIMEOUT_S:g} s, not found):")
    for r in report["robustness"]:
        print(f"  {r['solver']:<16}{r['family']:<12} m={r['m']:<2} N={r['N']:<4} {r['start']:<10} "
              f"{r['problems']:3d} problems  found {r['found_where_fatrop_found']:.2f}  "
              f"no worse {r['no_worse_fatrop_fraction']:.2f}  better "
              f"{r['better_than_fatrop_fraction']:.2f}  FATROP cut {r['fatrop_timeouts']}  "
              f"median {r['median_ms']:.2f} ms, to the first plan {r['first_median_ms']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(report["rows"] if args.rows_only else report,
                                              indent=2))
    return 0
