"""How the loop keeps time: the host taken (CPUs, scheduler, memory, wake-up latency), the
ticks paced by their clock, the slack between them used (status, the young generation's
collections, the plans' checks). A mixin of :class:`~.main.LoopService`."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from ..affinity import apply_affinity, pin_other_threads
from .arguments import WARM_SPIN
from .inputs import INPUT_EVERY
from .realtime import (
    SlackCollector,
    StealMeter,
    helpers_realtime,
    hold_cpu_latency,
    lock_memory,
    realtime_priority,
)

#: Least time before a deadline [s] in which the caches are warmed (about what a cold warming
#: costs): a later wake-up goes straight to the tick.
WARM_BUDGET = 5e-5
#: Seconds between the young generation's collections (in the slack; the fewer objects each
#: finds, the shorter it holds the loop).
COLLECT_PERIOD = 0.1


class Pacing:
    """The loop's run: ticks on the realtime, sim or robot clock (for
    :class:`~.main.LoopService`)."""

    def _take_the_host(self) -> None:
        """CPUs for the loop and its zenoh threads; on the realtime and robot clocks the
        realtime scheduler, locked memory, the CPUs' wake-up latency and the steal meter
        (what happened goes to status)."""
        available = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
        self.affinity = apply_affinity(self.args.cpus, "loop")
        if self.clock == "sim" and self.affinity.startswith("pinned"):
            # zenoh's threads wake at every state sent: on the loop's CPU each preempted it
            pin_other_threads(available - os.sched_getaffinity(0))
        if self.clock in ("realtime", "robot"):
            self.scheduling = realtime_priority(self.args.rt_priority)
            pinned = os.sched_getaffinity(0) if self.affinity.startswith("pinned") else None
            self.threads = helpers_realtime(self.args.rt_priority - 1, pinned)
            self.memory = lock_memory()
            self._hold_cpu_latency(True)
            self.steal = StealMeter(os.sched_getaffinity(0))
            if self.clock == "realtime" and self.args.warm_caches == "on" and not self.warming:
                print(f"vicmpc-loop: --warm-caches on has no room in a --spin of "
                      f"{self.args.spin:g} s (at least {WARM_SPIN:g}): not warming",
                      file=sys.stderr, flush=True)
            # a zenoh callback that holds the interpreter (commands, settings) hands it back
            # to the loop within 0.1 ms of its deadline, not after the default 5 ms
            sys.setswitchinterval(1e-4)

    def run(self) -> None:
        dt = self.scenario.robot.dt
        self._take_the_host()
        collector = SlackCollector()
        self.collector = collector
        next_status = next_collect = time.monotonic()
        deadline = time.perf_counter()
        last_start = None
        while not self.shutdown:
            now_mono = time.monotonic()
            if now_mono >= next_status:  # in the slack before this tick's deadline
                self._publish_status()
                if self.steal is not None:
                    self.steal.period(self.misses)
                next_status = now_mono + self.status_period
            elif now_mono >= next_collect:  # never in a status sample's slack
                collector.collect()
                next_collect = now_mono + COLLECT_PERIOD
            if not self.running or self.k % INPUT_EVERY == 0:
                self._handle_commands()
            if self.args.duration is not None and self.plant_state.t >= self.args.duration:
                self._publish_status()
                break
            if self.stop_at is not None and self.plant_state.t > self.stop_at + 1e-9:
                self.running, self.stop_at = False, None  # cmd/start until: the tick at it ran
                self._publish_status()
            if self.clock == "sim":
                self._hold_cpu_latency(self.running)
            if not self.running:
                self.inbox.drain()
                time.sleep(0.002)
                deadline = time.perf_counter()
                last_start = None
                continue
            prepare = getattr(self.strategy, "prepare", None)
            if prepare is not None:
                prepare(self.plant_state.t)
            if self.clock == "realtime":
                deadline = self._wait_until(deadline, dt)
            start = time.perf_counter()
            if last_start is not None:
                self.periods.add(start - last_start)
            last_start = self.tick_start = start
            core = self.core
            self.tick()
            if self.core is not core:  # a reset inside it (sim clock): the new run's first
                last_start = None      # tick is still to come, and this one is not its own
                continue
            elapsed = time.perf_counter() - start
            self.tick_times.add(elapsed)
            if elapsed > dt:
                self.overruns += 1
            deadline += dt
        collector.close()
        self._hold_cpu_latency(False)

    def _hold_cpu_latency(self, hold: bool) -> None:
        """Ask for ``--cpu-latency`` (once per run: a refusal is not retried every tick), or
        end the request."""
        if hold and not self._cpu_latency_asked:
            self._cpu_latency_fd, self.cpu_latency = hold_cpu_latency(self.args.cpu_latency)
            self._cpu_latency_asked = True
        elif not hold and self._cpu_latency_asked:
            if self._cpu_latency_fd is not None:
                os.close(self._cpu_latency_fd)
                self.cpu_latency += " while running"
            self._cpu_latency_fd, self._cpu_latency_asked = None, False

    def _warm(self, deadline: float) -> None:
        """Warm the caches for the tick (:meth:`LoopCore.warm_caches`, timed: ``warm_us``)
        when at least :data:`WARM_BUDGET` is left before its ``deadline``, else count it
        ``warm_skipped`` (a late wake-up goes straight to the tick); an error in it is counted
        in ``safety_errors``, never raised (it runs outside the tick's own guard)."""
        start = time.perf_counter()
        if deadline - start < WARM_BUDGET:
            self.warm_skipped += 1
            return
        try:
            self.core.warm_caches()
        except Exception as exc:  # noqa: BLE001 — the loop must outlive it, as any tick
            self.safety.errors[type(exc).__name__] += 1
        self.warm_times.add(time.perf_counter() - start)

    def _wait_until(self, deadline: float, dt: float) -> float:
        """Sleep (checking the plans that arrive meanwhile), then spin the last ``--spin``
        seconds, to ``deadline``, warming the caches at the spin's start
        (``--warm-caches``, :meth:`LoopCore.warm_caches`); a deadline missed by more than a
        period is counted and skipped (returns the deadline to run at)."""
        spin_from = deadline - self.args.spin
        while (remaining := spin_from - time.perf_counter()) > 0:
            if self.inbox.wait(remaining):  # a plan came: check it now, in the slack
                self.inbox.drain(until=spin_from)
        if self.warming:
            self._warm(deadline)
        while time.perf_counter() < deadline:
            pass
        late = time.perf_counter() - deadline
        if late > dt:  # missed at least one slot: skip and resync
            self.misses += 1
            deadline += np.floor(late / dt) * dt
        return deadline
