"""The ``vicmpc`` verbs against the running services: their arguments (the verbs themselves
are in :mod:`.live`, :mod:`.fleet` and :mod:`.soak`).

    vicmpc up | down | status | kref set|load | force apply | scenario run | record
    vicmpc recover | watch | router | fleet | soak
"""

from __future__ import annotations

import argparse

from vicmpc.common.errors import VicmpcError
from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.scenarios import SCENARIOS
from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES

from ..loop.arguments import MAX_SPIN, SPIN, spin_seconds
from ..plant_flags import add_plant_arguments, choose_clock
from ..transport import add_zenoh_arguments, robot_id
from .arguments import on_off


def add_live_parsers(sub) -> None:
    """Add every verb against the running services to the subparsers ``sub``."""
    from .soak import add_parser as add_soak

    _lifecycle_parsers(sub)
    _input_parsers(sub)
    _observer_parsers(sub)
    add_soak(sub, _zenoh)


def _zenoh(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    add_zenoh_arguments(parser)
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="seconds to wait for the services")
    return parser


def _start_flags(parser: argparse.ArgumentParser) -> None:
    when = parser.add_mutually_exclusive_group()
    when.add_argument("--at", type=float, help="start time on the loop clock [s]")
    when.add_argument("--in", dest="in_", type=float, default=0.0,
                      help="start this many seconds after the loop's current time (default 0)")


def _lifecycle_parsers(sub) -> None:
    """up, down, recover, router: what starts, stops and clears the services."""
    from . import live

    up = _zenoh(sub.add_parser("up", help="spawn loop, MPC and supervisor, each its own process"))
    up.add_argument("--clock", choices=("realtime", "sim"), default="realtime")
    up.add_argument("--scenario", choices=SCENARIOS, default="paper-fr3-contact")
    up.add_argument("--strategy", choices=STRATEGIES, default="mpc")
    up.add_argument("--solver", choices=SOLVER_NAMES, default=DEFAULT_SOLVER)
    up.add_argument("--friction", choices=("on", "off"), default=None)
    up.add_argument("--rt-priority", type=int, default=None,
                    help="the loop's SCHED_FIFO priority, 0 = off (default: the loop's, 80)")
    up.add_argument("--spin", type=spin_seconds, default=None,
                    help=f"the loop's --spin: seconds of each period it spins before its "
                         f"deadline (default: the loop's, {SPIN:g}; at most {MAX_SPIN:g})")
    up.add_argument("--warm-caches", choices=("on", "off"), default=None,
                    help="the loop's --warm-caches: the task dynamics run once more at the spin's "
                         "start, warming the caches for the tick (default: the loop's, on)")
    up.add_argument("--cpu-latency", type=int, default=None, metavar="US",
                    help="the loop's --cpu-latency: the CPUs' wake-up latency [µs] it asks "
                         "for while it runs (default: the loop's, 0; -1 leaves the host's)")
    up.add_argument("--cpus", default=None,
                    help="the loop's and the MPC's --cpus (default: theirs, auto)")
    up.add_argument("--run-dir", help="pid file and logs (default runs/live/ROBOT)")
    up.add_argument("--services", type=live.parse_services, default=live.SERVICES,
                    help="which of loop,mpc,supervisor run on this host (default all)")
    add_plant_arguments(up)
    up.set_defaults(func=_up, timeout=60.0)

    down = sub.add_parser("down", help="stop what 'vicmpc up' started")
    down.add_argument("--run-dir", help="as given to 'up' (default runs/live/ROBOT)")
    down.add_argument("--robot", default="fr3", type=robot_id,
                      help="robot id (for the default --run-dir)")
    down.set_defaults(func=live.cmd_down)

    recover = _zenoh(sub.add_parser("recover", help="clear the loop's fault and run again"))
    recover.set_defaults(func=live.cmd_recover)

    router = _zenoh(sub.add_parser("router", help="a zenoh router for multi-host setups"))
    router.set_defaults(func=live.cmd_router)


def _input_parsers(sub) -> None:
    """kref set|load, force apply, scenario run: what the supervisor sends the loop."""
    from . import live

    kref = sub.add_parser("kref", help="send a reference-stiffness schedule")
    kref_sub = kref.add_subparsers(dest="kref_command", required=True)
    for name in ("set", "load"):
        k = _zenoh(kref_sub.add_parser(name))
        if name == "set":
            what = k.add_mutually_exclusive_group(required=True)
            what.add_argument("--diag", type=float, nargs="+", help="constant diagonal K_ref")
            what.add_argument("--matrix", help="constant full K_ref as JSON rows")
            what.add_argument("--schedule", help="a schedule as JSON (see the README)")
        else:
            k.add_argument("file", help="a schedule as a JSON file")
        _start_flags(k)
        k.add_argument("--check-span", type=float, default=600.0,
                       help="validate SPD over this many seconds from the start")
        k.add_argument("--scenario", choices=SCENARIOS, default="paper-fr3-contact",
                       help="for the task dimension")
        k.set_defaults(func=live.cmd_kref, diag=None, matrix=None, schedule=None, file=None)

    force = sub.add_parser("force", help="apply an external wrench on the emulator")
    force_sub = force.add_subparsers(dest="force_command", required=True)
    apply = _zenoh(force_sub.add_parser("apply"))
    apply.add_argument("--wrench", type=float, nargs="+", required=True,
                       metavar="F", help="fx fy fz tx ty tz [N, Nm], world frame")
    apply.add_argument("--duration", type=float, required=True, help="seconds")
    _start_flags(apply)
    apply.set_defaults(func=live.cmd_force)

    scenario = sub.add_parser("scenario", help="drive a paper scenario over zenoh")
    scenario_sub = scenario.add_subparsers(dest="scenario_command", required=True)
    srun = _zenoh(scenario_sub.add_parser("run"))
    srun.add_argument("name", choices=SCENARIOS)
    srun.add_argument("--duration", type=float, default=None)
    srun.add_argument("--strategy", choices=STRATEGIES, default="mpc")
    srun.add_argument("--friction", type=on_off, default=None)
    srun.add_argument("--record", help="directory for trace.npz, metrics.json, figures")
    srun.add_argument("--no-plots", action="store_true")
    srun.add_argument("--quiet", action="store_true")
    srun.set_defaults(func=lambda a: live.cmd_scenario_run(_scenario_args(a)))


def _observer_parsers(sub) -> None:
    """status, record, watch, fleet: what reads the services."""
    from . import live
    from .fleet import cmd_fleet

    status = _zenoh(sub.add_parser("status", help="services, rates, latencies, rejections"))
    status.add_argument("--json", action="store_true")
    status.add_argument("--wait", type=float, default=1.2, help="seconds to listen")
    status.set_defaults(func=live.cmd_status)

    record = _zenoh(sub.add_parser("record", help="record state and gains to trace.npz"))
    record.add_argument("--out", required=True)
    record.add_argument("--duration", type=float, default=10.0, help="wall seconds")
    record.add_argument("--no-plots", action="store_true")
    record.add_argument("--format", choices=("npz", "mcap"), default="npz",
                        help="mcap: also write trace.mcap from the trace (needs vicmpc[mcap])")
    record.set_defaults(func=live.cmd_record)

    watch = _zenoh(sub.add_parser("watch", help="the supervisor's health watcher (see 'up')"))
    watch.add_argument("--period", type=float, default=5.0)
    watch.set_defaults(func=live.cmd_watch)

    fleet = _zenoh(sub.add_parser("fleet", help="every robot and service alive, as 'status'"))
    fleet.add_argument("--json", action="store_true")
    fleet.add_argument("--wait", type=float, default=1.2, help="seconds to listen")
    fleet.set_defaults(func=cmd_fleet)


def _up(args: argparse.Namespace) -> int:
    from . import live

    try:  # the loop's own rule, checked before anything starts
        choose_clock(args.plant, None if args.clock == "realtime" else args.clock, args.robot_ip)
    except ValueError as exc:
        raise VicmpcError(str(exc)) from None
    return live.cmd_up(args)


def _scenario_args(args: argparse.Namespace) -> argparse.Namespace:
    args.scenario = args.name
    return args
