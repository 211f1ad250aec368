"""``vicmpc-mpc``'s command line and its clock-dependent defaults."""

from __future__ import annotations

import argparse

from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES

from ..affinity import add_cpus_argument
from ..transport import add_zenoh_arguments

#: --period's default [s]: on a VM whose two CPUs share a physical core, an optimiser busy
#: on one slows the loop's tick on the other (README, "Measured on the wall clock")
REST = 0.005
#: --period's bound [s], below the loop's default plan age limit (T = 1 s in the scenarios)
PERIOD_LIMIT = 0.5


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vicmpc-mpc", description="the asynchronous MPC service")
    p.add_argument("--clock", choices=("realtime", "sim"), default="realtime")
    p.add_argument("--solver", choices=SOLVER_NAMES, default=DEFAULT_SOLVER)
    p.add_argument("--period", type=float, default=REST,
                   help="realtime clock: least seconds between solve starts; after it the "
                        "solve takes the next state to arrive, not one that waited (default "
                        f"{REST}: the optimiser's CPU mostly idle, which the loop's CPU "
                        "feels; 0: solve whenever a new state arrives and the last solve is "
                        "done)")
    add_cpus_argument(p)
    p.add_argument("--max-wall", type=float, default=None,
                   help="per-solve deadline [s] (default: the loop's MPC period, 80 ms in "
                        "the FR3 scenarios; sim clock: 10 s)")
    p.add_argument("--settings-timeout", type=float, default=None,
                   help="longest wait [s] for the loop's settings when its schedules changed "
                        "(default 0.25; sim clock: 10); a sample it does not get them for is "
                        "skipped and counted as stale_schedules")
    p.add_argument("--hang-limit", type=float, default=30.0,
                   help="exit if one solve exceeds this many seconds")
    p.add_argument("--status-period", type=float, default=0.5)
    add_zenoh_arguments(p, identity="mpc")
    return p


def parse_arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The flags, with the defaults that depend on the clock filled in."""
    p = parser()
    args = p.parse_args(argv)
    if args.clock == "sim" and args.max_wall is None:
        args.max_wall = 10.0
    if args.settings_timeout is None:
        args.settings_timeout = 10.0 if args.clock == "sim" else 0.25
    for name in ("max_wall", "settings_timeout"):  # max_wall None: the loop's MPC period
        value = getattr(args, name)
        if value is not None and not value > 0:
            p.error(f"--{name.replace('_', '-')} must be > 0 seconds")
    if not 0.0 <= args.period < PERIOD_LIMIT:
        p.error(f"--period must be at least 0 and below {PERIOD_LIMIT} s (a solve that rare "
                f"lets the loop's plans grow old); got {args.period}")
    return args
