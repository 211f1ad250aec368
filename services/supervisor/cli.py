"""The ``vicmpc`` command line.

In one process:

    vicmpc sim SCENARIO --strategy STRATEGY [--duration S] --out DIR
    vicmpc solve PROBLEM.json [--solver reference]
    vicmpc plot DIR
    vicmpc export TRACE.npz --format mcap --out FILE.mcap
    vicmpc compare SCENARIO… [--strategies a,b,…] [--duration S] --out DIR

Against the running services (see :mod:`.live`): up, down, status, kref, force, scenario,
record, recover, watch, router, fleet, soak (:mod:`.soak`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from vicmpc.common.errors import VicmpcError
from vicmpc.common.horizon import prepare
from vicmpc.common.inputs import output_dir, read_json
from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.metrics import summarise
from vicmpc.common.ocp import OcpProblem
from vicmpc.common.scenarios import SCENARIOS, make_scenario
from vicmpc.common.simulator import run
from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES, make_solver
from vicmpc.common.trace import check_trace

from .arguments import (
    check_bench_arguments,
    check_placement,
    check_seconds,
    load_run,
    on_off,
)
from .bench_host import add_parser as add_host_parser
from .cli_live import add_live_parsers
from .tracefile import write_trace


def _latency(value: str) -> float | str:
    if value == "measured":
        return value
    seconds = float(value)
    if not (np.isfinite(seconds) and seconds >= 0):
        raise argparse.ArgumentTypeError("latency is seconds ≥ 0 or 'measured'")
    return seconds


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def cmd_sim(args: argparse.Namespace) -> int:
    overrides = {}
    if args.solver:
        overrides["solver"] = args.solver
    if args.hold_first:
        overrides["hold_first"] = True
    if args.mpc_period:
        overrides["period"] = args.mpc_period
    scenario = make_scenario(args.scenario, friction=args.friction, **overrides)
    out = output_dir(args.out, "--out")
    started = time.perf_counter()

    def progress(t: float) -> None:
        if not args.quiet and int(t) % 5 == 0:
            print(f"  t = {t:5.1f} s  ({time.perf_counter() - started:6.1f} s wall)",
                  file=sys.stderr)

    result = run(scenario, args.strategy, args.duration, args.latency, progress)
    check_trace(result.trace)
    write_trace(out / "trace.npz", result.trace)
    metrics = summarise(result.trace, result.info)
    metrics["wall_s"] = time.perf_counter() - started
    metrics["info"] = result.info
    (out / "metrics.json").write_text(json.dumps(_jsonable(metrics), indent=2))
    figures = []
    if not args.no_plots:
        from .plots import write_figures

        figures = write_figures(result.trace, result.info, out)
    print(json.dumps(_jsonable({
        "out": str(out),
        "t_end": metrics["t_end"],
        "terminated": metrics["terminated"],
        "error_last_5s": metrics["error_last_5s"],
        "solve": metrics["solve"],
        "figures": [f.name for f in figures],
    }), indent=2))
    return 0


def cmd_solve(args: argparse.Namespace) -> int:
    problem = OcpProblem.from_dict(read_json(args.problem, "problem"))
    solver = make_solver(args.solver, max_wall_s=args.max_wall)
    solution = solver.solve(prepare(problem))
    print(json.dumps(_jsonable(solution.to_dict())))
    return 0 if solution.found else 3


def cmd_plot(args: argparse.Namespace) -> int:
    from .plots import write_figures

    directory = Path(args.dir)
    trace, info = load_run(directory)
    for path in write_figures(trace, info, directory):
        print(path)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from .export import write_mcap  # the optional extra loads only when asked

    trace_path = Path(args.trace)
    try:
        with np.load(trace_path) as data:
            trace = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise VicmpcError(f"cannot read {trace_path} as a trace.npz: {exc}") from exc
    try:
        check_trace(trace)
    except ValueError as exc:
        raise VicmpcError(f"{trace_path}: {exc}") from exc
    info_path = trace_path.with_name("metrics.json")
    info = json.loads(info_path.read_text()).get("info", {}) if info_path.exists() else {}
    print(json.dumps(write_mcap(trace, info, Path(args.out))))
    return 0


def _bench(args: argparse.Namespace) -> int:
    check_bench_arguments(args)
    from .bench import cmd_bench  # CasADi codegen and the grid load only when asked

    return cmd_bench(args)


def _bench_loop(args: argparse.Namespace) -> int:
    from .bench_loop import cmd_bench_loop

    return cmd_bench_loop(args)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vicmpc", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="run a paper scenario in simulated time, in one process")
    sim.add_argument("scenario", choices=SCENARIOS)
    sim.add_argument("--strategy", choices=STRATEGIES, default="mpc")
    sim.add_argument("--duration", type=float, help="seconds (default: the scenario's)")
    sim.add_argument("--out", required=True, help="directory for trace.npz, metrics.json, PNGs")
    sim.add_argument("--friction", type=on_off, default=None,
                     help="joint damping and friction in the emulator: on|off "
                          "(default: off for paper-1dof/paper-fr3, on for paper-fr3-contact)")
    sim.add_argument("--solver", choices=SOLVER_NAMES, default=None)
    sim.add_argument("--latency", type=_latency, default=0.0,
                     help="modelled solve latency in seconds, or 'measured' (default 0)")
    sim.add_argument("--hold-first", action="store_true",
                     help="apply only each plan's first element (the paper) instead of "
                          "following the plan in time")
    sim.add_argument("--mpc-period", type=float, help="seconds between solves")
    sim.add_argument("--no-plots", action="store_true")
    sim.add_argument("--quiet", action="store_true")
    sim.set_defaults(func=cmd_sim)

    solve = sub.add_parser("solve", help="solve one OCP from PROBLEM.json, print JSON")
    solve.add_argument("problem")
    solve.add_argument("--solver", choices=SOLVER_NAMES, default=DEFAULT_SOLVER)
    solve.add_argument("--max-wall", type=float, default=10.0, help="wall-time limit [s]")
    solve.set_defaults(func=cmd_solve)

    plot = sub.add_parser("plot", help="(re)write the figures of a run directory")
    plot.add_argument("dir")
    plot.set_defaults(func=cmd_plot)
    export = sub.add_parser("export", help="write a trace.npz as a recording viewers open")
    export.add_argument("trace", help="a trace.npz (metrics.json beside it is read if present)")
    export.add_argument("--format", choices=("mcap",), default="mcap",
                        help="mcap: protobuf channels for Foxglove and Rerun")
    export.add_argument("--out", required=True, help="the file to write, e.g. run.mcap")
    export.set_defaults(func=cmd_export)
    from .compare import add_parser as add_compare

    add_compare(sub)
    bench = sub.add_parser("bench", help="benchmarks, side by side in one run")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    mpc = bench_sub.add_parser("mpc", help="the solvers side by side, cold and warm")
    mpc.add_argument("--quick", action="store_true", help="a smaller grid (under a minute)")
    mpc.add_argument("--solvers", default="reference,fatrop,fast,fast-multistart",
                     help="comma-separated backends (the reference and FATROP are the "
                          "yardsticks)")
    mpc.add_argument("--json", help="write the rows (and scaling, machine) as JSON")
    mpc.add_argument("--rows-only", action="store_true", help="--json writes only the rows")
    mpc.add_argument("--problems", help="recorded problems (default tests/data/...json.gz)")
    mpc.set_defaults(func=_bench)
    loop = bench_sub.add_parser("loop", help="the 1 kHz tick part by part, the floor, sim speed")
    loop.add_argument("--quick", action="store_true", help="3000 ticks, scenario C's sim only")
    loop.add_argument("--json", help="write the rows, floor and sim speeds as JSON")
    loop.set_defaults(func=_bench_loop)
    add_host_parser(bench_sub)
    add_live_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        check_seconds(args)
        check_placement(args)
        return args.func(args)
    except VicmpcError as exc:
        print(f"vicmpc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
