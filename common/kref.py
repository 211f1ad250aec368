"""K_ref(t) on the loop clock: the loop's store of timed schedules, versioned.

K_ref has one owner, the loop. It keeps the schedules it accepts on ``kref`` in a
:class:`TimedSchedule`, stamps the store's :attr:`~TimedSchedule.version` in every ``state``
sample and hands the active entries to an MPC that asks (``cmd/settings``, see
:mod:`.loop_settings`); the MPC rebuilds the same store from them
(:meth:`TimedSchedule.from_wire`) whenever the stamp differs from the version it holds, so
both evaluate the same K_ref(t).

A schedule received with start time s gives K_ref(t) = evaluate(schedule, t − s) for t ≥ s,
until a later one starts. The initial schedule (id 0, the scenario's) starts at 0 and is never
dropped or pruned: it is what is left in force when every later schedule is gone.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import ScheduleError
from .schedules import Schedule, dimension, evaluate, evaluate_many, from_dict, to_dict

#: Schedules besides the initial one a store holds at once (in force or waiting to start).
MAX_SCHEDULES = 16
#: Latest start a schedule may have, ahead of the loop's clock [s]: without a limit, sixteen
#: schedules starting in 1e308 s would hold the store full and refuse every later one.
MAX_LEAD = 600.0

#: One schedule of a store: (start time [s] on the loop clock, id, schedule).
Entry = tuple[float, int, Schedule]


class TooManySchedules(ScheduleError):
    """A schedule arrived while the store already holds :data:`MAX_SCHEDULES`."""


class StartTooLate(ScheduleError):
    """A schedule would start more than :data:`MAX_LEAD` after the loop's time."""


class TimedSchedule:
    """K_ref(t) from schedules that take over at their start times.

    :attr:`version` changes whenever the set of entries does: a schedule added, dropped,
    pruned, or the store reset. Within one store it only increases (a reset continues it), so
    a holder of (the loop's sender, version) knows whether its copy is current.

    Args:
        initial: the schedule in force from t = 0 (id 0).
        limit: schedules besides the initial one held at once.
    """

    def __init__(self, initial: Schedule, limit: int = MAX_SCHEDULES):
        self.limit = limit
        self.version = 0  #: changes with the set of entries
        self._start(initial)

    def _start(self, initial: Schedule) -> None:
        self._entries: list[Entry] = [(0.0, 0, initial)]
        self.m = dimension(initial)
        self.count = 0  #: schedules added since the start or the last reset

    def reset(self, initial: Schedule) -> None:
        """Only ``initial`` (id 0) from now on; the version moves on."""
        self._start(initial)
        self.version += 1

    def add(self, start: float, schedule: Schedule, now: float | None = None) -> int:
        """Let ``schedule`` take over at ``start`` [s] (loop clock); returns its id (1, 2, …).

        Args:
            now: the loop's time [s], if the start is to be checked against :data:`MAX_LEAD`.

        Raises:
            ScheduleError: a schedule of another task dimension.
            StartTooLate: ``start`` is more than :data:`MAX_LEAD` after ``now``.
            TooManySchedules: the store holds :attr:`limit` schedules besides the initial one.
        """
        if now is not None and not start <= now + MAX_LEAD:
            raise StartTooLate(
                f"the schedule starts at {start:g} s, more than {MAX_LEAD:g} s after the "
                f"loop's time {now:g} s: send it closer to its start")
        if dimension(schedule) != self.m:
            raise ScheduleError(
                f"schedule is {dimension(schedule)}-dimensional, the task space is {self.m}"
            )
        if len(self._entries) > self.limit:
            raise TooManySchedules(
                f"{self.limit} schedules are in force or waiting to start: send the next one "
                "after some of them have started (a started schedule supersedes the ones "
                "before it), or reset")
        self.count += 1
        self._entries.append((float(start), self.count, schedule))
        self._entries.sort(key=lambda e: (e[0], e[1]))
        self.version += 1
        return self.count

    def drop(self, ident: int) -> bool:
        """Remove the schedule with id ``ident`` (never the initial one, id 0); whether it
        was there. What was in force before it takes over again if it is still held, else
        the initial schedule."""
        before = len(self._entries)
        self._entries = [e for e in self._entries if e[1] != ident or e[1] == 0]
        if len(self._entries) == before:
            return False
        self.version += 1
        return True

    def prune(self, t: float) -> int:
        """Forget the schedules superseded at loop time t [s] (a later one started at or
        before t; the loop clock only advances until a reset); returns how many."""
        current = self._index(t)
        if current == 0 or (current == 1 and self._entries[0][1] == 0):
            return 0  # the usual case (the loop asks every few ticks): nothing superseded
        kept = [e for k, e in enumerate(self._entries) if k >= current or e[1] == 0]
        removed = len(self._entries) - len(kept)
        if removed:
            self._entries = kept
            self.version += 1
        return removed

    def entries(self) -> tuple[Entry, ...]:
        """The entries held, in the order they take over (a snapshot: schedules are frozen)."""
        return tuple(self._entries)

    def ids(self) -> list[int]:
        """The ids of the entries held, in the order they take over."""
        return [e[1] for e in self._entries]

    def _index(self, t: float) -> int:
        """Index of the entry in force at t: the last one started at or before t."""
        chosen = 0
        for k in range(1, len(self._entries)):
            if self._entries[k][0] > t:
                break
            chosen = k
        return chosen

    def entry(self, t: float) -> Entry:
        """The entry in force at t (the same object for as long as it is held)."""
        return self._entries[self._index(t)]

    def at(self, t: float) -> np.ndarray:
        """K_ref(t) (m, m)."""
        start, _, schedule = self.entry(t)
        return evaluate(schedule, t - start)

    def at_many(self, times: np.ndarray) -> np.ndarray:
        """K_ref at each of ``times`` (increasing) (len(times), m, m): :meth:`at` for each,
        with a sinusoid or a constant evaluated for all its instants at once."""
        times = np.asarray(times, dtype=float)
        out = np.empty((len(times), self.m, self.m))
        for lo, hi, start, schedule in self._spans(times):
            out[lo:hi] = evaluate_many(schedule, times[lo:hi] - start)
        return out

    def _spans(self, times: np.ndarray):
        """(first, end, start time, schedule) of the runs of ``times`` one entry governs."""
        ids = [self.entry(float(t)) for t in (times[0], times[-1])]
        if ids[0] is ids[1]:  # the usual case: one schedule over the whole horizon
            yield 0, len(times), ids[0][0], ids[0][2]
            return
        entries = [self.entry(float(t)) for t in times]
        lo = 0
        for hi in range(1, len(times) + 1):
            if hi == len(times) or entries[hi] is not entries[lo]:
                yield lo, hi, entries[lo][0], entries[lo][2]
                lo = hi

    def id_at(self, t: float) -> int:
        """id of the schedule in force at t (0 for the initial one)."""
        return self.entry(t)[1]

    # -- the wire form (the loop's settings reply) -------------------------------------------
    def to_wire(self) -> list[dict[str, Any]]:
        """The entries as plain data: ``[{"start", "id", "schedule"}, …]`` in order."""
        return wire_entries(self.entries())

    @classmethod
    def from_wire(cls, items: Any, m: int, version: int,
                  known: dict[tuple[float, int], tuple[dict, Schedule]] | None = None
                  ) -> TimedSchedule:
        """The store another process described with :meth:`to_wire`, at its ``version``.

        ``known`` maps (start, id) to a wire form and the schedule built from it before: an
        entry with the same start, id and wire form reuses that schedule (it is not built
        again).

        Raises:
            ScheduleError: not a list of entries, a bad schedule, no initial entry (id 0 at
                start 0), repeated ids, or more than :data:`MAX_SCHEDULES` besides id 0.
        """
        if not isinstance(items, list) or not items or len(items) > MAX_SCHEDULES + 1:
            raise ScheduleError(f"schedules: give 1 to {MAX_SCHEDULES + 1} entries")
        entries = [_entry_from_wire(item, m, k, known or {}) for k, item in enumerate(items)]
        ids = [e[1] for e in entries]
        initial = [e for e in entries if e[1] == 0]
        if len(set(ids)) != len(ids) or len(initial) != 1 or initial[0][0] != 0.0:
            raise ScheduleError("schedules: ids must be unique, with the initial schedule as "
                                "id 0 from start 0")
        store = cls(initial[0][2])
        store._entries = sorted(entries, key=lambda e: (e[0], e[1]))
        store.count = max(ids)
        store.version = version
        return store


def wire_entries(entries: tuple[Entry, ...]) -> list[dict[str, Any]]:
    """Entries as plain data (see :meth:`TimedSchedule.to_wire`)."""
    return [{"start": start, "id": ident, "schedule": to_dict(schedule)}
            for start, ident, schedule in entries]


def _entry_from_wire(item: Any, m: int, k: int,
                     known: dict[tuple[float, int], tuple[dict, Schedule]]) -> Entry:
    if not isinstance(item, dict) or set(item) != {"start", "id", "schedule"}:
        raise ScheduleError(f"schedules[{k}] must be a map of start, id and schedule")
    start, ident = item["start"], item["id"]
    if isinstance(start, bool) or not isinstance(start, int | float) or not np.isfinite(start):
        raise ScheduleError(f"schedules[{k}].start must be a finite number of seconds")
    if isinstance(ident, bool) or not isinstance(ident, int) or ident < 0:
        raise ScheduleError(f"schedules[{k}].id must be an integer ≥ 0")
    before = known.get((float(start), ident))
    if before is not None and before[0] == item["schedule"] and dimension(before[1]) == m:
        return float(start), ident, before[1]
    return float(start), ident, from_dict(item["schedule"], m=m)
