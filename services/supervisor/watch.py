"""What the supervisor's long-running processes (``vicmpc watch``, ``vicmpc soak``) keep of the
status samples they hear: one entry per service of the system, never per name a sample gives.

A status sample is taken only when it decodes and names one of :data:`.fleet.SERVICES` both
in its ``service`` field and as the last segment of its key (``vicmpc/<robot>/status/<service>``);
any other is counted by reason and dropped, so forged service names cannot grow what is kept.
"""

from __future__ import annotations

import collections
from typing import Any

from vicmpc.common import protocol as P

from .fleet import SERVICES


def read_status(robot: str, key: str, payload: bytes) -> tuple[str, dict[str, Any]]:
    """(service, data) of a status sample of ``robot`` heard on ``key``.

    Raises:
        ProtocolError: the reasons of :func:`vicmpc.common.protocol.decode`, or ``service``
            for a service not of the system, or named otherwise by the key.
    """
    msg = P.decode("status", payload)
    service = msg["service"]
    if service not in SERVICES or key != P.key(robot, f"status/{service}"):
        raise P.ProtocolError("service", f"status of {service[:32]!r} on {key[:64]!r}: not "
                                         f"one of {', '.join(SERVICES)} on its own key")
    return service, msg["data"]


class StatusAges:
    """When the newest status sample of each other service of ``robot`` arrived.

    Args:
        robot: robot id of the keys.
        own: the service whose own samples are not counted (the supervisor's).
    """

    def __init__(self, robot: str, own: str = "supervisor"):
        self.robot = robot
        self.own = own
        self.arrived: dict[str, float] = {}  #: service → arrival [s, monotonic]
        self.rejections: collections.Counter = collections.Counter()

    def receive(self, key: str, payload: bytes, now: float) -> None:
        """Take one status sample that arrived at ``now`` [s] (or count why not)."""
        try:
            service, _ = read_status(self.robot, key, payload)
        except P.ProtocolError as exc:
            self.rejections[f"status:{exc.reason}"] += 1
            return
        if service != self.own:
            self.arrived[service] = now

    def ages(self, now: float) -> dict[str, float]:
        """Seconds since each service's newest status sample, at ``now``, to 10 ms."""
        return {name: round(now - at, 2) for name, at in self.arrived.items()}
