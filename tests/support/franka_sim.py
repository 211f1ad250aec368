"""The Franka protocol simulator for the robot tests: whether it can run here, a running
server, and what else on the machine runs at realtime priority."""

import contextlib
import os
import select
import subprocess
import sys

from vicmpc.services.affinity import realtime_threads

from . import REPO


def franka_sim_unavailable() -> str | None:
    """Why the Franka protocol simulator cannot run here (None when it can)."""
    try:
        import pylibfranka  # noqa: F401
    except ImportError:
        return (f"pylibfranka is not installed for Python {sys.version_info.major}."
                f"{sys.version_info.minor} (vicmpc[franka] has wheels for 3.10-3.12, x86-64)")
    if not (REPO / ".venv-franka-sim" / "bin" / "python").exists():
        return "no .venv-franka-sim: run deploy/franka-sim-setup.sh (deploy/test.sh does)"
    return None


class FrankaSim:
    """A running franka-sim server: its address, and pushes on its arm."""

    def __init__(self, host: str, process: subprocess.Popen):
        self.host, self._process = host, process

    def push(self, force) -> None:
        """Apply ``force`` [N] (3,), world frame, to link 7 from now on (zero ends it)."""
        self._process.stdin.write("push {} {} {}\n".format(*(float(f) for f in force)))
        self._process.stdin.flush()


def realtime_neighbours() -> list[str]:
    """Other users' realtime processes on this machine (SCHED_FIFO or SCHED_RR, not kernel
    threads, not started from this repository): on a shared machine they take the CPU time
    a robot's loop needs, and a failure message should say so."""
    found = {}
    for thread in realtime_threads():
        with contextlib.suppress(OSError):  # ended meanwhile, or not ours to look at
            cwd = os.readlink(f"/proc/{thread.pid}/cwd")
            if not cwd.startswith(str(REPO)):
                found.setdefault(thread.pid, f"{thread.pid} ({cwd}): {thread.command[:100]}")
    return list(found.values())


def off_the_loops_cpu() -> None:
    """Keep the simulator (SCHED_FIFO, about half a CPU) off the last CPU, where the loop
    pins itself (``--cpus auto``): it would otherwise preempt the loop inside its 1 ms."""
    cpus = os.sched_getaffinity(0)
    if len(cpus) > 1:
        os.sched_setaffinity(0, cpus - {max(cpus)})


def first_line(process: subprocess.Popen, timeout: float) -> str:
    """The first stdout line of ``process`` ('' if it exits or ``timeout`` [s] passes first)."""
    ready, _, _ = select.select([process.stdout], [], [], timeout)
    return process.stdout.readline().strip() if ready else ""
