"""``vicmpc-loop``: the 1 kHz impedance loop bound to the MuJoCo FR3 emulator or a real FR3.

Thin shell around :class:`vicmpc.common.simulator.LoopCore`: it paces the ticks (``realtime``:
absolute deadlines, SCHED_FIFO when permitted, sleep then a short spin, skip-and-resync on
overrun; ``sim``: as fast as possible, and at each MPC sample instant it publishes a solve
request and waits, bounded, for the plan solved for that instant; ``robot``, with
``--plant franka``: the robot's state packets pace it, see :mod:`.robot`), reads plans,
schedules and wrenches from zenoh without ever blocking, validates every sample (rejections
are counted by key and reason, never applied), and publishes state, status and a liveliness
token. Every tick watches the reflexes of :mod:`vicmpc.common.safety`; a reflex, or any
error inside a tick, latches the safety stop (:mod:`.ticks`): the process never dies of a
tick.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

import numpy as np
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.errors import VicmpcError
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.plant import MujocoPlant
from vicmpc.common.safety import GainLimits, PlanLimits, Reflexes, SafetySettings, SafetyStop
from vicmpc.common.scenarios import Scenario, make_scenario
from vicmpc.common.strategies import Gains, MpcStrategy, Strategy

from ..plant_flags import choose_clock
from ..transport import (
    open_session,
    publisher,
    serve,
)
from .arguments import parser, warms_caches
from .commands import Commands
from .inbox import PlanInbox
from .inputs import Inputs
from .pacing import Pacing
from .realtime import LATENCY_BINS, RingStats, SlackCollector, StealMeter
from .sampler import Sampler
from .samples import LOOP_FIELDS, Samples
from .settings_server import SettingsServer
from .ticks import Ticks
from .wrenches import WrenchBoard


class LoopService(Commands, Inputs, Pacing, Samples, Ticks):
    """The loop process: one :class:`LoopCore` and its zenoh wiring."""

    plant_name = "mujoco"
    #: the percentiles' rings (a robot's compute their summaries between its cycles)
    Stats = RingStats
    #: control ticks' samples packed from the kernel's arrays (:mod:`.sampler`)
    samples_from_kernel = True

    def __init__(self, args: argparse.Namespace, session: zenoh.Session):
        self.args = args
        self.robot = args.robot
        self.session = session
        self.clock = args.clock
        self.sender = f"loop-{os.getpid()}"
        self.encoder = P.Encoder()  # the state samples' (on the loop's thread)
        self.state_pub = publisher(session, self.robot, "state", blocking=self.clock == "sim")
        self.status_pub = publisher(session, self.robot, "status/loop")
        ring = zenoh.handlers.RingChannel
        self.inbox = PlanInbox(RingStats(**LATENCY_BINS))  # configured by reset()
        self.safety = SafetyStop(SafetySettings().non_finite_ticks)  # outlives a reset
        self.kref_sub = session.declare_subscriber(P.key(self.robot, "kref"), ring(64))
        self.wrench_sub = session.declare_subscriber(P.key(self.robot, "wrench"), ring(64))
        self.commands = {verb: session.declare_queryable(P.key(self.robot, f"cmd/{verb}"),
                                                         ring(8)) for verb in P.COMMANDS}
        self.kref: TimedSchedule | None = None  # the one owner of K_ref (set by reset)
        self.settings = SettingsServer(self.sender)
        self.settings_q = session.declare_queryable(P.key(self.robot, "cmd/settings"),
                                                    self.settings)
        self.token = session.liveliness().declare_token(P.key(self.robot, "alive/loop"))
        self.shutdown = False
        self.status_period = args.status_period
        self.decimation = max(1, args.decimation)
        self.warming = warms_caches(args, self.clock)
        self.plan_max_age = args.plan_max_age
        self.rejections: collections.Counter = collections.Counter()
        self.accepted: collections.Counter = collections.Counter()
        self.seq = 0
        self.status_seq = 0
        self.scheduling = self.threads = "n/a"
        self.memory = self.cpu_latency = "n/a"
        self._cpu_latency_fd: int | None = None
        self._cpu_latency_asked = False  # in this run
        self.affinity = "n/a"
        self.steal: StealMeter | None = None
        self.collector: SlackCollector | None = None
        self.stop_at: float | None = None
        self.reset(args.scenario, args.strategy, args.friction)
        self.gains_sub = session.declare_subscriber(P.key(self.robot, "gains"), self.inbox)
        self.running = args.autostart

    # -- lifecycle ------------------------------------------------------------------------
    def reset(self, scenario: str, strategy: str, friction: bool | None) -> None:
        self.scenario, self.plant = self.start_plant(make_scenario(scenario, friction=friction))
        # what status/loop counts, from here on (the MPC's counts start again too); cleared in
        # place, where the strategy counts too, once the new plant stands (a refusal keeps them)
        self.rejections.clear()
        self.accepted.clear()
        if self.steal is not None:
            self.steal.restart()
        self.strategy_name = strategy
        self.friction = self.scenario.friction
        if self.kref is None:
            self.kref = TimedSchedule(self.scenario.schedule)
        else:  # the same store: its version moves on, so an MPC sees the change
            self.kref.reset(self.scenario.schedule)
        self.max_age = (self.plan_max_age if self.plan_max_age is not None
                        else self.scenario.mpc.T)
        self.reflexes = Reflexes.for_scenario(self.scenario)
        self.gain_limits = GainLimits.for_task(self.scenario.task, self.scenario.safety)
        self.safety.non_finite_ticks = self.scenario.safety.non_finite_ticks
        self.strategy = self._make_strategy(strategy)
        self.core = LoopCore(self.scenario, self.strategy, self.kref)
        self.core.watch(self.reflexes)
        kernel = self.core.kernel
        self.sampler = (Sampler(kernel, self.sender, LOOP_FIELDS)
                        if kernel is not None and self.samples_from_kernel else None)
        self._dims = (self.m, self.scenario.robot.n)  # a state sample's m and n
        self._non_finite_seen = 0  # the guard's non-finite count at the last tick
        self.plant_state = self.plant.state()
        self.k = 0
        self.wrench_board = WrenchBoard()
        self.inbox.configure(self.m, self.scenario.mpc, PlanLimits.for_scenario(self.scenario),
                             self.kref.at_many)
        self.inbox.reset()
        self.latency = self.inbox.latency = self.Stats(**LATENCY_BINS)
        self.kref_guard = P.SequenceGuard()
        self.fault: str | None = None
        self.period_ticks = max(1, int(round(self.scenario.mpc.period / self.scenario.robot.dt)))
        self.tick_times, self.periods = self.Stats(), self.Stats()
        self.command_times, self.warm_times = self.Stats(), self.Stats()
        self.tick_start: float | None = None  # perf_counter [s] at the running tick's start
        self._outgoing: tuple | None = None  # the encoded state sample, until the command
        self.misses = self.overruns = self.sim_timeouts = self.warm_skipped = 0
        self._rate_mark = (0, time.monotonic())  # ticks and time at the last status
        self._tau_peak = np.zeros(self.scenario.robot.n)  # largest |τ| per joint since reset
        self._offer_settings()

    def start_plant(self, scenario: Scenario) -> tuple[Scenario, MujocoPlant]:
        """The scenario as run and a new emulator at its initial state."""
        return scenario, MujocoPlant(scenario.robot, scenario.q0, scenario.qd0,
                                     friction=scenario.friction)

    def plant_status(self) -> dict:
        """What the plant adds to status/loop (the emulator: nothing)."""
        return {}

    @property
    def m(self) -> int:
        return self.scenario.task.m

    def _make_strategy(self, name: str, current: Gains | None = None) -> Strategy:
        """A strategy for the scenario; an MPC one follows plans at most the plan age old,
        checks their gains against the absolute bounds and counts what it refuses here."""
        strategy = make_strategy(name, self.scenario, current=current)
        if isinstance(strategy, MpcStrategy):
            strategy.max_age, strategy.limits = self.max_age, self.gain_limits
            strategy.rejections = self.rejections
        return strategy

    # -- outputs --------------------------------------------------------------------------
    def _samples_status(self) -> dict:
        """How the control ticks' samples were packed since the last reset (:mod:`.sampler`):
        ``kernel`` from its arrays, ``generic`` without a sampler, ``refused`` where the
        kernel's arrays did not hold a sample's values (every sample then generic)."""
        sampler = self.sampler
        if sampler is None:
            return {"packer": "generic", "from_kernel": 0}
        return {"packer": "refused" if sampler.refused else "kernel",
                "from_kernel": sampler.packed}

    def _publish_status(self) -> None:
        self.status_seq += 1
        strategy = self.strategy
        now = time.monotonic()
        previous_ticks, previous_at = self._rate_mark
        rate = (self.k - previous_ticks) / (now - previous_at) if now > previous_at else 0.0
        self._rate_mark = (self.k, now)
        data = {
            **self._config(),
            "ticks": self.k, "rate_hz": rate, "fault": self.fault, "scheduling": self.scheduling,
            "threads": self.threads, "memory": self.memory, "affinity": self.affinity,
            "cpu_latency": self.cpu_latency, "warm_caches": self.warming,
            "steal": self.steal.summary() if self.steal is not None else "n/a",
            "gc": self.collector.summary() if self.collector is not None else "n/a",
            "misses": self.misses, "overruns": self.overruns, "sim_timeouts": self.sim_timeouts,
            "tick_us": self.tick_times.summary(), "command_us": self.command_times.summary(),
            "warm_us": self.warm_times.summary(), "warm_skipped": self.warm_skipped,
            "period_us": self.periods.summary(),
            "state_to_gains_ms": self.latency.summary(scale=1e3),
            "plan_check_us": self.inbox.check_cost(),
            "samples": self._samples_status(),
            "watchdog": getattr(strategy, "state", "n/a"),
            "watchdog_transitions": len(getattr(strategy, "transitions", [])),
            **self._safety_status(),
            "rejections": dict(self.rejections + self.inbox.refused()),
            "accepted": dict(self.accepted + self.inbox.counts),
            "guard": self.core.guard.counters.as_dict(),
            "tau_peak_over_limit": float(np.max(self._tau_peak / self.scenario.robot.tau_max)),
            "settings_replies": self.settings.replies,
            "settings_replies_failed": self.settings.failed,
            **self.plant_status(),
        }
        self.status_pub.put(P.encode("status", seq=self.status_seq, t=self.plant_state.t,
                                     sender=self.sender, service="loop", data=data))

    # -- the tick (:mod:`.ticks`) ------------------------------------------------------------
    def step_plant(self, tau: np.ndarray, wrench: np.ndarray) -> None:
        """The tick's last step: the time from the tick's start to the command
        (``command_us``), the wrench (set only when it changes), one plant period, then the
        state sample's put (also when the step fails: the sample is encoded and numbered)."""
        if self.tick_start is not None:
            self.command_times.add(time.perf_counter() - self.tick_start)
        try:
            self.plant.hold_wrench(wrench)
            self.plant_state = self.plant.step(tau)
            self.k += 1
        finally:
            self._send_state()
        np.maximum(self._tau_peak, np.abs(tau), out=self._tau_peak)


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    args.friction = None if args.friction is None else args.friction == "on"
    try:
        args.clock = choose_clock(args.plant, args.clock, args.robot_ip)
    except ValueError as exc:
        p.error(str(exc))
    if args.autostart is None:
        args.autostart = args.clock in ("realtime", "robot")
    try:
        if args.plant == "mujoco":
            session = open_session(args, listens_by_default=True)
            service = LoopService(args, session)
        else:
            from .robot import FrankaLoopService, connect_franka

            franka = connect_franka(args)  # before zenoh: an unreachable robot fails fast
            session = open_session(args, listens_by_default=True)
            service = FrankaLoopService(args, session, franka)
    except VicmpcError as exc:
        print(f"vicmpc-loop: error: {exc}", file=sys.stderr)
        return 2
    return serve(service, session, f"vicmpc-loop: {service.scenario.name}, "
                 f"{service.strategy_name}, clock {args.clock}, plant {args.plant}, "
                 f"robot {args.robot}")


if __name__ == "__main__":
    sys.exit(main())
