"""``vicmpc bench host``: whether this host can hold a 1 kHz deadline at all.

A thread placed as the loop places itself (``--cpus``, SCHED_FIFO at ``--rt-priority`` when
permitted, the CPUs' wake-up latency held at 0 µs) runs as the loop does for ``--seconds``:
each 1 ms period it sleeps until :data:`EARLY_S` before its deadline, then spins on the clock
until :data:`BUSY_S` past it. A stall is a gap longer than :data:`GAP_S` between two
consecutive readings while it spins, or a wake-up later than that past the deadline (by how
much): time in which it did not run. At that priority on a CPU of its own nothing in the
machine preempts it, so the stalls are the hypervisor's (or the kernel's), which no code in
the loop can avoid. It is busy 85 % of the time, under the kernel's share for realtime
threads (``sched_rt_runtime_us``, 95 % of each second by default): a thread spinning all the
time at SCHED_FIFO is throttled for the rest of every second, a 50 ms stall of its own making.

The verdict is the robot's: the FCI drops a cycle whose command comes later than 1 ms after
its state, and stops the motion after 20 dropped in a row (``communication_constraints_
violation``). A host whose longest stall reaches :data:`LONGEST_S` or which loses more than
:data:`LOST_FRACTION` of its time in stalls cannot be judged by a 1 kHz timing test; the
test script waits for it to calm down, then runs the robot's timing tests, or says why it
did not judge them (``--require``: exit status 3 when the host does not hold).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time
from pathlib import Path

from vicmpc.common.errors import VicmpcError

from ..affinity import apply_affinity, realtime_threads_on
from ..loop.realtime import StealMeter, hold_cpu_latency, realtime_priority

#: A gap between two clock readings longer than this [s] is a stall.
GAP_S = 50e-6
#: The loop's period [s], how long before each deadline the probe wakes to spin, and how long
#: after it it spins on (the share of a period it is busy is their sum over the period).
PERIOD_S, EARLY_S, BUSY_S = 1e-3, 0.15e-3, 0.7e-3
#: The longest stall [s] a host that holds a 1 kHz deadline may show: three quarters of the
#: 20 dropped cycles after which the FCI stops the motion.
LONGEST_S = 0.015
#: The largest share of the time a host that holds a 1 kHz deadline may lose in stalls.
LOST_FRACTION = 0.02
#: ``--require``'s exit status when the host does not hold.
EXIT_STALLS = 3


def loop_gaps(seconds: float, gap_s: float = GAP_S) -> list[float]:
    """The stalls [s] longer than ``gap_s`` of this thread running ``seconds`` [s] as the loop
    (see the module's docstring): gaps between consecutive clock readings while it spins, and
    wake-ups late past their deadline. After a stall past the next deadline the periods start
    again from its end (its time is counted once)."""
    clock, sleep = time.perf_counter, time.sleep
    gaps: list[float] = []
    deadline = clock()
    end = deadline + seconds
    while deadline < end:
        last = clock()
        if last - deadline > gap_s:
            gaps.append(last - deadline)  # woke late
        stop = deadline + BUSY_S
        while last < stop:
            now = clock()
            if now - last > gap_s:
                gaps.append(now - last)
            last = now
        deadline = max(deadline + PERIOD_S, last)
        pause = deadline - EARLY_S - clock()
        if pause > 0:
            sleep(pause)
    return gaps


def stall_figures(gaps: list[float], seconds: float) -> dict:
    """What the stalls ``gaps`` [s] over ``seconds`` [s] of running say, and the verdict:
    ``holds`` where the longest is under :data:`LONGEST_S` and the time lost at most
    :data:`LOST_FRACTION`, else ``stalls``."""
    if not seconds > 0:
        raise ValueError(f"seconds must be > 0, not {seconds}")
    lost = sum(gaps)
    longest = max(gaps, default=0.0)
    fraction = lost / seconds
    holds = longest < LONGEST_S and fraction <= LOST_FRACTION
    return {"seconds": seconds, "stalls": len(gaps), "over_1ms": sum(g > 1e-3 for g in gaps),
            "lost_ms": lost * 1e3, "lost_fraction": fraction, "longest_ms": longest * 1e3,
            "verdict": "holds" if holds else "stalls",
            "limits": {"longest_ms": LONGEST_S * 1e3, "lost_fraction": LOST_FRACTION,
                       "gap_us": GAP_S * 1e6}}


def probe(seconds: float, cpus: str, rt_priority: int, preempt: bool = False) -> dict:
    """Run ``seconds`` [s] placed as the loop (``cpus``, ``rt_priority``): the figures of
    :func:`stall_figures`, where it ran and the steal the kernel counted meanwhile.

    Raises:
        VicmpcError: at a realtime priority, where other realtime threads may run on those
            CPUs (a running loop) and ``preempt`` is not given.
    """
    placed = apply_affinity(cpus, "loop")
    others = realtime_threads_on(os.sched_getaffinity(0)) if rt_priority > 0 else []
    if others and not preempt:
        raise VicmpcError(
            f"realtime threads may run on the CPUs to probe ({placed}): {'; '.join(others[:3])}"
            f"{' …' if len(others) > 3 else ''}. Spinning at SCHED_FIFO {rt_priority} would "
            "starve those at or below it (a robot's loop would miss its cycles) and count "
            "those above it as stalls: stop them, give --cpus without them or --rt-priority 0, "
            "or --preempt to spin anyway")
    scheduling = realtime_priority(rt_priority)
    fd, latency = hold_cpu_latency(0)
    steal = StealMeter(os.sched_getaffinity(0))
    gc.disable()
    try:
        gaps = loop_gaps(seconds)
        steal.period(0)
    finally:
        gc.enable()
        if fd is not None:
            os.close(fd)
    return {**stall_figures(gaps, seconds), "affinity": placed, "scheduling": scheduling,
            "cpu_latency": latency, "steal_ms": steal.summary()["stolen_ms"]}


def _line(result: dict) -> str:
    return (f"host: {result['verdict']}: {result['stalls']} stalls over "
            f"{result['limits']['gap_us']:.0f} µs in {result['seconds']:.1f} s "
            f"({result['over_1ms']} over 1 ms), {result['lost_ms']:.1f} ms lost "
            f"({result['lost_fraction']:.2%}; holds at most {result['limits']['lost_fraction']:.0%}"
            f"), longest {result['longest_ms']:.2f} ms (holds under "
            f"{result['limits']['longest_ms']:.0f} ms); steal counted {result['steal_ms']:.0f} ms;"
            f" {result['affinity']}, "
            f"{result['scheduling']}, CPU latency {result['cpu_latency']}")


def add_parser(bench_sub) -> None:
    """``vicmpc bench host``'s arguments."""
    host = bench_sub.add_parser("host", help="whether this host holds a 1 kHz deadline "
                                             "(its CPU's stalls, running as the loop)")
    host.add_argument("--seconds", type=float, default=3.0, help="how long to run [s]")
    host.add_argument("--cpus", default="auto", help="as the loop's --cpus (default auto)")
    host.add_argument("--rt-priority", type=int, default=85,
                      help="SCHED_FIFO priority while running, 0 = off (default 85)")
    host.add_argument("--preempt", action="store_true",
                      help="run even where other realtime threads (a running loop) may run "
                           "on those CPUs, preempting them")
    host.add_argument("--require", action="store_true",
                      help=f"exit with status {EXIT_STALLS} when the host does not hold")
    host.add_argument("--json", help="write the figures as JSON")
    host.set_defaults(func=cmd_bench_host)


def cmd_bench_host(args: argparse.Namespace) -> int:
    if not 0.05 <= args.seconds <= 600:
        raise VicmpcError(f"--seconds {args.seconds}: give 0.05 to 600 seconds")
    try:
        result = probe(args.seconds, args.cpus, args.rt_priority, args.preempt)
    except ValueError as exc:
        raise VicmpcError(str(exc)) from None
    print(_line(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return EXIT_STALLS if args.require and result["verdict"] != "holds" else 0
