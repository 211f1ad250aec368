"""What starting torque control on a robot takes from the loop, besides the robot's own start.

- :func:`rehearse`: every code path of a tick run against the measured state before torque
  control first starts, nothing sent, so that the interpreter's first calls (a first
  ``np.percentile`` alone takes about 10 ms) do not fall in the robot's first cycles;
- :func:`restart_core`: the loop's guard and observer continue from the torque the robot
  holds, so the first command continues the robot's last one;
- :class:`CachedStats`: status percentiles computed a ring at a time between ticks.
"""

from __future__ import annotations

import gc
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from vicmpc.common import protocol as P
from vicmpc.common.kref import TimedSchedule
from vicmpc.common.loopcore import LoopCore, make_strategy
from vicmpc.common.strategies import MpcStrategy, Plan
from vicmpc.common.trace import tick_fields

from .realtime import RingStats

if TYPE_CHECKING:
    from .robot import FrankaLoopService

#: Ticks run against the measured state before torque control first starts.
REHEARSAL_TICKS = 200


class CachedStats(RingStats):
    """A :class:`RingStats` whose summary is computed ahead (:meth:`refresh`), a ring at a time
    between ticks: the robot's 1 ms cycle has no room for all of status/loop's percentiles at
    once (a few ms together)."""

    def __init__(self, size: int = 4096, **bins: float):
        super().__init__(size, **bins)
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


def rehearse(service: FrankaLoopService, ticks: int = REHEARSAL_TICKS) -> None:
    """Every code path of a tick, ``ticks`` times against the measured state, nothing sent.

    A core and strategy of their own (the service's counters and observer stay untouched)
    follow a plan decoded as the loop decodes the optimiser's; the state samples are encoded
    but not published; a ring's percentiles, the plant's conversion and guard run once.
    """
    state, scenario = service.plant_state, service.scenario
    core = LoopCore(scenario, make_strategy(service.strategy_name, scenario),
                    TimedSchedule(scenario.schedule))
    restart_core(core, state.tau)
    core.prepare(state)
    seq, m, N = service.seq, scenario.task.m, scenario.mpc.N
    payload = P.encode("gains", seq=1, t=state.t, sender="rehearsal", t0=state.t,
                       dt=scenario.mpc.T / N, N=N, m=m, v=np.tile(core.modes.v, (N, 1)),
                       xi=np.full((N, m), 0.7), found=True, status="rehearsal",
                       solver="rehearsal", wall_s=0.0, iterations=0, cost=0.0, state_seq=0)
    plan = P.decode("gains", payload, {"m": m})
    if isinstance(core.strategy, MpcStrategy):
        core.strategy.accept(Plan(t0=plan["t0"], dt=plan["dt"], v=plan["v"], xi=plan["xi"]))
    real, service.core = service.core, core  # the samples describe the rehearsal's core
    try:
        for k in range(ticks):
            at = replace(state, t=state.t + k * scenario.robot.dt)
            core.prepare(at)
            tick = core.act(at)
            service.encode_state(tick_fields(core, at, tick, np.zeros(6)), False)
    finally:
        service.core, service.seq = real, seq  # encoded, never sent
    ring = CachedStats()
    for k in range(ticks):
        ring.add(k * 1e-6)
    ring.refresh()
    service.franka.rehearse()
    gc.collect()
