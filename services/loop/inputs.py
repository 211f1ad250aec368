"""What the loop reads from zenoh: the newest plan every tick (checked by
:class:`~.inbox.PlanInbox` in the loop's slack), schedules and wrenches every
:data:`INPUT_EVERY` ticks, never blocking; a bad sample is counted by key and reason, never
applied. A mixin of :class:`~.main.LoopService`."""

from __future__ import annotations

from vicmpc.common import protocol as P
from vicmpc.common.kref import StartTooLate, TooManySchedules
from vicmpc.common.strategies import MpcStrategy, Plan, refusal

from .settings_server import Snapshot

#: Samples read per channel per tick (bounded work).
READS_PER_TICK = 4
#: Schedules, wrenches and commands are looked at every this many ticks (plans every tick).
INPUT_EVERY = 10


class Inputs:
    """Plans, schedules and wrenches into the loop (for :class:`~.main.LoopService`)."""

    def _reject(self, name: str, reason: str) -> None:
        self.rejections[f"{name}:{reason}"] += 1

    def _timely(self, plan: Plan | None) -> Plan | None:
        """The plan if it is neither for the future nor older than the plan age allows."""
        if plan is None:
            return None
        try:
            self.inbox.check_age(plan.t0, self.plant_state.t)
        except P.ProtocolError as exc:
            self._reject("gains", exc.reason)
            return None
        return plan

    def _apply_plan(self, plan: Plan | None) -> None:
        """Hand a checked plan to an MPC strategy: counted as accepted (and as
        ``gains_same_instant`` where its optimiser replaces its plan for the same t_j), or
        refused by :func:`~vicmpc.common.strategies.refusal`'s reason (``gains:older``,
        ``gains:other_sender``)."""
        if plan is None or not isinstance(self.strategy, MpcStrategy):
            return
        current = self.strategy.plan
        reason = refusal(plan.t0, plan.sender, current)
        if reason is not None:
            self._reject("gains", reason)
        elif self.strategy.accept(plan):  # the inbox's plans are found and new: taken
            self.accepted["gains"] += 1
            if current is not None and plan.t0 == current.t0:
                self.accepted["gains_same_instant"] += 1

    def _read_inputs(self, plans: bool = True) -> None:
        """The newest plan (unless ``plans`` is False: stopped), and every INPUT_EVERY ticks
        schedules and wrenches."""
        self.inbox.now, self.inbox.max_age = self.plant_state.t, self.max_age
        if plans:
            if self.clock == "sim":  # no deadline: check what came (else the slack did)
                self.inbox.drain()
            self._apply_plan(self._timely(self.inbox.take()))
        if self.k % INPUT_EVERY:
            return
        self.kref.prune(self.plant_state.t)
        for channel, read in ((self.kref_sub, self._read_kref),
                              (self.wrench_sub, self._read_wrench)):
            for _ in range(READS_PER_TICK):
                sample = channel.try_recv()
                if sample is None:
                    break
                read(sample)

    def _read_kref(self, sample) -> None:
        try:
            start, schedule = P.decode_kref(sample.payload.to_bytes(), self.m, self.kref_guard)
        except P.ProtocolError as exc:
            self._reject("kref", exc.reason)
            return
        try:
            self.kref.add(start, schedule, now=self.plant_state.t)
        except TooManySchedules:
            self._reject("kref", "too_many")
            return
        except StartTooLate:
            self._reject("kref", "start_too_late")
            return
        self.accepted["kref"] += 1

    def _offer_settings(self) -> None:
        """Hand cmd/settings the store at its current version (before a sample states it)."""
        if self.settings.version != self.kref.version:
            self.settings.offer(Snapshot(self.kref.version, self.plant_state.t,
                                         self.scenario.name, self.m, self.scenario.mpc,
                                         self.kref.entries()))

    def _read_wrench(self, sample) -> None:
        try:
            self.wrench_board.read(sample.payload.to_bytes(), self.plant_state.t)
        except P.ProtocolError as exc:
            self._reject("wrench", exc.reason)
            return
        self.accepted["wrench"] += 1
