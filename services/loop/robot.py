"""The loop on a real FR3 (``vicmpc-loop --plant franka``): the robot clock, start, faults.

The tick is :class:`~.main.LoopService`'s; what changes with a robot:

- **The robot is the clock** (``robot``): :meth:`FrankaPlant.step` writes the command and
  blocks in ``readOnce`` until the robot's next state packet, so the loop neither sleeps nor
  spins. Between motions (stopped, before ``cmd/start``, after a fault) the robot holds
  itself: the plant's motion is paused, and nothing is sent.
- **Start without a jump.** Whenever torque control starts (connection, ``cmd/start``,
  ``cmd/recover``) the reference starts at the measured flange pose and blends into the
  scenario's reference (:class:`Approach`); at a reset the null-space posture becomes the
  measured q and the plant's time restarts at 0 (the scenario's schedules run from there);
  the loop's torque guard is seeded with the torque the robot holds (``tau_J_d`` + g(q)) and
  the observer restarts, so the first command continues the robot's last one.
- **Reflexes are faults.** A libfranka ``ControlException`` or ``NetworkException`` ends the
  motion: ``fault`` names it in ``state`` (one last sample) and ``status/loop``, nothing more
  is commanded, and ``cmd/recover`` runs libfranka's automatic error recovery and starts again
  from the current pose.
- Wrenches from the network are refused (``wrench:not_emulated``): only the emulator applies
  them.
"""

from __future__ import annotations

import argparse
import os
import threading
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin
import zenoh

from vicmpc.common.dynamics import PoseReference, TaskDynamics
from vicmpc.common.franka import FrankaPlant
from vicmpc.common.franka_types import FrankaError, FrankaState
from vicmpc.common.impedance import NullSpacePosture
from vicmpc.common.loopcore import LoopCore, tick_fields
from vicmpc.common.scenarios import Scenario, make_scenario

from .main import LoopService
from .realtime import RingStats

#: Peak speeds of the approach to a scenario's reference: [m/s], [rad/s].
APPROACH_SPEED, APPROACH_TURN = 0.1, 0.5
#: The shortest approach in [s].
APPROACH_MIN = 1.0
#: Peak speed of the minimum-jerk blend over its mean speed.
_MIN_JERK_PEAK = 1.875
#: Ticks between two refreshes of status/loop's percentiles (one ring at a time).
REFRESH_EVERY = 50


def min_jerk(u: float) -> tuple[float, float, float]:
    """s, ds/du, d²s/du² of the minimum-jerk blend 10u³ − 15u⁴ + 6u⁵, u clipped to [0, 1]."""
    if u >= 1.0:
        return 1.0, 0.0, 0.0
    u = max(u, 0.0)
    return (u**3 * (10 - 15 * u + 6 * u**2), 30 * u**2 * (1 - u) ** 2,
            60 * u * (1 - u) * (1 - 2 * u))


class Approach:
    """x_ref(t): from a measured pose at rest into a scenario's reference, minimum jerk.

    p(t) = (1 − s) p_a + s p_tgt(t) and R(t) = exp(s log(R_tgt R_aᵀ)) R_a with
    s = s((t − t_a) / T); the velocity and acceleration are the blend's exact derivatives
    (zero at t_a), the orientation's velocity is not fed forward (the task's reference
    orientation is taken as constant, a slow turn only lags). T grows with the distance so
    that the blend's own peak speeds stay under :data:`APPROACH_SPEED` and
    :data:`APPROACH_TURN`.

    Args:
        target: the scenario's reference (anything with ``at(t) -> PoseReference``).
    """

    def __init__(self, target):
        self.target = target
        self.t_a, self.duration = 0.0, APPROACH_MIN
        self.position, self.rotation = np.zeros(3), np.eye(3)

    def anchor(self, t: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """Start the approach at time ``t`` [s] from the pose (position [m] (3,), rotation)."""
        self.t_a, self.position, self.rotation = float(t), position.copy(), rotation.copy()
        goal = self.target.at(t)
        distance = np.linalg.norm(goal.position - position)
        angle = np.linalg.norm(pin.log3(goal.rotation @ rotation.T))
        self.duration = max(APPROACH_MIN, _MIN_JERK_PEAK * distance / APPROACH_SPEED,
                            _MIN_JERK_PEAK * angle / APPROACH_TURN)

    def at(self, t: float) -> PoseReference:
        """The reference pose, velocity and acceleration at time ``t`` in [s]."""
        goal = self.target.at(t)
        T = self.duration
        s, ds, dds = min_jerk((t - self.t_a) / T)
        if s == 1.0:
            return goal
        gap = goal.position - self.position
        return PoseReference(
            position=self.position + s * gap,
            velocity=s * goal.velocity + ds / T * gap,
            acceleration=s * goal.acceleration + 2 * ds / T * goal.velocity + dds / T**2 * gap,
            rotation=pin.exp3(s * pin.log3(goal.rotation @ self.rotation.T)) @ self.rotation,
        )


class CachedStats(RingStats):
    """A :class:`RingStats` whose summary is computed ahead (:meth:`refresh`), a ring at a time
    between ticks: the robot's 1 ms cycle has no room for all of status/loop's percentiles at
    once (a few ms together)."""

    def __init__(self, size: int = 4096):
        super().__init__(size)
        self._scale = 1e6
        self._summary: dict | None = None

    def summary(self, scale: float = 1e6) -> dict:
        """The summary as of the last refresh (computed now the first time)."""
        if self._summary is None or scale != self._scale or (self.count and
                                                              not self._summary["count"]):
            self._scale, self._summary = scale, super().summary(scale)
        return self._summary

    def refresh(self) -> None:
        self._summary = super().summary(self._scale)


def restart_core(core: LoopCore, tau: np.ndarray) -> None:
    """The loop's torque guard continues from ``tau`` [Nm] (n,) (what the robot holds, our
    convention: gravity included) and the observer starts again (r = 0)."""
    core.guard.last = np.array(tau, dtype=float)
    core.observer.reset()
    core.F_ext_hat = np.zeros_like(core.F_ext_hat)
    k = core.kernel
    if k is not None:
        k.tau_last[:] = tau
        k.context.observer_started = 0
        k.integral[:] = 0.0
        k.residual[:] = 0.0
        k.F_ext_hat[:] = 0.0


def _helpers_realtime(priority: int) -> str:
    """The process's other threads (zenoh's) at SCHED_FIFO ``priority``: one holding the GIL
    can then not be preempted by ordinary processes while the loop waits for it."""
    if priority <= 0:
        return "normal scheduler"
    me, count = threading.get_native_id(), 0
    try:
        for tid in map(int, os.listdir("/proc/self/task")):
            if tid == me:
                continue
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            except ProcessLookupError:  # a thread that has ended since
                continue
            count += 1
    except (PermissionError, OSError) as exc:
        return f"normal scheduler ({exc})"
    return f"{count} at SCHED_FIFO {priority}"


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

    def __init__(self, args: argparse.Namespace, session: zenoh.Session, plant: FrankaPlant):
        self.franka = plant
        self._running = False
        self.approach: Approach | None = None
        self._last_fields: dict | None = None
        self._start_pending = False  # a start asked for before the loop runs
        self._warm = False
        self.recoveries: list[dict] = []
        self.compute = CachedStats()  # a tick's own time, the wait for the robot excluded [s]
        self.threads = "n/a"
        super().__init__(args, session)
        self.latency = self.inbox.latency = CachedStats()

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
        if not self._warm:  # a tick's one-off first costs, before the robot's 1 ms counts
            self.core.prepare(self.plant_state)
            tick = self.core.act(self.plant_state)
            seq = self.seq
            self.encode_state(tick_fields(self.core, self.plant_state, tick, np.zeros(6)), False)
            self.seq, self._warm = seq, True  # encoded, never sent
        state = self.franka.resume()
        self._from_here(state)

    def _from_here(self, state: FrankaState) -> None:
        self.plant_state = state
        position, rotation = self.core.dynamics.pose(state.q)
        self.approach.anchor(state.t, position, rotation)
        restart_core(self.core, state.tau)

    # -- the plant --------------------------------------------------------------------------
    def start_plant(self, scenario: Scenario) -> tuple[Scenario, FrankaPlant]:
        """The scenario from the robot's measured state: the posture its q, the reference an
        approach from its pose; the plant's time restarts at 0."""
        if scenario.robot.n != 7:
            raise FrankaError(f"scenario {scenario.name!r} is not an FR3 scenario")
        self.running = False  # nothing may be late while the loop is rebuilt
        state = self.franka.restart_clock()
        self.approach = Approach(scenario.reference)
        self.approach.anchor(0.0, *TaskDynamics(scenario.robot, scenario.task).pose(state.q))
        posture = replace(scenario.posture or NullSpacePosture(q_nominal=state.q),
                          q_nominal=state.q.copy())
        return replace(scenario, q0=state.q.copy(), qd0=np.zeros(7), reference=self.approach,
                       posture=posture), self.franka

    def reset(self, scenario: str, strategy: str, friction: bool | None) -> None:
        super().reset(scenario, strategy, friction)
        self.tick_times, self.periods = CachedStats(), CachedStats()
        restart_core(self.core, self.plant_state.tau)

    def plant_status(self) -> dict:
        f, count = self.franka, self.franka.count
        first = f.first_command
        return {
            "robot_cycles": count.cycles, "robot_late": count.late,
            "robot_longest_gap_ms": count.longest_gap * 1e3,
            "robot_success_rate": float(self.plant_state.success_rate),
            "plant_guard": f.guard.counters.as_dict(), "plant_peak_rate": f.peak_rate,
            "start_step": (float(np.abs(first - f.start_tau_J_d).max())
                           if first is not None else None),
            "approach_s": self.approach.duration if self.approach is not None else None,
            "recoveries": self.recoveries[-8:], "compute_us": self.compute.summary(),
            "threads": self.threads,
        }

    def _read_wrench(self, sample) -> None:
        self._reject("wrench", "not_emulated")

    # -- faults -----------------------------------------------------------------------------
    def _publish_state(self, fields: dict, solve: bool) -> None:
        self._last_fields = dict(fields)  # the fault's state sample repeats the last one
        super()._publish_state(fields, solve)

    def tick(self) -> None:
        start = time.perf_counter()
        super().tick()
        self.compute.add(time.perf_counter() - start - self.franka.read_wait)
        if self.k % REFRESH_EVERY == 0:
            rings = (self.tick_times, self.periods, self.latency, self.compute)
            rings[self.k // REFRESH_EVERY % len(rings)].refresh()
        fault = self.plant_state.fault
        if fault is not None and self._running:
            self.fault = fault.describe()
            self.running = False  # already not commanding: the plant stopped at the fault
            if self._last_fields is not None:
                super()._publish_state(dict(self._last_fields), solve=False)
            self._publish_status()

    def _command(self, verb: str, args: dict) -> dict:
        if verb != "recover" or (self.fault is None and self.plant_state.fault is None):
            return super()._command(verb, args)  # a safety stop alone: the loop's to clear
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
        self.threads = _helpers_realtime(self.args.rt_priority - 1)
        try:
            super().run()
        finally:
            self.franka.close()

