"""What the tests read and wait for on zenoh: a queryable or a subscriber reached, a sample
handed to a callback as zenoh's thread hands it, the loop's state samples read back."""

import bisect
import threading
import time

import numpy as np
import zenoh

from vicmpc.common import protocol as P


def wait_reachable(session, key: str, timeout: float = 5.0) -> None:
    """Wait until a query on ``key`` from ``session`` is answered: a queryable declared by
    another session reaches this one only after a while."""
    deadline = time.monotonic() + timeout
    while not any(r.ok is not None for r in session.get(key, timeout=0.2)):
        assert time.monotonic() < deadline, f"nothing answered {key} within {timeout} s"
        time.sleep(0.02)


def wait_matching(publisher, timeout: float = 5.0) -> None:
    """Wait until ``publisher`` has a subscriber: a put before another session's subscriber
    is known reaches no one."""
    deadline = time.monotonic() + timeout
    while not publisher.matching_status.matching:
        assert time.monotonic() < deadline, f"no subscriber of {publisher.key_expr} within " \
                                            f"{timeout} s"
        time.sleep(0.02)


class PayloadSample:
    """A zenoh sample as a subscriber's callback reads it (``sample.payload.to_bytes()``),
    for handing a payload to a callback the way zenoh's thread does."""

    def __init__(self, payload: bytes):
        self.payload = self
        self._bytes = payload

    def to_bytes(self) -> bytes:
        return self._bytes


class StateWatch:
    """The loop's state samples as heard on zenoh: the read-back of what it applied.

    Keeps, per sample of a ``loop-*`` sender (each sender's sequence increasing: replays and
    the fuzzer's forgeries, marked ``gain_source: fuzz``, are skipped), the wall time, seq, loop
    time, watchdog, gain source, fault and sender, the raw bytes of :data:`ARRAYS`, and the
    newest sample whole (:meth:`now`, what a forger copies).
    """

    ARRAYS = ("K_d", "D_d", "v", "xi", "v_ref", "K_ref", "tau")

    def __init__(self, session: zenoh.Session, robot: str = "fr3"):
        self._lock = threading.Lock()
        self.rows: list[tuple] = []
        self._raw: dict[str, list[bytes]] = {name: [] for name in self.ARRAYS}
        self._last_seq: dict[str, int] = {}
        self.latest: dict | None = None
        self.sub = session.declare_subscriber(P.key(robot, "state"), self._on_state)

    def _on_state(self, sample) -> None:
        try:
            body = P.unpack(sample.payload.to_bytes())
        except P.ProtocolError:
            return
        sender, seq = body.get("sender"), body.get("seq")
        if (body.get("gain_source") == "fuzz" or not isinstance(sender, str)
                or not sender.startswith("loop-") or type(seq) is not int
                or seq <= self._last_seq.get(sender, -1)):
            return
        self._last_seq[sender] = seq
        with self._lock:
            self.rows.append((time.monotonic(), seq, body["t"], body["watchdog"],
                              body["gain_source"], body["fault"], sender))
            for name in self.ARRAYS:
                self._raw[name].append(body[name])
            self.latest = body

    def now(self) -> tuple[float, dict]:
        """The loop's newest time [s] as heard, and its newest sample (raw body)."""
        latest = self.latest
        if latest is None:
            raise AssertionError("no state sample from the loop heard yet")
        return latest["t"], latest

    def wait(self, predicate, timeout: float, what: str, since: float | None = None) -> tuple:
        """The first row heard from wall time ``since`` on (default: from now on) for which
        ``predicate(row)`` holds (rows are (wall, seq, t, watchdog, gain_source, fault,
        sender))."""
        with self._lock:
            start = len(self.rows) if since is None else \
                bisect.bisect_right(self.rows, since, key=lambda row: row[0])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                rows = self.rows[start:]
            for row in rows:
                if predicate(row):
                    return row
            start += len(rows)
            time.sleep(0.02)
        last = self.rows[-1] if self.rows else None
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; last row {last}")

    def close(self) -> None:
        self.sub.undeclare()

    def arrays(self, m: int, n: int, since: float = -np.inf) -> dict[str, np.ndarray]:
        """Everything heard (from wall time ``since`` on) as arrays: ``wall``, ``seq``, ``t``,
        ``watchdog``, ``source``, ``fault``, ``sender`` and :data:`ARRAYS` reshaped."""
        shapes = {"K_d": (m, m), "D_d": (m, m), "K_ref": (m, m), "v": (m,), "xi": (m,),
                  "v_ref": (m,), "tau": (n,)}
        with self._lock:
            rows = list(self.rows)
            raw = {name: list(values) for name, values in self._raw.items()}
        keep = [i for i, row in enumerate(rows) if row[0] >= since]
        out: dict[str, np.ndarray] = {
            name: np.array([rows[i][k] for i in keep])
            for k, name in enumerate(("wall", "seq", "t", "watchdog", "source", "fault",
                                      "sender"))}
        for name, shape in shapes.items():
            data = b"".join(raw[name][i] for i in keep)
            out[name] = np.frombuffer(data, dtype="<f8").reshape(-1, *shape)
        return out
