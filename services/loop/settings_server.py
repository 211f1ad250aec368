"""The loop's ``cmd/settings`` queryable: the MPC settings and the K_ref schedules it holds.

K_ref has one owner, the loop (:mod:`vicmpc.common.kref`). An MPC asks for the settings at
start and whenever the ``kref_version`` of a state sample differs from the one it holds. The
reply is answered on zenoh's thread, at once and whatever the loop is doing (a tick, or the
sim clock's wait for a plan): the loop only hands over an immutable snapshot of what to
answer whenever the version changes (:meth:`SettingsServer.offer`), and the snapshot is
turned into its fields once, on the first query for it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from vicmpc.common import protocol as P
from vicmpc.common.kref import Entry
from vicmpc.common.loop_settings import settings_fields
from vicmpc.common.mpc import MpcSettings


@dataclass(frozen=True)
class Snapshot:
    """What the loop answers at one version of its schedule store."""

    version: int
    scenario: str
    m: int
    mpc: MpcSettings
    entries: tuple[Entry, ...]


class SettingsServer:
    """zenoh's callback for ``cmd/settings`` queries.

    Args:
        sender: the loop's sender id (the replies' header names it).
        clock: the loop's time [s] (for the replies' header).
    """

    def __init__(self, sender: str, clock: Callable[[], float]):
        self.sender = sender
        self.clock = clock
        self.replies = 0  #: queries answered
        self._seq = 0
        self._snapshot: Snapshot | None = None
        self._fields: tuple[Snapshot, dict] | None = None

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
        cached = self._fields
        if cached is None or cached[0] is not snapshot:
            cached = (snapshot, settings_fields(snapshot.scenario, snapshot.m, snapshot.mpc,
                                                snapshot.version, snapshot.entries))
            self._fields = cached
        self._seq += 1
        query.reply(query.key_expr, P.encode("settings", seq=self._seq, t=self.clock(),
                                             sender=self.sender, **cached[1]))
        self.replies += 1
