"""A solver backend in a worker process of its own, each solve cut at a timeout.

``vicmpc bench mpc`` runs FATROP so (:mod:`.fatrop`): libfatrop 1.1.8, as CasADi 3.8.2's
wheel ships it, never returns from some warm solves (the closed loops at m = 1, N = 10, 26,
50; ``tests/data/fatrop_hang.json``), and FATROP has no wall-time option to stop it.

One worker serves the solves in order and is kept, so a shape's build is paid once per
worker. The worker is ``spawn``-ed (a fresh interpreter, not a fork of a process that holds
CasADi and its threads), builds the backend by name and gets each prepared horizon and warm
plan through a pipe. A solve that has not returned after ``timeout_s`` is cut: the worker is
killed, the solve is not found and has no plan (v, ξ NaN, cost inf), it is counted in
:attr:`BoundedSolver.timeouts`, and the next solve starts a new worker (its builds, again
outside the timeout). The wall time of a solve that returns is the backend's own, as measured
in the worker. As ``spawn`` imports the caller's main module in the worker, a script that
solves through it guards its work with ``if __name__ == "__main__":`` (``vicmpc`` does).
"""

from __future__ import annotations

import multiprocessing
import time
from multiprocessing.connection import Connection, wait

import numpy as np

from ..horizon import Horizon
from ..solution import OnPlan, Solution, make_solution
from . import make_solver

SOLVE_TIMEOUT_S = 30.0  # [s] several times FATROP's slowest bench solve at its iteration cap
#: the status of a solve cut at the timeout
TIMED_OUT = "Timed_Out_Worker_Killed"


def _serve(conn: Connection, name: str, max_wall_s: float) -> None:
    """The worker: ``name``'s backend answering ("build", m, N) and ("solve", horizon,
    warm) with (True, result) or (False, the exception raised) until the pipe closes."""
    solver = make_solver(name, max_wall_s=max_wall_s)
    while True:
        try:
            kind, *args = conn.recv()
        except EOFError:
            return
        try:
            reply = (True, solver.build(*args) if kind == "build" else solver.solve(*args))
        except Exception as exc:  # the caller re-raises it: the worker stays usable
            reply = (False, exc)
        conn.send(reply)


class BoundedSolver:
    """The backend ``name`` of :func:`.make_solver` in a kept worker process, each solve cut
    after ``timeout_s`` (module docstring). For backends that keep no state between solves
    but their builds (``fatrop``, ``reference``): a warm start is the plan it is given.

    Args:
        name: the backend, as :func:`.make_solver` names it.
        max_wall_s: the backend's wall-time limit of one solve in [s] (a later answer is not
            found).
        timeout_s: a solve still running this long after it was sent is cut, in [s].

    Attributes:
        timeouts: solves cut at ``timeout_s`` so far.
    """

    def __init__(self, name: str, max_wall_s: float = 1.0,
                 timeout_s: float = SOLVE_TIMEOUT_S):
        self.name = name
        self.max_wall_s = float(max_wall_s)
        self.timeout_s = float(timeout_s)
        self.timeouts = 0
        self._worker: tuple[multiprocessing.Process, Connection] | None = None
        self._built: set[tuple[int, int]] = set()  # the shapes the current worker built

    def build(self, m: int, N: int) -> None:
        """Build this shape in the worker (once per worker; not bounded by ``timeout_s``)."""
        if (m, N) not in self._built:
            self._call(("build", m, N), None)
            self._built.add((m, N))

    def solve(self, horizon: Horizon, warm: Solution | None = None,
              on_plan: OnPlan | None = None) -> Solution:
        """The backend's solve in the worker, or, cut at ``timeout_s``, a solve not found
        with no plan (status :data:`TIMED_OUT`, ``wall_s`` the time waited). One plan per
        solve: the worker's first plan is not handed on (``on_plan`` is never called)."""
        self.build(horizon.m, horizon.N)
        start = time.perf_counter()
        solution = self._call(("solve", horizon, warm), self.timeout_s)
        if solution is not None:
            return solution
        self.timeouts += 1
        none = np.full((horizon.N, horizon.m), np.nan)
        return make_solution(horizon, none, none, converged=False, status=TIMED_OUT,
                             solver=self.name, iterations=0,
                             wall_s=time.perf_counter() - start)

    def close(self) -> None:
        """End the worker (a new one starts on the next build or solve)."""
        if self._worker is not None:
            self._worker[1].close()  # the worker's recv ends: it returns
            self._end(grace_s=5.0)

    def _call(self, message: tuple, timeout: float | None):
        """Send one request and return its result; None if ``timeout`` [s] passed first
        (the worker is then killed). Raises what the backend raised, or RuntimeError if
        the worker died."""
        if self._worker is None:
            context = multiprocessing.get_context("spawn")
            conn, child = context.Pipe()
            process = context.Process(target=_serve, args=(child, self.name, self.max_wall_s),
                                      name=f"vicmpc-{self.name}", daemon=True)
            process.start()
            child.close()  # only the worker holds its end: its exit ends our recv
            self._worker = (process, conn)
        process, conn = self._worker
        try:
            conn.send(message)
        except OSError:  # the worker died while idle: the next call starts a new one
            code = self._end(grace_s=0.0)
            raise RuntimeError(f"the {self.name} worker process had exited (code {code}) "
                               f"before {message[0]!r}; its output above says why") from None
        ready = wait([conn, process.sentinel], timeout)
        reply = _receive(conn) if conn in ready else None
        if reply is not None:
            ok, result = reply
            if not ok:
                raise result
            return result
        if not ready:
            self._end(grace_s=0.0)
            return None
        code = self._end(grace_s=5.0)
        raise RuntimeError(f"the {self.name} worker process exited (code {code}) during "
                           f"{message[0]!r}; its output above says why")

    def _end(self, grace_s: float) -> int | None:
        """Wait up to ``grace_s`` [s] for the worker to exit, else kill it; forget it and its
        builds. Its exit code."""
        process, conn = self._worker
        process.join(grace_s)
        if process.is_alive():
            process.kill()
            process.join()
        conn.close()
        self._worker, self._built = None, set()
        return process.exitcode


def _receive(conn: Connection) -> tuple | None:
    """The worker's (ok, result), or None if it exited without answering."""
    try:
        return conn.recv()
    except (EOFError, ConnectionResetError):
        return None
