"""The MPC's link to the loop it serves: whose ``state`` it solves for, and that loop's
settings and K_ref schedules, fetched by query (``cmd/settings``).

K_ref has one owner, the loop. Every state sample carries the loop's ``kref_version``; the
MPC holds one :class:`~vicmpc.common.loop_settings.LoopSettings` and solves a sample only
when the (sender, version) it holds is the sample's. Otherwise it asks the loop once, with a
bounded timeout, and skips the sample (counted) if no valid answer from that loop came.
"""

from __future__ import annotations

import collections
import time

import msgpack
import zenoh

from vicmpc.common import protocol as P
from vicmpc.common.loop_settings import LoopSettings, read_settings

from ..loop.realtime import SLOW_BINS, RingStats


class LoopSender:
    """Which loop's ``state`` the MPC solves for: the sender the loop's newest ``status/loop``
    sample names (the loop publishes one at start and every status period), or, before any,
    the first sender of a ``state`` sample or of a settings reply. A restarted loop (a new
    pid, so a new sender) is followed once its first status arrives; a state sample from any
    other sender is rejected.

    This keeps a stray second publisher from steering the MPC; it is not authentication (a
    forger can name the loop's sender too): under ``--secure`` the access control lets only
    the ``loop`` identity put ``state`` and ``status/loop`` and answer ``cmd/*``.
    """

    def __init__(self):
        self.sender: str | None = None

    def announce(self, sender: str) -> None:
        self.sender = sender

    def accept(self, sender: str) -> bool:
        if self.sender is None:
            self.sender = sender
        return sender == self.sender


class SettingsLink:
    """Fetches the loop's settings by query and holds the newest valid answer.

    Args:
        session: the MPC's zenoh session.
        robot: robot id of the keys.
        timeout: the longest a fetch waits for the loop's answer [s].
    """

    def __init__(self, session: zenoh.Session, robot: str, timeout: float):
        self.session = session
        self.key = P.key(robot, "cmd/settings")
        self.timeout = timeout
        self.held: LoopSettings | None = None
        self.round_trip = RingStats(256, **SLOW_BINS)  #: query → valid answer [s]
        self.rejections: collections.Counter = collections.Counter()

    def current(self, sender: str, version: int) -> bool:
        """Whether what is held is loop ``sender``'s store at ``version``."""
        held = self.held
        return held is not None and held.sender == sender and held.version == version

    def fetch(self, sender: str | None) -> LoopSettings | None:
        """Ask the loop; the first valid answer from ``sender`` (any loop when None), now held,
        or None when none came within the timeout (what was held stays held)."""
        started = time.perf_counter()
        try:
            replies = self.session.get(self.key, payload=msgpack.packb({}),
                                       timeout=self.timeout, target=zenoh.QueryTarget.ALL,
                                       consolidation=zenoh.ConsolidationMode.NONE)
        except zenoh.ZError:  # e.g. the session is closing: no answer this time
            self.rejections["settings:query_failed"] += 1
            return None
        for reply in replies:
            if reply.ok is None:
                self.rejections["settings:error_reply"] += 1
                continue
            try:
                settings = read_settings(reply.ok.payload.to_bytes(), self.held)
            except P.ProtocolError as exc:
                self.rejections[f"settings:{exc.reason}"] += 1
                continue
            if sender is not None and settings.sender != sender:
                self.rejections["settings:sender"] += 1
                continue
            self.round_trip.add(time.perf_counter() - started)
            self.held = settings
            return settings
        return None
