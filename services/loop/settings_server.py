"""The loop's ``cmd/settings`` queryable: the MPC settings and the K_ref schedules it holds.

K_ref has one owner, the loop (:mod:`vicmpc.common.kref`). An MPC asks for the settings at
start and whenever the ``kref_version`` of a state sample differs from the one it holds. The
query is answered on zenoh's thread, at once and whatever the loop is doing (a tick, or the
sim clock's wait for a plan): the loop only hands over an immutable snapshot of what to
answer whenever the version changes (:meth:`SettingsServer.offer`). The reply to a snapshot
is encoded once, on the first query for it, from the wire form of each schedule, which is
kept for as long as the schedule is held (a new version re-encodes only new schedules).
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.kref import Entry, wire_entries
from vicmpc.common.loop_settings import settings_fields
from vicmpc.common.mpc import MpcSettings


@dataclass(frozen=True)
class Snapshot:
    """What the loop answers at one version of its schedule store.

    Attributes:
        version: the store's version.
        t: the loop's time [s] when the store had it (the replies' header ``t``).
        scenario, m, mpc: the scenario's name, task dimension and MPC settings.
        entries: the store's entries.
    """

    version: int
    t: float
    scenario: str
    m: int
    mpc: MpcSettings
    entries: tuple[Entry, ...]


class SettingsServer:
    """zenoh's callback for ``cmd/settings`` queries.

    Args:
        sender: the loop's sender id (the replies' header names it).
    """

    def __init__(self, sender: str):
        self.sender = sender
        self.replies = 0  #: queries answered
        self.failed = 0  #: replies zenoh refused (the query had ended)
        self._seq = 0
        self._snapshot: Snapshot | None = None
        self._payload: tuple[Snapshot, bytes] | None = None
        self._wire: dict[tuple[float, int], tuple[object, dict]] = {}

    @property
    def version(self) -> int | None:
        """The version the next reply states (None before the first :meth:`offer`)."""
        snapshot = self._snapshot
        return None if snapshot is None else snapshot.version

    def offer(self, snapshot: Snapshot) -> None:
        """Answer with ``snapshot`` from now on (the loop's thread)."""
        self._snapshot = snapshot

    def __call__(self, query) -> None:
        """Reply to one query (zenoh's thread); no reply before the first offer."""
        snapshot = self._snapshot
        if snapshot is None:
            return
        cached = self._payload
        if cached is None or cached[0] is not snapshot:
            cached = (snapshot, self._encode(snapshot))
            self._payload = cached
        try:
            query.reply(query.key_expr, cached[1])
        except zenoh.ZError:  # the query ended (timed out, or its session closed)
            self.failed += 1
            return
        self.replies += 1

    def _encode(self, snapshot: Snapshot) -> bytes:
        wire = {}
        for start, ident, schedule in snapshot.entries:
            known = self._wire.get((start, ident))
            if known is None or known[0] is not schedule:
                known = (schedule, wire_entries(((start, ident, schedule),))[0])
            wire[start, ident] = known
        self._wire = wire  # only what this snapshot holds
        self._seq += 1
        return P.encode("settings", seq=self._seq, t=snapshot.t, sender=self.sender,
                        **settings_fields(snapshot.scenario, snapshot.m, snapshot.mpc,
                                          snapshot.version, [w for _, w in wire.values()]))
