"""``vicmpc-loop``'s command line, declared once for the service and the bench."""

from __future__ import annotations

import argparse

from vicmpc.common.loopcore import STRATEGIES
from vicmpc.common.scenarios import SCENARIOS

from ..affinity import add_cpus_argument
from ..plant_flags import add_plant_arguments
from ..transport import add_zenoh_arguments

#: Seconds before a deadline the loop stops sleeping and spins (default of --spin).
SPIN = 2e-4
#: Longest --spin [s]: on the realtime and robot clocks the loop's other threads (zenoh's) run
#: on its CPU, below its priority, in the time it sleeps.
MAX_SPIN = 5e-4
#: Least --spin [s] that leaves room for --warm-caches before the deadline.
WARM_SPIN = 1e-4
#: The loop clocks: deadlines on the host's clock, simulated time, the robot's packets.
CLOCKS = ("realtime", "sim", "robot")


def spin_seconds(text: str) -> float:
    """``--spin``'s type: seconds from 0 to :data:`MAX_SPIN`."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= MAX_SPIN:
        raise argparse.ArgumentTypeError(
            f"give seconds from 0 to {MAX_SPIN:g}, got {text!r}: zenoh's threads run on the "
            "loop's CPU while it sleeps, so it may not spin most of a period")
    return value


def warms_caches(args: argparse.Namespace, clock: str) -> bool:
    """Whether the loop warms its caches before each deadline: ``--warm-caches on``, on the
    realtime clock (the only one that waits for deadlines), with a spin that leaves room."""
    return args.warm_caches == "on" and clock == "realtime" and args.spin >= WARM_SPIN


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vicmpc-loop", description="the 1 kHz impedance loop")
    p.add_argument("--scenario", choices=SCENARIOS, default="paper-fr3-contact")
    p.add_argument("--strategy", choices=STRATEGIES, default="mpc")
    p.add_argument("--clock", choices=CLOCKS, default=None,
                   help="realtime (default), sim, or robot (--plant franka: the robot paces)")
    add_plant_arguments(p)
    p.add_argument("--friction", choices=("on", "off"), default=None)
    p.add_argument("--decimation", type=int, default=1, help="publish every k-th state")
    p.add_argument("--plan-max-age", type=float, default=None,
                   help="seconds after t_j a plan is still followed (default: its horizon T)")
    p.add_argument("--sim-wait", type=float, default=30.0,
                   help="sim clock: seconds to wait for the plan of a sample instant")
    p.add_argument("--status-period", type=float, default=0.5, help="seconds between status")
    p.add_argument("--duration", type=float, default=None, help="exit at this loop time [s]")
    p.add_argument("--rt-priority", type=int, default=80, help="SCHED_FIFO priority, 0 = off")
    p.add_argument("--spin", type=spin_seconds, default=SPIN,
                   help="realtime clock: seconds before each deadline spent spinning instead "
                        f"of sleeping (default {SPIN:g}, at most {MAX_SPIN:g}: the longer, the "
                        "warmer the caches, the less time zenoh's threads have)")
    p.add_argument("--warm-caches", choices=("on", "off"), default="on",
                   help="realtime clock: run the task dynamics once more on the last state at "
                        "the spin's start, so that the tick finds its code and data in the "
                        f"caches (default on; needs a --spin of at least {WARM_SPIN:g} s)")
    p.add_argument("--cpu-latency", type=int, default=0, metavar="US",
                   help="the CPUs' wake-up latency asked of the kernel while the loop runs, "
                        "in µs (/dev/cpu_dma_latency, root only; default 0: idle CPUs poll "
                        "instead of halting; -1 leaves the host's). The sim clock asks only "
                        "while a run goes on")
    add_cpus_argument(p)
    start = p.add_mutually_exclusive_group()
    start.add_argument("--autostart", dest="autostart", action="store_true", default=None,
                       help="run at once (default for the realtime and robot clocks)")
    start.add_argument("--wait-start", dest="autostart", action="store_false",
                       help="wait for cmd/start (default for the sim clock)")
    add_zenoh_arguments(p, identity="loop")
    return p
