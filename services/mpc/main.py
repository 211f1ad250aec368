"""``vicmpc-mpc``: the asynchronous MPC service.

Subscribes to the latest state and to K_ref schedules, solves eq. 12–13 with
:class:`vicmpc.common.mpc.MpcController` and publishes the whole plan on ``gains``.

- ``realtime`` clock: a solve starts as soon as a new state sample arrives and the previous
  solve is done (the subscriber wakes the optimiser; it never polls), on the newest sample;
  ``--period S`` spaces solve starts by at least S. With ``--cpus auto`` the optimiser runs
  on the CPUs the loop does not use.
- ``sim`` clock: every state sample flagged ``solve`` is solved, in order, so a run gives the
  same trace on any machine.

Latency watchdog: each solve has a deadline (the solver's wall-time limit, ``--max-wall``); a
late or failed solve is counted and not published as found; the warm start is dropped after
consecutive failures (in the controller). A solver can hang inside native code, so a guard
thread ends the process if one solve exceeds ``--hang-limit`` seconds (the supervisor or
systemd restarts it; meanwhile the loop's watchdog holds constant gains).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import threading
import time

import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import ProblemError, ScheduleError
from vicmpc.common.mpc import MpcController, build_problem
from vicmpc.common.scenarios import SCENARIOS, make_scenario
from vicmpc.common.schedules import TimedSchedule
from vicmpc.common.solvers import DEFAULT_SOLVER, SOLVER_NAMES

from ..affinity import add_cpus_argument, apply_affinity
from ..loop.realtime import RingStats
from ..transport import (
    add_zenoh_arguments,
    command_arguments,
    open_session,
    publisher,
    reply,
    serve,
)
from ..verbs import check_arguments


class HangGuard(threading.Thread):
    """Ends the process when one solve runs longer than ``limit`` seconds."""

    def __init__(self, limit: float):
        super().__init__(daemon=True)
        self.limit = limit
        self.started_at: float | None = None

    def run(self) -> None:
        while True:
            started = self.started_at
            if started is not None and time.monotonic() - started > self.limit:
                print(f"vicmpc-mpc: a solve ran longer than {self.limit} s; exiting so that "
                      "the service is restarted", file=sys.stderr, flush=True)
                os._exit(3)
            time.sleep(0.05)


class LoopSender:
    """Which loop's ``state`` the MPC solves for: the sender the loop's newest ``status/loop``
    sample names (the loop publishes one at start and every status period), or, before any,
    the first sender of a ``state`` sample. A restarted loop (a new pid, so a new sender) is
    followed once its first status arrives; a state sample from any other sender is rejected.

    This keeps a stray second publisher from steering the MPC; it is not authentication (a
    forger can name the loop's sender too): under ``--secure`` the access control lets only
    the ``loop`` identity put ``state`` and ``status/loop``.
    """

    def __init__(self):
        self.sender: str | None = None

    def announce(self, sender: str) -> None:
        self.sender = sender

    def accept(self, sender: str) -> bool:
        if self.sender is None:
            self.sender = sender
        return sender == self.sender


class MpcService:
    def __init__(self, args: argparse.Namespace, session: zenoh.Session):
        self.args = args
        self.robot = args.robot
        self.session = session
        self.sender = f"mpc-{os.getpid()}"
        self.gains_pub = publisher(session, self.robot, "gains", blocking=args.clock == "sim")
        self.status_pub = publisher(session, self.robot, "status/mpc")
        ring = zenoh.handlers.RingChannel
        # sim: every solve request matters (a deep ring); realtime: the newest state, and a
        # wake-up when one arrives, so that an idle optimiser starts at once
        self._latest = None
        self._arrived = threading.Event()
        handler = ring(100_000) if args.clock == "sim" else self._on_state
        self.state_sub = session.declare_subscriber(P.key(self.robot, "state"), handler)
        self.kref_sub = session.declare_subscriber(P.key(self.robot, "kref"), ring(64))
        self.loop_status_sub = session.declare_subscriber(P.key(self.robot, "status/loop"),
                                                          ring(4))
        self.loop_sender = LoopSender()
        self.reset_q = session.declare_queryable(P.key(self.robot, "cmd/reset"), ring(8))
        self.config_q = session.declare_queryable(P.key(self.robot, "cmd/config"), ring(8))
        self.token = session.liveliness().declare_token(P.key(self.robot, "alive/mpc"))
        self.guard = HangGuard(args.hang_limit)
        self.guard.start()
        self.shutdown = False
        self.rejections: collections.Counter = collections.Counter()
        self.status_seq = 0
        self.affinity = "n/a"
        self.reset(args.scenario)

    def _on_state(self, sample) -> None:  # zenoh's thread: keep only the newest sample
        self._latest = sample
        self._arrived.set()

    def _take_state(self, timeout: float):
        """The newest state sample that arrived since the last call (waits up to timeout)."""
        if not self._arrived.wait(timeout):
            return None
        self._arrived.clear()
        sample, self._latest = self._latest, None
        return sample

    def reset(self, scenario: str) -> None:
        base = make_scenario(scenario)
        max_wall = self.args.max_wall or base.mpc.period
        self.scenario = make_scenario(scenario, solver=self.args.solver, max_wall_s=max_wall)
        self.controller = MpcController(self.scenario.mpc)
        self.controller.build(self.scenario.task.m)  # compile before the first deadline
        self.kref = TimedSchedule(self.scenario.schedule)
        self.state_guard = P.SequenceGuard()
        self.kref_guard = P.SequenceGuard()
        self.seq = 0
        self.wall = RingStats(2048)
        self.counts: collections.Counter = collections.Counter()
        self.last_t0: float | None = None
        self.last_status = "none"

    @property
    def m(self) -> int:
        return self.scenario.task.m

    def _read_kref(self) -> None:
        while (sample := self.kref_sub.try_recv()) is not None:
            try:
                start, schedule = P.decode_kref(sample.payload.to_bytes(), self.m,
                                                self.kref_guard)
            except P.ProtocolError as exc:
                self.rejections[f"kref:{exc.reason}"] += 1
                continue
            self.kref.add(start, schedule)

    def _read_loop_status(self) -> None:
        while (sample := self.loop_status_sub.try_recv()) is not None:
            try:
                msg = P.decode("status", sample.payload.to_bytes())
            except P.ProtocolError as exc:
                self.rejections[f"status:{exc.reason}"] += 1
                continue
            if msg["service"] == "loop":
                self.loop_sender.announce(msg["sender"])

    def _decode_state(self, sample) -> dict | None:
        self._read_loop_status()
        try:
            msg = P.decode("state", sample.payload.to_bytes(), {"m": self.m})
            if not self.loop_sender.accept(msg["sender"]):
                raise P.ProtocolError("sender", f"state from {msg['sender']!r}, not from the "
                                                f"loop {self.loop_sender.sender!r}")
            self.state_guard.check(msg)
            return msg
        except P.ProtocolError as exc:  # a restarted loop is a new sender (its pid)
            self.rejections[f"state:{exc.reason}"] += 1
            return None

    def solve(self, state: dict) -> None:
        self._read_kref()
        if state["kref_count"] > self.kref.count:  # the loop has a schedule we lack yet
            deadline = time.monotonic() + 1.0
            while state["kref_count"] > self.kref.count and time.monotonic() < deadline:
                time.sleep(0.001)
                self._read_kref()
        try:
            problem = build_problem(
                self.scenario.mpc, state["t"], state["x_err"], state["xd_err"],
                state["Lambda"], state["F_ext_hat"], self.kref, state["H"],
            )
        except (ProblemError, ScheduleError) as exc:
            self.rejections[f"state:problem ({type(exc).__name__})"] += 1
            return
        self.guard.started_at = time.monotonic()
        solution = self.controller.solve(problem)
        self.guard.started_at = None
        self.wall.add(solution.wall_s)
        self.counts["solves"] += 1
        self.counts["found" if solution.found else "not_found"] += 1
        if solution.wall_s > self.scenario.mpc.max_wall_s:
            self.counts["late"] += 1
        self.last_status = solution.status
        self.last_t0 = state["t"]
        self.seq += 1
        self.gains_pub.put(P.encode(
            "gains", seq=self.seq, t=state["t"], sender=self.sender, t0=solution.t0,
            dt=solution.dt, N=solution.N, m=self.m, v=solution.v, xi=solution.xi,
            found=solution.found, status=solution.status, solver=solution.solver,
            wall_s=solution.wall_s, iterations=solution.iterations,
            cost=solution.cost if np.isfinite(solution.cost) else -1.0,
            state_seq=state["seq"],
        ))

    def _commands(self) -> None:
        for verb, queryable in (("reset", self.reset_q), ("config", self.config_q)):
            query = queryable.try_recv()
            if query is None:
                continue
            try:
                args = check_arguments(verb, command_arguments(query))
                if verb == "reset":
                    scenario = args.get("scenario", self.scenario.name)
                    if scenario not in SCENARIOS:
                        raise ValueError(f"unknown scenario {scenario!r}")
                    self.reset(scenario)
                answer = {"ok": True, "message": verb, "service": "mpc",
                          "scenario": self.scenario.name, "solver": self.args.solver,
                          "clock": self.args.clock}
            except Exception as exc:
                self.rejections[f"cmd/{verb}:refused"] += 1
                answer = {"ok": False, "message": f"{type(exc).__name__}: {exc}",
                          "service": "mpc"}
            reply(query, answer)

    def _publish_status(self) -> None:
        self.status_seq += 1
        controller = self.controller
        data = {
            "scenario": self.scenario.name, "solver": self.args.solver, "clock": self.args.clock,
            "period": self.args.period, "affinity": self.affinity,
            "max_wall_s": self.scenario.mpc.max_wall_s,
            "solve_ms": self.wall.summary(scale=1e3), "counts": dict(self.counts),
            "consecutive_failures": controller.consecutive_failures,
            "warm": controller.last_found is not None
            and controller.consecutive_failures < self.scenario.mpc.cold_after_failures,
            "last_status": self.last_status, "last_t0": self.last_t0,
            "rejections": dict(self.rejections),
        }
        self.status_pub.put(P.encode("status", seq=self.status_seq, t=self.last_t0 or 0.0,
                                     sender=self.sender, service="mpc", data=data))

    def run(self) -> None:
        self.affinity = apply_affinity(self.args.cpus, "mpc")
        next_status = time.monotonic()
        next_solve = time.monotonic()
        while not self.shutdown:
            now = time.monotonic()
            if now >= next_status:
                self._publish_status()
                next_status = now + self.args.status_period
            self._commands()
            self._read_kref()
            if self.args.clock == "sim":
                self._serve_sim_request()
                continue
            if now < next_solve:  # --period: the least time between solve starts
                time.sleep(min(next_solve - now, 0.005))
                continue
            sample = self._take_state(timeout=min(0.05, self.args.status_period))
            state = self._decode_state(sample) if sample is not None else None
            if state is None or state["strategy"] != "mpc":
                continue
            next_solve = time.monotonic() + self.args.period
            self.solve(state)

    def _serve_sim_request(self) -> None:
        """Sim clock: solve the next sample flagged ``solve`` (in order), skip the others."""
        sample = self.state_sub.try_recv()
        if sample is None:
            time.sleep(0.0002)
            return
        try:  # only solve requests matter here: skip full validation of the others
            if P.unpack(sample.payload.to_bytes()).get("solve") is not True:
                return
        except P.ProtocolError as exc:
            self.rejections[f"state:{exc.reason}"] += 1
            return
        state = self._decode_state(sample)
        if state is not None and state["solve"]:
            self.solve(state)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vicmpc-mpc", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", choices=SCENARIOS, default="paper-fr3-contact")
    p.add_argument("--clock", choices=("realtime", "sim"), default="realtime")
    p.add_argument("--solver", choices=SOLVER_NAMES, default=DEFAULT_SOLVER)
    p.add_argument("--period", type=float, default=0.0,
                   help="least seconds between solve starts (default 0: a solve starts as "
                        "soon as a new state arrives and the previous solve is done)")
    add_cpus_argument(p)
    p.add_argument("--max-wall", type=float, default=None,
                   help="per-solve deadline [s] (default: the scenario's MPC period, 80 ms; "
                        "sim clock: 10 s)")
    p.add_argument("--hang-limit", type=float, default=30.0,
                   help="exit if one solve exceeds this many seconds")
    p.add_argument("--status-period", type=float, default=0.5)
    add_zenoh_arguments(p, identity="mpc")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.clock == "sim" and args.max_wall is None:
        args.max_wall = 10.0
    session = open_session(args, listens_by_default=False)
    service = MpcService(args, session)
    return serve(service, session, f"vicmpc-mpc: {service.scenario.name}, solver "
                 f"{args.solver}, clock {args.clock}")


if __name__ == "__main__":
    sys.exit(main())
