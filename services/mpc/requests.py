"""The sim clock's solve requests: the loop's state samples flagged ``solve``, picked out on
zenoh's thread and handed to the optimiser in the order they came.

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
