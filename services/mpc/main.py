"""``vicmpc-mpc``: the asynchronous MPC service.

Subscribes to the latest state of the loop it serves, solves eq. 12–13 with
:class:`vicmpc.common.mpc.MpcController` and publishes the whole plan on ``gains``. What it
solves for — the MPC settings and the K_ref schedules — belongs to the loop: the MPC fetches
them by query at start and whenever a state sample's ``kref_version`` differs from the one it
holds (:mod:`.loop_link`), and skips a sample it cannot fetch them for (``stale_schedules``)
rather than solve for another K_ref.

- ``realtime`` clock: a solve starts as soon as a new state sample arrives and the previous
  solve is done (the subscriber wakes the optimiser; it never polls), on the newest sample;
  ``--period S`` (default 5 ms) spaces solve starts by at least S, and the solve after the
  rest takes the next sample to arrive, so a plan is as fresh as without the rest while the
  optimiser's CPU mostly idles. With ``--cpus auto`` the optimiser runs on the CPUs the loop
  does not use. A solve that looks for a lower cost after its first plan publishes that plan
  at once (:mod:`.solving`).
- ``sim`` clock: every state sample flagged ``solve`` is solved, in order, so a run gives the
  same trace on any machine; the requests are picked out on zenoh's thread
  (:mod:`.requests`), which wakes the optimiser when one arrives.

Latency watchdog: each solve has a deadline (the solver's wall-time limit, ``--max-wall``); a
solve with no plan found within it is counted and not published as found (one that ends past
it after a plan found in time is counted ``late``); the warm start is dropped after
consecutive failures (in the controller). A solver can hang inside native code, so a guard
thread ends the process if one solve exceeds ``--hang-limit`` seconds (the supervisor or
systemd restarts it; meanwhile the loop's watchdog holds constant gains).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.loop_settings import LoopSettings
from vicmpc.common.mpc import MpcController

from ..affinity import apply_affinity, pin_other_threads
from ..loop.realtime import SLOW_BINS, RingStats
from ..transport import (
    command_arguments,
    open_session,
    publisher,
    reply,
    serve,
)
from ..verbs import check_arguments
from .arguments import parse_arguments
from .hang_guard import HangGuard
from .loop_link import LoopSender, SettingsLink
from .requests import NewestState, SolveRequests
from .solving import Solving


class MpcService(Solving):
    def __init__(self, args: argparse.Namespace, session: zenoh.Session):
        self.args = args
        self.robot = args.robot
        self.session = session
        self.sender = f"mpc-{os.getpid()}"
        self.gains_pub = publisher(session, self.robot, "gains", blocking=args.clock == "sim")
        self.status_pub = publisher(session, self.robot, "status/mpc")
        ring = zenoh.handlers.RingChannel
        # sim: every solve request, in order; realtime: the newest state; either wakes the
        # optimiser when one arrives, so that an idle optimiser starts at once
        self.requests = SolveRequests()
        self.states = NewestState()
        handler = self.requests if args.clock == "sim" else self.states
        self.state_sub = session.declare_subscriber(P.key(self.robot, "state"), handler)
        self.loop_status_sub = session.declare_subscriber(P.key(self.robot, "status/loop"),
                                                          ring(4))
        self.loop_sender = LoopSender()
        self.link = SettingsLink(session, self.robot, args.settings_timeout)
        self.reset_q = session.declare_queryable(P.key(self.robot, "cmd/reset"), ring(8))
        self.config_q = session.declare_queryable(P.key(self.robot, "cmd/config"), ring(8))
        self.token = session.liveliness().declare_token(P.key(self.robot, "alive/mpc"))
        self.guard = HangGuard(args.hang_limit)
        self.guard.start()
        self.shutdown = False
        self.status_seq = 0
        self.affinity = "n/a"
        self.controller: MpcController | None = None
        self._problem_key: tuple | None = None
        # the plans' numbers rise for the process's life: a loop that forgot this sender at
        # its reset, before ours, would refuse plans numbered anew as replays
        self.seq = 0
        self.reset()
        settings = self.link.fetch(None)  # at start; else at the first state sample
        if settings is not None:
            self.loop_sender.accept(settings.sender)
            self._adopt(settings)

    @property
    def settings(self) -> LoopSettings | None:
        """The loop's settings and schedules the MPC holds (None before the first answer)."""
        return self.link.held

    def reset(self) -> None:
        """A cold start (cmd/reset): no warm start, guards and counters cleared (the plans'
        numbers go on rising)."""
        if self.settings is not None:
            self.controller = self._controller(self.settings)
        self.state_guard = P.SequenceGuard()
        self.wall = RingStats(2048, **SLOW_BINS)
        self.first_wall = RingStats(2048, **SLOW_BINS)  # to a solve's first plan
        self.counts: collections.Counter = collections.Counter()
        self.rejections: collections.Counter = collections.Counter()
        self.link.rejections.clear()
        self._requests_before = self._requests_refused()  # zenoh's thread counts those
        self.last_t0: float | None = None
        self.last_status = "none"

    def _requests_refused(self) -> collections.Counter:
        """The solve requests refused so far (a copy: zenoh's thread may add to them)."""
        return collections.Counter(dict(self.requests.rejections))

    def _read_loop_status(self) -> None:
        while (sample := self.loop_status_sub.try_recv()) is not None:
            try:
                msg = P.decode("status", sample.payload.to_bytes())
            except P.ProtocolError as exc:
                self.rejections[f"status:{exc.reason}"] += 1
                continue
            if msg["service"] == "loop":
                self.loop_sender.announce(msg["sender"])

    def _decode_state(self, payload: bytes) -> dict | None:
        """A valid state sample of the loop served (any m: the settings say which is the
        loop's, and a loop reset to another scenario changes it), or None (counted)."""
        self._read_loop_status()
        try:
            msg = P.decode("state", payload)
            if not self.loop_sender.accept(msg["sender"]):
                raise P.ProtocolError("sender", f"state from {msg['sender']!r}, not from the "
                                                f"loop {self.loop_sender.sender!r}")
            self.state_guard.check(msg)
            return msg
        except P.ProtocolError as exc:  # a restarted loop is a new sender (its pid)
            self.rejections[f"state:{exc.reason}"] += 1
            return None

    def _commands(self) -> None:
        for verb, queryable in (("reset", self.reset_q), ("config", self.config_q)):
            query = queryable.try_recv()
            if query is None:
                continue
            try:
                check_arguments(verb, command_arguments(query))  # refused if malformed
                if verb == "reset":
                    self.reset()
                answer = {"ok": True, "message": verb, "service": "mpc",
                          "scenario": self.settings.scenario if self.settings else None,
                          "solver": self.args.solver, "clock": self.args.clock}
            except Exception as exc:
                self.rejections[f"cmd/{verb}:refused"] += 1
                answer = {"ok": False, "message": f"{type(exc).__name__}: {exc}",
                          "service": "mpc"}
            reply(query, answer)

    def _publish_status(self) -> None:
        self.status_seq += 1
        controller, settings = self.controller, self.settings
        data = {
            "scenario": settings.scenario if settings else None, "solver": self.args.solver,
            "clock": self.args.clock, "period": self.args.period, "affinity": self.affinity,
            "max_wall_s": controller.settings.max_wall_s if controller else None,
            "solve_ms": self.wall.summary(scale=1e3),
            "first_plan_ms": self.first_wall.summary(scale=1e3), "counts": dict(self.counts),
            "consecutive_failures": controller.consecutive_failures if controller else 0,
            "warm": controller is not None and controller.last_found is not None
            and controller.consecutive_failures < controller.settings.cold_after_failures,
            "last_status": self.last_status, "last_t0": self.last_t0,
            "rejections": dict(self.rejections + self.link.rejections
                               + (self._requests_refused() - self._requests_before)),
            "loop": settings.sender if settings else None,
            "kref_version": settings.version if settings else None,
            "kref_ids": settings.kref.ids() if settings else [],
            "settings_round_trip_ms": self.link.round_trip.summary(scale=1e3),
        }
        self.status_pub.put(P.encode("status", seq=self.status_seq, t=self.last_t0 or 0.0,
                                     sender=self.sender, service="mpc", data=data))

    def run(self) -> None:
        self.affinity = apply_affinity(self.args.cpus, "mpc")
        if self.args.clock == "sim" and self.affinity.startswith("pinned"):
            pin_other_threads(os.sched_getaffinity(0))  # zenoh's too: off the loop's CPU
        next_status = time.monotonic()
        next_solve = time.monotonic()
        while not self.shutdown:
            now = time.monotonic()
            if now >= next_status:
                self._publish_status()
                next_status = now + self.args.status_period
            self._commands()
            if self.args.clock == "sim":
                self._serve_sim_request()
                continue
            if now < next_solve:  # --period: the least time between solve starts
                time.sleep(min(next_solve - now, 0.005))
                if time.monotonic() >= next_solve:  # solve the next state, not one that waited
                    self.states.forget()
                continue
            sample = self.states.take(timeout=min(0.05, self.args.status_period))
            state = self._decode_state(sample.payload.to_bytes()) if sample is not None else None
            if state is None or state["strategy"] != "mpc":
                continue
            next_solve = time.monotonic() + self.args.period
            self.solve(state)

    def _serve_sim_request(self) -> None:
        """Sim clock: solve the next sample flagged ``solve`` (in order), waiting for one up
        to the status period (50 ms at most)."""
        payload = self.requests.take(timeout=min(0.05, self.args.status_period))
        state = self._decode_state(payload) if payload is not None else None
        if state is not None and state["solve"]:
            self.solve(state)


def main(argv: list[str] | None = None) -> int:
    args = parse_arguments(argv)
    session = open_session(args, listens_by_default=False)
    service = MpcService(args, session)
    held = service.settings
    loop = f"loop {held.sender} ({held.scenario})" if held else "waiting for the loop"
    return serve(service, session, f"vicmpc-mpc: {loop}, solver {args.solver}, clock "
                 f"{args.clock}")


if __name__ == "__main__":
    sys.exit(main())
