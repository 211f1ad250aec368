"""Which CPUs a service runs on: the 1 kHz loop on a core of its own, the MPC on the others.

``--cpus auto`` (the default) pins the loop to the last CPU this process may use and the
optimiser to all the others, when there are at least two; ``--cpus 2,3`` pins to those;
``--cpus none`` leaves the scheduler free. The two services then never compete for a core,
which is what keeps a solve from delaying a tick. A process's other threads (zenoh's, which
wake at every sample sent or received) are placed with :func:`pin_other_threads`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import threading
from pathlib import Path
from typing import NamedTuple

ROLES = ("loop", "mpc")


def add_cpus_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cpus", default="auto",
                        help="CPUs to run on: auto (loop: the last CPU, MPC: the others, on "
                             "≥ 2 CPUs), none, or a comma-separated list such as 1 or 0,2")


def chosen_cpus(spec: str, role: str, available: set[int]) -> set[int] | None:
    """The CPU set for ``role`` from ``--cpus`` and the CPUs available, or None to leave it.

    Raises:
        ValueError: for a list that is not CPU numbers, or names none of the available ones.
    """
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}")
    if spec == "none":
        return None
    if spec == "auto":
        if len(available) < 2:
            return None
        last = max(available)
        return {last} if role == "loop" else available - {last}
    try:
        cpus = {int(part) for part in spec.split(",") if part.strip()}
    except ValueError:
        raise ValueError(f"--cpus {spec!r}: give auto, none or CPU numbers like 0,2") from None
    if not cpus or not cpus <= available:
        raise ValueError(f"--cpus {spec!r}: this process may use CPUs {sorted(available)}")
    return cpus


def apply_affinity(spec: str, role: str) -> str:
    """Pin this process as ``--cpus`` says; returns what was done, for status samples."""
    if not hasattr(os, "sched_setaffinity"):
        return "not supported on this system"
    available = os.sched_getaffinity(0)
    cpus = chosen_cpus(spec, role, available)
    if cpus is None:
        return f"any of {sorted(available)}"
    os.sched_setaffinity(0, cpus)
    return f"pinned to {sorted(cpus)}"


def other_threads() -> list[int]:
    """The native ids of this process's threads but the calling one (zenoh's, say)."""
    caller = threading.get_native_id()
    return [tid for tid in map(int, os.listdir("/proc/self/task")) if tid != caller]


def pin_other_threads(cpus: set[int] | None) -> None:
    """Pin every thread of this process but the calling one to ``cpus`` (None, or a system
    without per-thread affinity: leave them). Threads started later inherit the CPUs of the
    thread that starts them (zenoh's own, for its links)."""
    if cpus is None or not cpus or not hasattr(os, "sched_setaffinity"):
        return
    with contextlib.suppress(OSError):
        for thread in other_threads():
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setaffinity(thread, cpus)


class RealtimeThread(NamedTuple):
    """A user thread at SCHED_FIFO or SCHED_RR."""

    pid: int
    tid: int
    command: str  #: the process's command line
    priority: int
    cpus: frozenset[int]  #: where it may run


def realtime_threads(proc: str = "/proc") -> list[RealtimeThread]:
    """Every user thread at SCHED_FIFO or SCHED_RR but this process's. Kernel threads (no
    command line) are left out; threads that end meanwhile or may not be read are skipped."""
    found = []
    for entry in Path(proc).iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
            if not command:
                continue
            for task in (entry / "task").iterdir():
                tid = int(task.name)
                if os.sched_getscheduler(tid) in (os.SCHED_FIFO, os.SCHED_RR):
                    found.append(RealtimeThread(int(entry.name), tid, command,
                                                os.sched_getparam(tid).sched_priority,
                                                frozenset(os.sched_getaffinity(tid))))
        except (OSError, ValueError):
            continue
    return found


def realtime_threads_on(cpus: set[int], proc: str = "/proc") -> list[str]:
    """The :func:`realtime_threads` that may run on any of ``cpus``, as ``pid/tid (command)
    at PRIORITY``: a loop that a thread spinning at realtime priority there would starve."""
    return [f"{t.pid}/{t.tid} ({t.command[:60]}) at {t.priority}"
            for t in realtime_threads(proc) if t.cpus & cpus]
