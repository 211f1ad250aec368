"""The external wrenches the emulator applies, as the supervisor asked for them (``wrench``)."""

from __future__ import annotations

import numpy as np

from vicmpc.common import protocol as P

#: Largest wrench the emulator accepts from the network [N], [Nm].
MAX_FORCE, MAX_TORQUE = 200.0, 30.0
#: Wrenches kept at once; the oldest go first.
KEPT = 64


class WrenchBoard:
    """Accepted wrench samples, each applied over [start, start + duration) of loop time."""

    def __init__(self):
        self.wrenches: list[tuple[float, float, np.ndarray]] = []
        self.guard = P.SequenceGuard()

    def read(self, payload: bytes, now: float) -> None:
        """Decode, check and keep one ``wrench`` sample; :class:`ProtocolError` if refused."""
        msg = P.decode("wrench", payload)
        self.guard.check(msg)
        w = msg["wrench"]
        if msg["frame"] != "world":
            raise P.ProtocolError("invalid", "only frame 'world' is supported")
        if np.linalg.norm(w[:3]) > MAX_FORCE or np.linalg.norm(w[3:]) > MAX_TORQUE:
            raise P.ProtocolError("invalid", f"wrench above the emulator's limits "
                                  f"({MAX_FORCE:g} N, {MAX_TORQUE:g} Nm): send a smaller one")
        if not 0.0 < msg["duration"] <= 3600.0:
            raise P.ProtocolError("invalid", "duration must be in (0, 3600] s")
        self.wrenches = [x for x in self.wrenches if x[0] + x[1] > now][-(KEPT - 1):]
        self.wrenches.append((msg["start"], msg["duration"], w))

    def at(self, t: float) -> np.ndarray:
        """The sum of the wrenches active at loop time ``t`` [N, Nm], world frame."""
        total = np.zeros(6)
        for start, duration, w in self.wrenches:
            if start <= t < start + duration:
                total += w
        return total
