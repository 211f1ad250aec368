"""The loop on a real FR3 (``vicmpc-loop --plant franka``): the robot clock, start, faults.

The tick is :class:`~.main.LoopService`'s; what changes with a robot:

- **The robot is the clock** (``robot``): a tick starts when the robot's state arrives
  (:meth:`FrankaPlant.receive` blocks in ``readOnce``), so the loop neither sleeps nor spins.
  The command is sent as soon as it is computed; the tick's state sample, the status
  percentiles and the loop's between-tick work (status, garbage collection, commands) follow
  it, in the time the robot does not wait for. Between motions (stopped, before
  ``cmd/start``, after a fault) the robot holds itself: the plant's motion is paused, and
  nothing is sent.
- **Warm before the robot waits.** Before torque control first starts, every code path of a
  tick runs against the measured state, nothing sent (:func:`rehearse`): the interpreter's
  first calls (a first ``np.percentile`` alone takes about 10 ms) would otherwise fall in the
  robot's first cycles, and 20 late answers in a row are a reflex.
- **Start without a jump.** Whenever torque control starts (connection, ``cmd/start``,
  ``cmd/recover``) the reference starts at the measured flange pose and blends into the
  scenario's reference (:class:`~.approach.Approach`); at a reset the null-space posture
  becomes the measured q, and the plant's time restarts at 0 when the first start after it
  begins (the scenario's schedules run from there, as on the emulator's clock); the loop's
  torque guard is seeded with the torque the robot holds (``tau_J_d`` + g(q)) and the
  observer restarts, so the first command continues the robot's last one.
- **Reflexes are faults.** A libfranka ``ControlException`` or ``NetworkException`` ends the
  motion: ``fault`` names it in ``state`` (one last sample) and ``status/loop``, nothing more
  is commanded, and ``cmd/recover`` runs libfranka's automatic error recovery and starts again
  from the current pose.
- Wrenches from the network are refused (``wrench:not_emulated``): only the emulator applies
  them.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import zenoh

from vicmpc.common.dynamics import TaskDynamics
from vicmpc.common.franka import FrankaPlant
from vicmpc.common.franka_types import FrankaError, FrankaFault, FrankaState
from vicmpc.common.impedance import NullSpacePosture
from vicmpc.common.scenarios import Scenario, make_scenario

from .approach import Approach
from .main import LoopService
from .robot_start import CachedStats, rehearse, restart_core

#: Ticks between two refreshes of status/loop's percentiles (one ring at a time).
REFRESH_EVERY = 50
#: Queued plans are checked until this long [s] after the robot's last packet (the next comes
#: 1 ms after it; what is left waits for the next cycle's slack).
CHECK_PLANS_UNTIL = 5e-4


def connect_franka(args: argparse.Namespace) -> FrankaPlant:
    """The robot at ``--robot-ip``, its motion paused until the loop starts it.

    Raises:
        FrankaError: a scenario that is not the FR3's, an unreachable or refusing robot.
    """
    scenario = make_scenario(args.scenario)
    if scenario.robot.n != 7:
        raise FrankaError(f"scenario {scenario.name!r} is not an FR3 scenario: --plant franka "
                          "runs paper-fr3 or paper-fr3-contact")
    plant = FrankaPlant(scenario.robot, args.robot_ip, realtime=args.realtime_config)
    plant.pause()
    return plant


class FrankaLoopService(LoopService):
    """:class:`LoopService` on a :class:`FrankaPlant`, clocked by the robot."""

    plant_name = "franka"
    Stats = CachedStats
    samples_from_kernel = False  # its samples are encoded once the robot has its command

    def __init__(self, args: argparse.Namespace, session: zenoh.Session, plant: FrankaPlant):
        self.franka = plant
        self._running = False
        self.approach: Approach | None = None
        self._last_fields: dict | None = None  # the last state sample's (a fault repeats it)
        self._held: tuple[dict, bool] | None = None  # this tick's sample, sent after the command
        self._start_pending = False  # a start asked for before the loop runs
        self._rehearsed: tuple[str, str] | None = None  # (scenario, strategy) rehearsed
        self._clock_at_start = False  # a reset's time 0 is its first start's
        self.recoveries: list[dict] = []
        super().__init__(args, session)

    # -- torque control runs exactly while the loop runs ------------------------------------
    @property
    def running(self) -> bool:
        return self._running

    @running.setter
    def running(self, value: bool) -> None:
        if value and self.collector is None:  # run() has not set up yet (priority, memory
            self._start_pending = True       # lock, GC freeze): start in its first pass
            return
        if value and not self._running:
            self._begin()
        elif not value and self._running:
            self.franka.pause()
        self._running = bool(value)

    def _handle_commands(self) -> None:
        if self._start_pending and self.collector is not None:
            self._start_pending = False
            self.running = True
        super()._handle_commands()

    def _begin(self) -> None:
        """Torque control from the current pose (raises FrankaError after a fault)."""
        if self._rehearsed != (self.scenario.name, self.strategy_name):
            rehearse(self)  # first-call costs before the robot's 1 ms counts
            self._rehearsed = (self.scenario.name, self.strategy_name)
        state = self.franka.resume()
        if self._clock_at_start:  # not the reset's: a first start may take seconds to come
            state, self._clock_at_start = self.franka.restart_clock(), False
        self._from_here(state)

    def _from_here(self, state: FrankaState) -> None:
        self.plant_state = state
        position, rotation = self.core.dynamics.pose(state.q)
        self.approach.anchor(state.t, position, rotation)
        restart_core(self.core, state.tau)

    # -- the plant --------------------------------------------------------------------------
    def start_plant(self, scenario: Scenario) -> tuple[Scenario, FrankaPlant]:
        """The scenario from the robot's measured state: the posture its q, the reference an
        approach from its pose; the plant's time restarts at 0 (again at the first start)."""
        if scenario.robot.n != 7:
            raise FrankaError(f"scenario {scenario.name!r} is not an FR3 scenario")
        self.running = False  # nothing may be late while the loop is rebuilt
        state = self.franka.restart_clock()
        self._clock_at_start = True
        self.approach = Approach(scenario.reference)
        self.approach.anchor(0.0, *TaskDynamics(scenario.robot, scenario.task).pose(state.q))
        posture = replace(scenario.posture or NullSpacePosture(q_nominal=state.q),
                          q_nominal=state.q.copy())
        return replace(scenario, q0=state.q.copy(), qd0=np.zeros(7), reference=self.approach,
                       posture=posture), self.franka

    def reset(self, scenario: str, strategy: str, friction: bool | None) -> None:
        """A new scenario from the robot's state; a reflex the robot still holds stays the
        loop's fault (only ``cmd/recover`` clears it)."""
        super().reset(scenario, strategy, friction)
        restart_core(self.core, self.plant_state.tau)
        if self.franka.fault is not None:
            self.fault = self.franka.fault.describe()

    def plant_status(self) -> dict:
        f, count = self.franka, self.franka.count
        first = f.first_command
        return {
            "robot_cycles": count.cycles, "robot_late": count.late,
            "robot_longest_gap_ms": count.longest_gap * 1e3,
            "robot_success_rate": float(self.plant_state.success_rate),
            "robot_lowest_success_rate": count.lowest_rate,
            "plant_guard": f.guard.counters.as_dict(), "plant_peak_rate": f.peak_rate,
            "start_step": (float(np.abs(first - f.start_tau_J_d).max())
                           if first is not None else None),
            "approach_s": self.approach.duration if self.approach is not None else None,
            "recoveries": self.recoveries[-8:],
        }

    def _read_wrench(self, sample) -> None:
        self._reject("wrench", "not_emulated")

    # -- the tick on the robot's clock -------------------------------------------------------
    def tick(self) -> None:
        """Wait for the robot's state, then :meth:`LoopService.tick` on it (a fault instead
        stops the loop). The plans that came are checked first, in the cycle's slack."""
        self.inbox.drain(until=self.franka.received_at + CHECK_PLANS_UNTIL)
        state = self.franka.receive()
        self.plant_state = state
        if state.fault is None:
            super().tick()
        elif self._running:
            self._stop_at_fault(state.fault)

    def _publish_state(self, fields: dict, solve: bool) -> None:
        self._held = (fields, solve)  # sent by step_plant once the robot has its command

    def step_plant(self, tau: np.ndarray, wrench: np.ndarray) -> None:
        """Send the command at once, then what the robot does not wait for: this tick's
        state sample and one ring's percentiles now and then (a robot applies no wrench)."""
        self.franka.send(tau)
        self.command_times.add(time.perf_counter() - self.franka.received_at)
        np.maximum(self._tau_peak, np.abs(tau), out=self._tau_peak)
        self.k += 1
        if self._held is not None:
            fields, solve = self._held
            self._held, self._last_fields = None, dict(fields)
            self._put_state(fields, solve)
        if self.k % REFRESH_EVERY == 0:
            rings = (self.tick_times, self.periods, self.latency, self.command_times)
            rings[self.k // REFRESH_EVERY % len(rings)].refresh()

    # -- faults -----------------------------------------------------------------------------
    def _stop_at_fault(self, fault: FrankaFault) -> None:
        """The robot stopped the motion: name it, stop (nothing more is sent), and publish
        one last state sample (the last one's, with the fault) and the status."""
        self.fault = fault.describe()
        self.running = False
        if self._last_fields is not None:
            self._put_state(dict(self._last_fields), solve=False)
        self._publish_status()

    def _command(self, verb: str, args: dict) -> dict:
        """A verb's answer; one the robot refuses (a start after a reflex) is answered at
        once as a refusal naming why (which carries the loop's configuration, as every
        refusal does)."""
        if verb != "recover" or (self.fault is None and self.plant_state.fault is None):
            try:  # a safety stop alone is the loop's to clear
                return super()._command(verb, args)
            except FrankaError as exc:
                return {"ok": False, "message": str(exc)}
        self.clear_safety()  # a libfranka fault after (or with) a safety stop clears both
        was, started = self.fault, time.monotonic()
        state = self.franka.recover()  # libfranka's automatic error recovery, control again
        if state.fault is not None:
            self.fault = state.fault.describe()
            return {"ok": False, "message": f"recovery refused: {self.fault}"}
        self.fault = None
        self._from_here(state)
        self._running = True
        seconds = time.monotonic() - started
        self.recoveries.append({"fault": was, "seconds": seconds})
        return {"ok": True, "message": "recover", "recovered": was, "recovery_s": seconds,
                **self._config()}

    def run(self) -> None:
        try:
            super().run()
        finally:
            self.franka.close()

