"""The MPC's intake of the loop's state samples, on zenoh's thread: under the sim clock the
solve requests in the order they came (:class:`SolveRequests`), under the realtime clock the
newest sample (:class:`NewestState`).

Under the sim clock the loop publishes every tick's state and, at each MPC sample instant, one
sample flagged ``solve``, then waits for its plan. :class:`SolveRequests` is the MPC's
``state`` callback: it reads the flag of each sample (a msgpack map, a few microseconds) and
queues only the requests, waking the optimiser at once; the others go no further. A sample
that is not a msgpack map is counted by reason; a request is fully validated when it is taken
(:meth:`vicmpc.services.mpc.main.MpcService._decode_state`).
"""

from __future__ import annotations

import collections
import threading

from vicmpc.common import protocol as P

#: Requests held at most; beyond it the oldest goes, counted ``state:overflow`` (the loop
#: waits for each plan, so normally one is outstanding).
CAPACITY = 1024


class SolveRequests:
    """The queue of solve requests (payloads) not taken yet, and what was refused."""

    def __init__(self, capacity: int = CAPACITY):
        self._queue: collections.deque[bytes] = collections.deque()
        self._arrived = threading.Event()
        self.capacity = capacity
        self.rejections: collections.Counter = collections.Counter()

    def __call__(self, sample) -> None:
        """zenoh's callback for a ``state`` sample."""
        payload = sample.payload.to_bytes()
        try:
            if P.unpack(payload).get("solve") is not True:
                return
        except P.ProtocolError as exc:
            self.rejections[f"state:{exc.reason}"] += 1
            return
        if len(self._queue) >= self.capacity:
            self._queue.popleft()
            self.rejections["state:overflow"] += 1
        self._queue.append(payload)
        self._arrived.set()

    def take(self, timeout: float) -> bytes | None:
        """The oldest request not taken yet, waiting up to ``timeout`` [s] for one."""
        if not self._queue:
            self._arrived.clear()
            if not self._queue and not self._arrived.wait(timeout):
                return None
        try:
            return self._queue.popleft()
        except IndexError:
            return None


class NewestState:
    """The realtime clock's intake: the newest state sample, taken by an optimiser that solves
    one at a time (older ones go unread), waking it when one arrives."""

    def __init__(self):
        self._latest = None
        self._arrived = threading.Event()

    def __call__(self, sample) -> None:
        """zenoh's callback for a ``state`` sample: keep only the newest."""
        self._latest = sample
        self._arrived.set()

    def take(self, timeout: float):
        """The newest sample that arrived since the last take or forget, waiting up to
        ``timeout`` [s] for one (None if none came)."""
        if not self._arrived.wait(timeout):
            return None
        self._arrived.clear()
        sample, self._latest = self._latest, None
        return sample

    def forget(self) -> None:
        """Drop what arrived so far: the next take waits for a sample newer than this call."""
        self._latest = None
        self._arrived.clear()  # after: one arriving in between stays, but only a later wakes
